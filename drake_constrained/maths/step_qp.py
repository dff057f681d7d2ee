"""The QP controller's per-step terms for the ``plane`` and ``point`` kinds, compiled.

The linearised QP of :mod:`~drake_constrained.systems.controllers.qp` needs, at
theta(t) [rad] (world frame W, metres):

    p_WE, Jv_WE (3, n)                 the tube rows
    g = w_k' grad w_k + w_r' grad w_r  the objective's weighted index gradient [m^3/rad]
    f = D_W^T (p_WC - p_WC0) (m,)      the constraint residual [m]
    A = D_W^T Jv_WC (m, k)             its Jacobian [m/rad]
    F_i = d^2 f_i / d theta^2 (k, k)   its second derivatives [m/rad^2]

:func:`world_qp_terms` gives all of them in one numba call: the chain's kinematics
(:func:`~drake_constrained.maths.chain.chain_kinematics`, Drake's numbers to
round-off), the indices' gradients
(:func:`~drake_constrained.maths._compiled_indices.world_indices`), and F in closed
form. For a point moved by revolute joints 1..k, d Jv[:, j] / d theta_l =
z_min(j,l) x Jv[:, max(j,l)] (z_i the world joint axes; the ``kinematics`` module
docstring), so

    F_i[j, l] = D_W[:, i] . (z_min(j,l) x Jv_WC[:, max(j,l)])     j, l < k,

symmetric by construction, as a Hessian is (it is
:meth:`~drake_constrained.maths.constraint.Constraint.jacobian_derivative`'s
first k columns). :func:`second_order_row` then evaluates the QP's second-order
constraint row at a guess without leaving compiled code.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths._compiled_indices import world_indices
from drake_constrained.maths.chain import ChainData, chain_kinematics


@njit(cache=True)
def world_qp_terms(theta, R_pre, p_pre, axes, k, p_KC, D_W, p_WC0, weight_k, weight_r,
                   kink_branch, gradient, p_WE, rows, f, F):
    """(w_k, w_r) [m^3] at theta; the module docstring's terms into the buffers.

    gradient (n,) is g (a zero weight skips that index's gradient); p_WE (3,);
    rows (3 + m, n) is the QP's row matrix: Jv_WE in rows 0..2, then A in columns
    0..k-1 of rows 3.. (the rest zero); f (m,); F (m, k, k). Every entry of every
    buffer is written."""
    n = theta.size
    m = D_W.shape[1]
    Z, p_E, Jv_E, J_kp, p_C, Jv_C = chain_kinematics(theta, R_pre, p_pre, axes, k,
                                                     p_KC)
    want_k, want_r = weight_k != 0.0, weight_r != 0.0
    grad_k = np.empty(n)
    grad_r = np.empty(n)
    wk, wr = world_indices(Z, Jv_E, J_kp, Jv_C, D_W, want_k, want_r, kink_branch,
                           grad_k, grad_r)
    for i in range(n):
        g = 0.0
        if want_k:
            g += weight_k * grad_k[i]
        if want_r:
            g += weight_r * grad_r[i]
        gradient[i] = g
    for x in range(3):
        p_WE[x] = p_E[x]
        for i in range(n):
            rows[x, i] = Jv_E[x, i]
    for r in range(m):
        value = 0.0
        for x in range(3):
            value += D_W[x, r] * (p_C[x] - p_WC0[x])
        f[r] = value
        for i in range(n):
            a = 0.0
            if i < k:
                for x in range(3):
                    a += D_W[x, r] * Jv_C[x, i]
            rows[3 + r, i] = a
    for a in range(k):
        za0, za1, za2 = Z[0, a], Z[1, a], Z[2, a]
        for b in range(a, k):
            jb0, jb1, jb2 = Jv_C[0, b], Jv_C[1, b], Jv_C[2, b]
            c0 = za1 * jb2 - za2 * jb1
            c1 = za2 * jb0 - za0 * jb2
            c2 = za0 * jb1 - za1 * jb0
            for r in range(m):
                value = D_W[0, r] * c0 + D_W[1, r] * c1 + D_W[2, r] * c2
                F[r, a, b] = value
                F[r, b, a] = value
    return wk, wr


@njit(cache=True)
def second_order_row(f, rows, F, x, T, upper, lower):
    """The QP's second-order constraint row at the guess x [rad/s], T [s].

    Writes the row's bound -f / T - (T/2) x_k' F x_k [m/s] into the last m entries
    of upper and lower (an equality row), and returns the model's residual
    max_i |f_i + T A_i x_k + (T^2/2) x_k' F_i x_k| [m] at x (x_k = x[:k]; A the
    last m rows of ``rows``)."""
    m, k = F.shape[0], F.shape[1]
    start = upper.size - m
    worst = 0.0
    for r in range(m):
        quadratic = 0.0
        linear = 0.0
        for j in range(k):
            row = 0.0
            for l in range(k):  # noqa: E741
                row += F[r, j, l] * x[l]
            quadratic += row * x[j]
            linear += rows[3 + r, j] * x[j]
        bound = -f[r] / T - 0.5 * T * quadratic
        upper[start + r] = bound
        lower[start + r] = bound
        worst = max(worst, abs(f[r] + T * linear + 0.5 * T * T * quadratic))
    return worst


@njit(cache=True)
def qp_bounds(theta, q_lower, q_upper, speed_limit, T, centre, half_width, upper,
              lower):
    """The QP's bounds into upper, lower (n + 3 + m; the last m, the constraint
    rows', are left to the caller): the box max(-v, (q_lower - theta) / T) <= x <=
    min(v, (q_upper - theta) / T) [rad/s] (eqs. 41-42, as
    :func:`~drake_constrained.systems.controllers.base.step_box`), then the three
    tracking rows centre +- half_width [m/s]. Returns whether the box is empty."""
    n = theta.size
    empty = False
    for i in range(n):
        lo = max(-speed_limit[i], (q_lower[i] - theta[i]) / T)
        hi = min(speed_limit[i], (q_upper[i] - theta[i]) / T)
        lower[i] = lo
        upper[i] = hi
        empty = empty or lo > hi
    for x in range(3):
        lower[n + x] = centre[x] - half_width
        upper[n + x] = centre[x] + half_width
    return empty


class WorldQpTerms:
    """:func:`world_qp_terms` bound to one arm and constraint, into buffers of its
    own that every :meth:`evaluate` overwrites (nothing carries between calls).

    Attributes (after :meth:`evaluate`): gradient, p_WE, rows, f, F as in
    :func:`world_qp_terms`.
    """

    def __init__(self, chain: ChainData, D_W: np.ndarray, p_WC0: np.ndarray,
                 weight_k: float, weight_r: float, kink_branch: int):
        self.chain = chain
        self.D_W = np.ascontiguousarray(D_W, dtype=float)
        self.p_WC0 = np.ascontiguousarray(p_WC0, dtype=float)
        self.weight_k, self.weight_r = float(weight_k), float(weight_r)
        self.kink_branch = int(kink_branch)
        n, k, m = chain.axes.shape[0], chain.k, self.D_W.shape[1]
        self.gradient = np.empty(n)
        self.p_WE = np.empty(3)
        self.rows = np.empty((3 + m, n))
        self.f = np.empty(m)
        self.F = np.empty((m, k, k))

    def evaluate(self, theta: np.ndarray) -> tuple[float, float]:
        """(w_k, w_r) [m^3] at theta [rad]; the buffers filled."""
        c = self.chain
        return world_qp_terms(np.ascontiguousarray(theta, dtype=float), c.R_pre,
                              c.p_pre, c.axes, c.k, c.p_KC, self.D_W, self.p_WC0,
                              self.weight_k, self.weight_r, self.kink_branch,
                              self.gradient, self.p_WE, self.rows, self.f, self.F)
