"""The QP controller's per-step terms for the ``plane`` and ``point`` kinds, compiled.

The linearised QP of :mod:`~drake_constrained.systems.controllers.qp` needs, at
theta(t) [rad] (world frame W, metres):

    p_WE, Jv_WE (3, n)                 the tube rows
    g = w_k' grad w_k + w_r' grad w_r  the objective's weighted index gradient [m^3/rad]
    f = D_W^T (p_WC - p_WC0) (m,)      the constraint residual [m]
    A = D_W^T Jv_WC (m, k)             its Jacobian [m/rad]
    F_i = d^2 f_i / d theta^2 (k, k)   its second derivatives [m/rad^2]

These are the SQP's step terms (:func:`~drake_constrained.maths.step_terms.world_step_terms`:
the chain's kinematics, Drake's numbers to round-off, and the indices' gradients
in one numba call) at its x = 0 for a unit period, where theta~ = theta and the
derivatives in x are those in theta, with the kernel's Hessian output for F.
For a point moved by revolute joints 1..k, d Jv[:, j] / d theta_l = z_min(j,l) x
Jv[:, max(j,l)] (z_i the world joint axes; the ``kinematics`` module docstring), so

    F_i[j, l] = D_W[:, i] . (z_min(j,l) x Jv_WC[:, max(j,l)])     j, l < k,

symmetric by construction, as a Hessian is
(:func:`~drake_constrained.maths._compiled_indices.constraint_hessians`; it is
:meth:`~drake_constrained.maths.constraint.Constraint.jacobian_derivative`'s
first k columns). :func:`qp_bounds` and :func:`second_order_row` then fill the
QP's bounds without leaving compiled code; :func:`tube_step` is the whole step,
and :class:`TubeStep` calls it on packed buffers (a few arrays for numba's
dispatch to unbox, not ~33).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths import daqp_native
from drake_constrained.maths.packed import (
    DAQP_STRUCT_WORDS,
    cut_constants,
    cut_daqp_structs,
    fill_constants,
    take,
    term_constants,
    term_scalars,
)
from drake_constrained.maths.step_terms import WorldTerms, world_step_terms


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
def qp_bounds(theta, q_lower, q_upper, speed_limit, T, centre, half_width, upper, lower):
    """The QP's bounds into upper, lower (n + 3 + m; the last m, the constraint
    rows', are left to the caller): the box max(-v, (q_lower - theta) / T) <= x <=
    min(v, (q_upper - theta) / T) [rad/s] (eqs. 41-42, as
    :func:`~drake_constrained.laws.problem.step_box`), then the three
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


class WorldQpTerms(WorldTerms):
    """The module docstring's terms for one arm and constraint, into buffers of its
    own that every :meth:`evaluate` overwrites (nothing carries between calls).

    Built from :class:`~drake_constrained.maths.step_terms.WorldTerms`' arguments
    (chain, D_W, p_WC0, weight_k, weight_r, kink_branch). Attributes (after
    :meth:`evaluate`): gradient g (n,); p_WE (3,); f (m,); rows (3 + m, n), the
    QP's row matrix: Jv_WE in rows 0..2, then A in columns 0..k-1 of rows 3.. (the
    rest zero); F (m, k, k).
    """

    def __init__(self, *terms):
        super().__init__(*terms)
        n, k, m = self.chain.axes.shape[0], self.chain.k, self.D_W.shape[1]
        self._x = np.zeros(n)  # the step kernel's x: theta~ = theta
        self.gradient = np.empty(n)
        self._values = np.empty(3 + m)  # [p_WE; f]
        self.p_WE, self.f = self._values[:3], self._values[3:]
        self.rows = np.empty((3 + m, n))
        self.F = np.empty((m, k, k))

    def _refresh_arguments(self) -> None:
        #: world_step_terms' constants after theta, at a unit period.
        self.constants = self.term_constants(1.0)

    def evaluate(self, theta: np.ndarray) -> float:
        """Fill the buffers at theta [rad]; returns w_k' w_k + w_r' w_r [m^3]."""
        return world_step_terms(
            self._x,
            np.ascontiguousarray(theta, dtype=float),
            *self.constants,
            self.gradient,
            self._values,
            self.rows,
            self.F,
        )


@njit(cache=True)
def _clip(x, lo, hi, out):
    """np.minimum(np.maximum(x, lo), hi) element by element, numpy's choice at
    ties included (the first argument, so -0.0 stays -0.0 against 0.0)."""
    for i in range(x.size):
        v = x[i] if (x[i] >= lo[i] or x[i] != x[i]) else lo[i]
        out[i] = v if (v <= hi[i] or v != v) else hi[i]


@njit(cache=True)
def tube_step(
    theta,
    p_d_next,
    constants,
    q_lower,
    q_upper,
    speed_limit,
    T,
    delta,
    cost_scale,
    H,
    sense,
    previous,
    has_previous,
    tolerance,
    max_relinearisations,
    zero,
    gradient,
    values,
    rows,
    F,
    cost,
    upper,
    lower,
    x_hat,
    command,
    qp_buffers,
):
    """The QP controller's step for ``plane`` and ``point`` on daqp with the tube
    and the position-level row, compiled end to end: the terms at theta
    (:func:`~drake_constrained.maths.step_terms.world_step_terms`), the bounds, the
    cost -s T g, and the second-order row's solves by daqp's C call
    (:mod:`~drake_constrained.maths.daqp_native`), the row rebuilt at each
    solution while its model's residual exceeds ``tolerance`` [m] (at most
    ``max_relinearisations`` more solves). The same operations in the same order
    as the controller's Python fast path, so the same bits. ``constants``:
    world_step_terms' arguments after theta (:attr:`WorldQpTerms.constants`, a
    unit period); ``qp_buffers``: :attr:`~drake_constrained.maths.daqp_native.
    DaqpBuffers.arguments`.

    Returns (daqp's last flag, solves, whether the box is empty); the command
    [rad/s] is in ``command`` when the flag is > 0 (nothing is solved on an empty
    box, flag 0)."""
    n = theta.size
    x = qp_buffers[6]  # the QP's solution (DaqpBuffers.x)
    world_step_terms(zero, theta, *constants, gradient, values, rows, F)
    centre = np.empty(3)
    for i in range(3):
        centre[i] = (p_d_next[i] - values[i]) / T
    if qp_bounds(theta, q_lower, q_upper, speed_limit, T, centre, delta / T, upper, lower):
        return 0, 0, True
    for i in range(n):
        cost[i] = cost_scale * gradient[i]
    if has_previous:
        _clip(previous, lower[:n], upper[:n], x_hat)
    else:
        for i in range(n):
            x_hat[i] = 0.0
    f = values[3:]
    solves = 0
    while True:
        second_order_row(f, rows, F, x_hat, T, upper, lower)
        code = daqp_native.quadprog(
            H,
            cost,
            rows,
            upper,
            lower,
            sense,
            x_hat,
            False,
            *qp_buffers,
        )
        solves += 1
        if code <= 0:
            return code, solves, False
        _clip(x, lower[:n], upper[:n], command)
        residual = second_order_row(f, rows, F, command, T, upper, lower)
        if residual <= tolerance or solves > max_relinearisations:
            return code, solves, False
        for i in range(n):
            x_hat[i] = command[i]


@njit(cache=True)
def _cut(f64, i32, i64, n, m, k):
    """:class:`TubeStep`'s views of its packed buffers, in one order: (the chain's
    and the constraint's constants, the box's, :func:`tube_step`'s scratch from
    ``zero`` to ``command``, daqp's buffers in
    :func:`~.daqp_native.quadprog`'s order, the sizes used)."""
    rows = 3 + m
    constants, limits, o = cut_constants(f64, n, m)
    zero, o = take(f64, o, n)  # never written: theta~ = theta
    gradient, o = take(f64, o, n)
    values, o = take(f64, o, rows)
    jacobian, o = take(f64, o, rows * n)
    F, o = take(f64, o, m * k * k)
    cost, o = take(f64, o, n)
    upper, o = take(f64, o, n + rows)
    lower, o = take(f64, o, n + rows)
    x_hat, o = take(f64, o, n)
    command, o = take(f64, o, n)
    setup_time, o = take(f64, o, 1)
    x, o = take(f64, o, n)
    lam, o = take(f64, o, n + rows)
    sense_copy, s = take(i32, 0, n + rows)
    (problem, settings, result, workspace), w = cut_daqp_structs(i64)
    scratch = (
        zero,
        gradient,
        values,
        jacobian.reshape((rows, n)),
        F.reshape((m, k, k)),
        cost,
        upper,
        lower,
        x_hat,
        command,
    )
    qp_buffers = (problem, settings, result, workspace, sense_copy, setup_time, x, lam)
    return (
        constants,
        limits,
        scratch,
        qp_buffers,
        (o, s, w),
    )


@njit(cache=True)
def _packed_tube_step(
    theta, p_d_next, previous, has_previous, H, sense, f64, i32, i64, sizes, scalars
):
    """:func:`tube_step` on :class:`TubeStep`'s packed buffers (``sizes`` = (n, m,
    k); ``scalars`` = (T, delta, the cost's scale, the row's tolerance, the
    relinearisations, world_step_terms' scalars: its unit period, the weights,
    their flags, the kink branch, k))."""
    n, m, k = sizes
    period, delta, cost_scale, tolerance, relinearisations, terms = scalars
    constants, box, scratch, qp_buffers, _ = _cut(f64, i32, i64, n, m, k)
    zero, gradient, values, rows, F, cost, upper, lower, x_hat, command = scratch
    return tube_step(
        theta,
        p_d_next,
        term_constants(terms, constants),
        *box,
        period,
        delta,
        cost_scale,
        H,
        sense,
        previous,
        has_previous,
        tolerance,
        relinearisations,
        zero,
        gradient,
        values,
        rows,
        F,
        cost,
        upper,
        lower,
        x_hat,
        command,
        qp_buffers,
    )


class TubeStep:
    """:func:`tube_step` for one law as one call on packed buffers (numba's dispatch
    unboxes every array argument, ~0.2 us each on the machine of
    benchmarks/README.md's i27o section, and tube_step takes ~33): the buffers
    are views of three (float64, int32, int64) of its own, but daqp's Hessian H
    and senses ``sense``, which stay the caller's (daqp leaves its active set in
    the senses, and the caller's other paths solve on the same ones).

    ``terms`` a :class:`WorldQpTerms` (its weights read at each call), ``box`` =
    (q_lower, q_upper [rad], v [rad/s], T [s]), the tube's half-width ``delta``
    [m], the cost's scale (-s T), and the second-order row's ``tolerance`` [m]
    and ``relinearisations``. Attributes: ``command`` (n) the last step's command
    [rad/s], ``box_lower`` and ``box_upper`` its box (the views tube_step fills).
    """

    def __init__(
        self, terms, box, delta, cost_scale, H, sense, primal_tol, tolerance, relinearisations
    ):
        chain = terms.chain
        n, m, k = chain.axes.shape[0], terms.D_W.shape[1], int(chain.k)
        self.sizes = (n, m, k)
        self.i32 = np.zeros(n + 3 + m, dtype=np.int32)
        self.i64 = np.zeros(sum(DAQP_STRUCT_WORDS), dtype=np.int64)
        bound = 16 * (n + m + 5) ** 2 + m * k * k  # larger than any layout of these sizes
        size = _cut(np.zeros(bound), self.i32, self.i64, n, m, k)[-1][0]
        self.f64 = np.zeros(size)
        constants, limits, scratch, qp_buffers, _ = _cut(self.f64, self.i32, self.i64, n, m, k)
        fill_constants(constants, limits, chain, terms.D_W, terms.p_WC0, box)
        qp_buffers[1][:] = daqp_native.settings(primal_tol)
        self.command = scratch[-1]
        self.box_upper, self.box_lower = scratch[6][:n], scratch[7][:n]
        self._fixed = (
            float(box[3]),
            float(delta),
            float(cost_scale),
            float(tolerance),
            int(relinearisations),
        )
        self._H, self._sense = H, sense
        self._no_previous = np.zeros(n)
        self.terms = terms
        self._seen = None
        self._buffers = None

    def __call__(self, theta, p_d_next, previous):
        """(daqp's last flag, solves, whether the box is empty) of tube_step at
        theta [rad], p_d(t+T) [m] and the held command ``previous`` [rad/s] (``None``:
        a cold start); the command in :attr:`command` when the flag is > 0."""
        constants = self.terms.constants
        if constants is not self._seen:  # the weights changed
            self._seen = constants
            scalars = (*self._fixed, term_scalars(constants))
            self._buffers = (
                self._H,
                self._sense,
                self.f64,
                self.i32,
                self.i64,
                self.sizes,
                scalars,
            )
        has_previous = previous is not None
        return _packed_tube_step(
            np.ascontiguousarray(theta, dtype=float),
            np.ascontiguousarray(p_d_next, dtype=float),
            np.ascontiguousarray(previous, dtype=float) if has_previous else self._no_previous,
            has_previous,
            *self._buffers,
        )
