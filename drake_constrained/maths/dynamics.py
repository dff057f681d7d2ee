"""The arm's inverse dynamics on its chain, compiled: M(q), C(q, v) v - tau_g(q).

Behind Drake's servo every control step predicts the servo's request at the
plant's next state (:mod:`~drake_constrained.laws.servo_torque`): the mass matrix
and the bias term there. From Python, Drake's ``CalcMassMatrix`` and
``CalcBiasTerm`` with the state set are three pybind calls and copies (~15-20 us
of a ~100 us step); on the chain of revolute joints (:mod:`.chain`'s constants)
both follow from recursive Newton-Euler in W, in one numba call.

Each arm joint j's child frame M_j carries the bodies it moves rigidly (up to the
next arm joint; any other joint at its default, at rest, as the servo's plant
holds them: their mass, first moment and rotational inertia lumped into M_j, as
:mod:`.gravity` lumps the first two). With z_i joint i's axis and o_i M_i's origin
(on the axis) in W, the forward pass from the welded base (at rest, accelerating
at a_0: -g for gravity, 0 without)

    a_i = a_{i-1} + alpha_{i-1} x d_i + w_{i-1} x (w_{i-1} x d_i),   d_i = o_i - o_{i-1},
    w_i = w_{i-1} + z_i v_i,   alpha_i = alpha_{i-1} + z_i vd_i + w_{i-1} x z_i v_i,

each lumped body's force and moment about its o_i (h_i = m_i (c_i - o_i), I_i its
rotational inertia about o_i, both in W)

    f_i = m_i a_i + alpha_i x h_i + w_i x (w_i x h_i),
    n_i = I_i alpha_i + w_i x I_i w_i + h_i x a_i,

summed from the tip (N_i = n_i + N_{i+1} + (o_{i+1} - o_i) x F_{i+1}) give
tau_i = z_i . N_i, the generalised force of joint i: M vd + C v - tau_g with a_0 =
-g. M's columns are the passes at v = 0, vd = e_j, a_0 = 0 (n + 1 passes of
O(n): a few microseconds for seven joints). Agrees with Drake's to round-off
(tests: ``CalcMassMatrix``, ``CalcBiasTerm``, ``CalcInverseDynamics`` to 1e-10).
Units: kg, m, s, N m; the arm's joints in chain order (plant velocities ``v_indices``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from drake_constrained.maths.chain import axis_rotation
from drake_constrained.maths.gravity import chain_gravity, gravity_data, lumped_bodies
from drake_constrained.maths.robot import Arm


class DynamicsData(NamedTuple):
    """The chain's constants for :func:`chain_inverse_dynamics` (W, m, kg), in the
    order of its arguments after q, v (and of :func:`servo_rows`' last ones).

    Attributes:
        R_pre, p_pre, axes: :class:`~drake_constrained.maths.chain.ChainData`'s.
        masses: (n,) m_j, the mass rigidly moved by M_j [kg].
        moments: (n, 3) its first moment about M_j's origin, in M_j [kg m].
        inertias: (n, 3, 3) its rotational inertia about M_j's origin, in M_j [kg m^2].
        gravity: (3,) the plant's gravity vector in W [m/s^2].
    """

    R_pre: np.ndarray
    p_pre: np.ndarray
    axes: np.ndarray
    masses: np.ndarray
    moments: np.ndarray
    inertias: np.ndarray
    gravity: np.ndarray


def dynamics_data(arm: Arm) -> DynamicsData:
    """The lumped inertias per arm joint, read from the plant at its defaults
    (:func:`~drake_constrained.maths.gravity.lumped_bodies`; the masses and first
    moments :func:`~drake_constrained.maths.gravity.gravity_data`'s, so that
    gravity's share of the bias is the gravity kernel's to round-off)."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(np.zeros(arm.n)))
    inertias = np.zeros((arm.n, 3, 3))
    for j, X_MB, body in lumped_bodies(arm, context):
        # M_BBo_B re-expressed in M, then about M's origin: M_BMo_M.
        spatial = body.default_spatial_inertia().ReExpress(X_MB.rotation())
        inertias[j] += (
            spatial.Shift(-X_MB.translation()).CalcRotationalInertia().CopyToFullMatrix3()
        )
    gravity = gravity_data(arm)
    return DynamicsData(
        R_pre=gravity.R_pre,
        p_pre=gravity.p_pre,
        axes=gravity.axes,
        masses=gravity.masses,
        moments=gravity.moments,
        inertias=inertias,
        gravity=gravity.gravity,
    )


@njit(cache=True)
def _add_cross(a, b, out, scale=1.0):
    """out += scale (a x b), 3-vectors."""
    out[0] += scale * (a[1] * b[2] - a[2] * b[1])
    out[1] += scale * (a[2] * b[0] - a[0] * b[2])
    out[2] += scale * (a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def _add_product(A, b, out):
    """out += A b, A (3, 3)."""
    for x in range(3):
        out[x] += A[x, 0] * b[0] + A[x, 1] * b[1] + A[x, 2] * b[2]


@njit(cache=True)
def _chain_in_world(q, R_pre, p_pre, axes, moments, inertias):
    """(Z, O, H, I): each joint's axis z_i, M_i's origin o_i, the lumped first
    moment h_i and rotational inertia about o_i, all in W, at q [rad]."""
    n = q.size
    Z = np.zeros((n, 3))
    O = np.zeros((n, 3))
    H = np.zeros((n, 3))
    inertia = np.empty((n, 3, 3))
    R = np.eye(3)  # R_WM_{i-1}, then R_WF_i, then R_WM_i
    RF = np.empty((3, 3))
    RI = np.empty((3, 3))
    p = np.zeros(3)
    for i in range(n):
        for x in range(3):
            p[x] += R[x, 0] * p_pre[i, 0] + R[x, 1] * p_pre[i, 1] + R[x, 2] * p_pre[i, 2]
        for x in range(3):
            for y in range(3):
                RF[x, y] = (
                    R[x, 0] * R_pre[i, 0, y] + R[x, 1] * R_pre[i, 1, y] + R[x, 2] * R_pre[i, 2, y]
                )
        turn = axis_rotation(axes[i], q[i])
        for x in range(3):
            for y in range(3):
                R[x, y] = RF[x, 0] * turn[0, y] + RF[x, 1] * turn[1, y] + RF[x, 2] * turn[2, y]
        O[i] = p
        _add_product(R, axes[i], Z[i])
        _add_product(R, moments[i], H[i])
        for x in range(3):
            for y in range(3):
                RI[x, y] = (
                    R[x, 0] * inertias[i, 0, y]
                    + R[x, 1] * inertias[i, 1, y]
                    + R[x, 2] * inertias[i, 2, y]
                )
        for x in range(3):
            for y in range(3):
                inertia[i, x, y] = RI[x, 0] * R[y, 0] + RI[x, 1] * R[y, 1] + RI[x, 2] * R[y, 2]
    return Z, O, H, inertia


@njit(cache=True)
def _newton_euler(Z, O, H, inertia, masses, v, vd, a_base, F, N, tau):
    """tau (n,) [N m]: the joints' generalised forces for (v, vd) from a base at rest
    accelerating at ``a_base`` [m/s^2] (module docstring); F, N (n, 3) scratch."""
    n = v.size
    w = np.zeros(3)
    alpha = np.zeros(3)
    a = a_base.copy()
    d = np.empty(3)
    wd = np.empty(3)
    Iw = np.empty(3)
    for i in range(n):
        for x in range(3):
            d[x] = O[i, x] - (O[i - 1, x] if i > 0 else 0.0)
        # a_i from a_{i-1}: alpha_{i-1} x d + w_{i-1} x (w_{i-1} x d).
        _add_cross(alpha, d, a)
        wd[:] = 0.0
        _add_cross(w, d, wd)
        _add_cross(w, wd, a)
        # alpha_i, w_i: + z_i vd_i + w_{i-1} x z_i v_i, + z_i v_i.
        _add_cross(w, Z[i], alpha, v[i])
        for x in range(3):
            alpha[x] += Z[i, x] * vd[i]
            w[x] += Z[i, x] * v[i]
        f, m = F[i], N[i]
        for x in range(3):
            f[x] = masses[i] * a[x]
            m[x] = 0.0
            Iw[x] = 0.0
        _add_cross(alpha, H[i], f)
        wd[:] = 0.0
        _add_cross(w, H[i], wd)
        _add_cross(w, wd, f)
        _add_product(inertia[i], alpha, m)
        _add_product(inertia[i], w, Iw)
        _add_cross(w, Iw, m)
        _add_cross(H[i], a, m)
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            for x in range(3):
                F[i, x] += F[i + 1, x]
                N[i, x] += N[i + 1, x]
                d[x] = O[i + 1, x] - O[i, x]
            _add_cross(d, F[i + 1], N[i])
        tau[i] = Z[i, 0] * N[i, 0] + Z[i, 1] * N[i, 1] + Z[i, 2] * N[i, 2]


@njit(cache=True)
def chain_inverse_dynamics(q, v, R_pre, p_pre, axes, masses, moments, inertias, gravity):
    """(M(q) (n, n) [kg m^2], C(q, v) v - tau_g(q) (n,) [N m]) at q [rad], v [rad/s]
    (module docstring)."""
    n = q.size
    Z, O, H, inertia = _chain_in_world(q, R_pre, p_pre, axes, moments, inertias)
    zero = np.zeros(n)
    F = np.empty((n, 3))
    N = np.empty((n, 3))
    column = np.empty(n)
    M = np.empty((n, n))
    unit = np.zeros(n)
    at_rest = np.zeros(3)
    for j in range(n):
        unit[j] = 1.0
        _newton_euler(Z, O, H, inertia, masses, zero, unit, at_rest, F, N, column)
        M[:, j] = column
        unit[j] = 0.0
    bias = np.empty(n)
    _newton_euler(Z, O, H, inertia, masses, v, zero, -gravity, F, N, bias)
    return M, bias


@njit(cache=True)
def servo_rows(
    theta,
    v1,
    theta_0,
    time_step,
    gain,
    gravity_time,
    actuation,
    bound,
    gravity_bound,
    R_pre,
    p_pre,
    axes,
    masses,
    moments,
    inertias,
    gravity,
):
    """(matrix (2r, n), lower (2r,), upper (2r,)): the servo's torque rows of one
    step (:meth:`~drake_constrained.laws.servo_torque.ServoTorque.rows_for`), in
    one call. ``actuation`` (r, n): B^+ on the arm's joints; the request's rows
    L = K_v B^+ M(q_1), b = B^+ (C v_1 - tau_g)(q_1) - L v_1 at q_1 = theta + dt v_1
    within +-``bound``, then gravity's, (T' + h) d(-B^+ tau_g)/dq at theta_0 with
    -B^+ tau_g(theta_0) within +-``gravity_bound`` (relaxed to "no further").
    Units: rad, rad/s, s, 1/s, N m."""
    n = theta.size
    r = actuation.shape[0]
    q1 = theta + time_step * v1
    M, bias = chain_inverse_dynamics(q1, v1, R_pre, p_pre, axes, masses, moments, inertias, gravity)
    tau, dtau = chain_gravity(theta_0, R_pre, p_pre, axes, masses, moments, gravity)
    matrix = np.empty((2 * r, n))
    lower = np.empty(2 * r)
    upper = np.empty(2 * r)
    for a in range(r):
        b = 0.0
        g = 0.0
        for j in range(n):
            b += actuation[a, j] * bias[j]
            g -= actuation[a, j] * tau[j]
        for c in range(n):
            BM = 0.0
            dg = 0.0
            for j in range(n):
                BM += actuation[a, j] * M[j, c]
                dg -= actuation[a, j] * dtau[j, c]
            matrix[a, c] = gain * BM
            matrix[r + a, c] = gravity_time * dg
        for c in range(n):
            b -= matrix[a, c] * v1[c]
        lower[a] = -bound[a] - b
        upper[a] = bound[a] - b
        lower[r + a] = min(-gravity_bound[a] - g, 0.0)
        upper[r + a] = max(gravity_bound[a] - g, 0.0)
    return matrix, lower, upper


class CompiledDynamics:
    """:func:`chain_inverse_dynamics` bound to one arm's :class:`DynamicsData`."""

    def __init__(self, arm: Arm):
        self.data = dynamics_data(arm)

    def at(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M [kg m^2], C v - tau_g [N m]) at the arm's q [rad], v [rad/s]."""
        return chain_inverse_dynamics(
            np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(v, dtype=float), *self.data
        )
