"""The per-step program's terms for the ``plane`` and ``point`` kinds, compiled.

:func:`world_step_terms` evaluates, at theta~ = theta + T x [rad] (world frame W,
metres), the objective phi = weight_k w_k + weight_r w_r with its gradient in x,
the rows [p_e; f = D_W^T (p_WC - p_WC0)] (3 + m) [m] with their Jacobian in x,
and f's second derivatives, in one numba call on the chain's kinematics
(:mod:`~drake_constrained.maths.chain`); :class:`WorldStepProgram` holds one
arm's and constraint's constants for :mod:`~drake_constrained.maths.step_sqp`'s
loops, and :func:`step_box` is the box of eqs. 41-42 into buffers. The QP's terms
(:mod:`~drake_constrained.maths.step_qp`) are these at x = 0.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths._compiled_indices import constraint_hessians, world_indices
from drake_constrained.maths.chain import ChainData, chain_kinematics


@njit(cache=True)
def task_rows(Z, p_E, Jv_E, p_C, Jv_C, k, D_W, p_WC0, scale, rows, jacobian, hessians):
    """The rows [p_e; f = D_W^T (p_WC - p_WC0)] (3 + m) [m] into ``rows``, their
    Jacobian [Jv_WE; A] times ``scale`` (3 + m, n) into ``jacobian`` (scale T [s]
    for a Jacobian in x [rad/s], 1 for one in theta), and f's second derivatives
    (m, k, k) [m/rad^2] into ``hessians`` unless it is empty, from the chain's
    kinematics at one configuration (:func:`~.chain.chain_kinematics`' outputs)."""
    n = Jv_E.shape[1]
    m = D_W.shape[1]
    for x_ in range(3):
        rows[x_] = p_E[x_]
        for i in range(n):
            jacobian[x_, i] = scale * Jv_E[x_, i]
    for r in range(m):
        f = 0.0
        for x_ in range(3):
            f += D_W[x_, r] * (p_C[x_] - p_WC0[x_])
        rows[3 + r] = f
        for i in range(n):
            a = 0.0
            if i < k:
                for x_ in range(3):
                    a += D_W[x_, r] * Jv_C[x_, i]
            jacobian[3 + r, i] = scale * a
    if hessians.size:
        constraint_hessians(Z, Jv_C, D_W, hessians)


@njit(cache=True)
def world_step_terms(
    x,
    theta,
    T,
    weight_k,
    weight_r,
    want_k,
    want_r,
    kink_branch,
    R_pre,
    p_pre,
    axes,
    k,
    p_KC,
    D_W,
    p_WC0,
    grad,
    rows,
    jacobian,
    hessians,
):
    """phi, with grad (n), rows [p_e; f] (3 + m) and their jacobian in x filled;
    and f's second derivatives in theta~ (m, k, k) [m/rad^2] into ``hessians``
    unless it is empty (:func:`~._compiled_indices.constraint_hessians`)."""
    n = x.size
    q = theta + T * x
    Z, p_E, Jv_E, J_kp, p_C, Jv_C = chain_kinematics(q, R_pre, p_pre, axes, k, p_KC)
    grad_k = np.empty(n)
    grad_r = np.empty(n)
    wk, wr = world_indices(Z, Jv_E, J_kp, Jv_C, D_W, want_k, want_r, kink_branch, grad_k, grad_r)
    for i in range(n):
        g = 0.0
        if want_k:
            g += weight_k * grad_k[i]
        if want_r:
            g += weight_r * grad_r[i]
        grad[i] = T * g
    task_rows(Z, p_E, Jv_E, p_C, Jv_C, k, D_W, p_WC0, T, rows, jacobian, hessians)
    value = 0.0
    if weight_k != 0.0:
        value += weight_k * wk
    if weight_r != 0.0:
        value += weight_r * wr
    return value


@njit(cache=True)
def linear_rows_into(x, matrix, rows, jacobian):
    """The program's linear rows after its 3 + m: rows[start + r] = matrix[r] . x,
    jacobian[start + r] = matrix[r], start = rows.size - matrix.shape[0] (none when
    ``matrix`` is empty: the plain program)."""
    start = rows.size - matrix.shape[0]
    for r in range(matrix.shape[0]):
        value = 0.0
        for i in range(x.size):
            value += matrix[r, i] * x[i]
            jacobian[start + r, i] = matrix[r, i]
        rows[start + r] = value


@njit(cache=True)
def program_terms(x, grad, rows, jacobian, evaluation):
    """:class:`WorldStepProgram`'s evaluation at x [rad/s] (phi; grad, rows and
    jacobian filled), the SQP loop's ``evaluate``: :func:`world_step_terms`, then
    the linear rows (:func:`linear_rows_into`). ``evaluation`` = (theta [rad],
    world_step_terms' constants from T to p_WC0, its Hessians' buffer, the linear
    rows' matrix): :attr:`WorldStepProgram.evaluation`."""
    theta, constants, hessians, linear_rows = evaluation
    value = world_step_terms(x, theta, *constants, grad, rows, jacobian, hessians)
    if linear_rows.shape[0]:
        linear_rows_into(x, linear_rows, rows, jacobian)
    return value


class WorldTerms:
    """One arm's chain, a world-direction constraint (D_W [-], p_WC0 [m] in W) and
    the objective's weights: what :func:`world_step_terms` reads besides theta, x
    and the period. A zero weight skips that index's gradient."""

    def __init__(
        self,
        chain: ChainData,
        D_W: np.ndarray,
        p_WC0: np.ndarray,
        weight_k: float,
        weight_r: float,
        kink_branch: int,
    ):
        self.chain = chain
        self.D_W = np.ascontiguousarray(D_W, dtype=float)
        self.p_WC0 = np.ascontiguousarray(p_WC0, dtype=float)
        self.kink_branch = int(kink_branch)
        self.set_weights(weight_k, weight_r)

    def set_weights(self, weight_k: float, weight_r: float) -> None:
        """The objective's weights on w_k and w_r (e.g. a tuned alpha's)."""
        self.weight_k, self.weight_r = float(weight_k), float(weight_r)
        self._refresh_arguments()

    def _refresh_arguments(self) -> None:
        """Remake what holds the weights (subclasses' argument tuples)."""

    def term_constants(self, period: float) -> tuple:
        """:func:`world_step_terms`' arguments from T = ``period`` [s] to p_WC0 (those
        after theta), made once, not per call."""
        return (
            period,
            self.weight_k,
            self.weight_r,
            self.weight_k != 0.0,
            self.weight_r != 0.0,
            self.kink_branch,
            *self.chain,  # R_pre, p_pre, axes, k, p_KC: the kernel's order
            self.D_W,
            self.p_WC0,
        )


class WorldStepProgram(WorldTerms):
    """The per-step evaluation for the ``plane`` and ``point`` kinds, compiled.

    Rows are [p_e(theta~) [m]; f(theta~) = D_W^T (p_WC - p_WC0) [m]], theta~ =
    theta + T x; ``theta`` is set per step. Weights are the objective's (negative:
    it is minimised).
    """

    def __init__(
        self,
        chain: ChainData,
        D_W: np.ndarray,
        p_WC0: np.ndarray,
        period: float,
        weight_k: float,
        weight_r: float,
        kink_branch: int,
    ):
        self.period = float(period)
        self.theta = np.zeros(chain.axes.shape[0])
        self._no_hessians = np.empty((0, 0, 0))
        #: Linear rows (r, n) on x after the 3 + m (the servo's torque rows,
        #: :mod:`~drake_constrained.laws.servo_torque`); none: the plain program.
        self.linear_rows = np.zeros((0, chain.axes.shape[0]))
        super().__init__(chain, D_W, p_WC0, weight_k, weight_r, kink_branch)

    def set_linear_rows(self, matrix: np.ndarray) -> None:
        """Linear rows (r, n) after the 3 + m (e.g. a buffer rewritten every step);
        the rows' count is :attr:`rows` from then on."""
        self.linear_rows = matrix
        self._refresh_arguments()

    def set_period(self, period: float) -> None:
        """The step's period T' [s] in theta~ = theta + T' x (T, or less behind the
        predicted servo's lead)."""
        if period != self.period:
            self.period = float(period)
            self._refresh_arguments()

    def _refresh_arguments(self) -> None:
        # Made again only when a weight or the period changes.
        self._term_arguments = self.term_constants(self.period)

    @property
    def rows(self) -> int:
        return 3 + self.D_W.shape[1] + self.linear_rows.shape[0]

    @property
    def evaluation(self) -> tuple:
        """:func:`program_terms`' ``evaluation`` at this step's theta."""
        return self.theta, self._term_arguments, self._no_hessians, self.linear_rows

    def __call__(self, x, grad, rows, jacobian) -> float:
        return program_terms(x, grad, rows, jacobian, self.evaluation)


@njit(cache=True)
def step_box(theta, q_lower, q_upper, speed_limit, T, lower, upper):
    """The SQP's box on x [rad/s] into lower, upper: np.maximum(-v, (q_lower -
    theta) / T), np.minimum(v, (q_upper - theta) / T), then lower =
    np.minimum(lower, upper) (``SqpController.step_bounds``; numpy's choices at
    ties and NaN: the first argument), without numpy's per-call cost. Returns
    whether the joint-limit box was empty before that cut (``StepBox.bounds``'
    flag)."""
    empty = False
    for i in range(theta.size):
        lo = _maximum(-speed_limit[i], (q_lower[i] - theta[i]) / T)
        hi = _minimum(speed_limit[i], (q_upper[i] - theta[i]) / T)
        empty = empty or lo > hi
        lower[i] = _minimum(lo, hi)
        upper[i] = hi
    return empty


@njit(cache=True)
def _maximum(a, b):
    """np.maximum's choice: the first argument at ties and where it is NaN."""
    return a if (a >= b or a != a) else b


@njit(cache=True)
def _minimum(a, b):
    """np.minimum's choice: the first argument at ties and where it is NaN."""
    return a if (a <= b or a != a) else b


@njit(cache=True)
def braking_rate_limit(theta, q_lower, q_upper, a_max, delay, previous, change, lower, upper):
    """The box [lower, upper] [rad/s] at theta [rad] cut to brake, then rate-limited
    around ``previous`` by ``change`` = a_max T, in place: laws/problem.py
    ``braking_box`` then ``rate_limited_box`` (their numpy operations in their
    order, numpy's choices at ties), without numpy's per-call cost."""
    delay2 = delay * delay
    for i in range(theta.size):
        to_upper = _maximum(q_upper[i] - theta[i], 0.0)
        to_lower = _maximum(theta[i] - q_lower[i], 0.0)
        up = a_max * (np.sqrt(delay2 + 2.0 * to_upper / a_max) - delay)
        down = a_max * (np.sqrt(delay2 + 2.0 * to_lower / a_max) - delay)
        hi = _maximum(_minimum(upper[i], up), lower[i])
        lo = _minimum(_maximum(lower[i], -down), hi)
        lower[i] = _minimum(_maximum(previous[i] - change, lo), hi)
        upper[i] = _minimum(_maximum(previous[i] + change, lo), hi)


@njit(cache=True)
def lookahead_tube_into(p_e0, p_d_next, p_d_dot, p_d_ahead, aimed, delta, period, tau, lo, hi):
    """laws/problem.py ``lookahead_tube`` into lo, hi [m] (its numpy operations in
    their order, numpy's choices at ties): aimed at ``p_d_ahead`` where ``aimed``,
    else extrapolated along p_d_dot."""
    share = period / (period + tau)
    for i in range(3):
        lower, upper = p_d_next[i] - delta, p_d_next[i] + delta
        if aimed:
            ahead = p_d_ahead[i] - p_e0[i]
        else:
            ahead = p_d_next[i] + tau * p_d_dot[i] - p_e0[i]
        lo[i] = _minimum(_maximum(p_e0[i] + share * (ahead - delta), lower), upper)
        hi[i] = _minimum(_maximum(p_e0[i] + share * (ahead + delta), lower), upper)
