"""The ``sqp-daqp`` law's step in the ideal loop as one compiled call, on packed buffers.

In its plain setting (the box over T without a rate limit, the tube p_d(t+T) +-
delta without a look-ahead, no linear rows) the law's step is: the tube's rows,
the box (:func:`~drake_constrained.maths.step_terms.step_box`), the SQP's loop
compiled (:data:`~drake_constrained.maths.step_sqp.compiled_sqp_loop`) and the
BFGS matrix it reached back into the law's state. :class:`PlainStep` makes that
one numba call (:func:`_plain_step`) with the numbers of the law's general path
(the same functions on the same values), without the Python per step around
:func:`~drake_constrained.maths.step_sqp.solve` (its tuples, its result's copies,
the box's and the tube's calls: ~55 % of the law's step before,
``benchmarks/sqp_profile.py``).

Packed: numba's dispatch unboxes every array argument (~0.2 us each on the
machine of benchmarks/README.md's i27o section), and the loop takes ~40 (the
chain's constants, daqp's structs, the loop's scratch). Here they are views of
four buffers, one per dtype (float64, int32, int64, bool), cut in the kernel by
:func:`_cut` (the one layout, also what Python reads back); what a step passes
is theta, the warm start, p_d(t+T), the state and those four.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths import daqp_native, sqp_loop
from drake_constrained.maths.packed import (
    DAQP_STRUCT_WORDS,
    cut_constants,
    cut_daqp_structs,
    fill_constants,
    take,
    term_constants,
    term_scalars,
)
from drake_constrained.maths.step_sqp import DEFAULT_OPTIONS, compiled_sqp_loop
from drake_constrained.maths.step_terms import step_box


@njit(cache=True)
def _cut(f64, i32, i64, flags, n, rows, m):
    """The views of the packed buffers, in one order (module docstring):
    (the chain's and the constraint's constants, the box's, the rows' bounds, the
    loop's scratch in :func:`~.sqp_loop.sqp_loop`'s order, daqp's buffers in
    :func:`~.daqp_native.quadprog`'s, the empty Hessians' and linear rows'
    arrays). n variables, ``rows`` = 3 + m rows."""
    constants, (q_lower, q_upper, speed_limit), o = cut_constants(f64, n, m)
    lower, o = take(f64, o, n)
    upper, o = take(f64, o, n)
    row_lower, o = take(f64, o, rows)
    row_upper, o = take(f64, o, rows)
    points, o = take(f64, o, 2 * n)
    gradients, o = take(f64, o, 2 * n)
    full_gradients, o = take(f64, o, 2 * n)
    values, o = take(f64, o, 2 * rows)
    jacobians, o = take(f64, o, 2 * rows * n)
    B, o = take(f64, o, n * n)
    H, o = take(f64, o, n * n)
    upper_bounds, o = take(f64, o, n + rows)
    lower_bounds, o = take(f64, o, n + rows)
    primal_start, o = take(f64, o, n)
    answer, o = take(f64, o, n)
    d, o = take(f64, o, n)
    lam, o = take(f64, o, n + rows)
    setup_time, o = take(f64, o, 1)
    s = 0
    senses, s = take(i32, s, 2 * (n + rows))
    restart_senses, s = take(i32, s, n + rows)
    sense_copy, s = take(i32, s, n + rows)
    (problem, settings, result, workspace), w = cut_daqp_structs(i64)
    scratch = (
        points.reshape((2, n)),
        gradients.reshape((2, n)),
        full_gradients.reshape((2, n)),
        values.reshape((2, rows)),
        jacobians.reshape((2, rows, n)),
        senses.reshape((2, n + rows)),
        B.reshape((n, n)),
        H.reshape((n, n)),
        flags[:rows],
        upper_bounds,
        lower_bounds,
        primal_start,
        restart_senses,
        answer,
    )
    qp_buffers = (problem, settings, result, workspace, sense_copy, setup_time, d, lam)
    empty = f64[:0]
    return (
        constants,
        (q_lower, q_upper, speed_limit, lower, upper),
        (row_lower, row_upper),
        scratch,
        qp_buffers,
        (empty.reshape((0, 0, 0)), empty.reshape((0, n))),
        (o, s, w),
    )


@njit(cache=True)
def _plain_step(theta, previous, p_d_next, state, f64, i32, i64, flags, sizes, scalars):
    """:class:`PlainStep`'s call: the tube's rows p_d(t+T) -+ delta into the rows'
    bounds (``Tube.plain``'s subtractions; the m constraint rows' stay 0), the box
    (``step_box``), the compiled loop from ``previous`` with the BFGS matrix
    ``state`` (n * n), and, where it converged to a finite answer, the matrix it
    reached back into ``state``. ``sizes`` = (n, rows, m); ``scalars`` = (delta
    [m], T [s], rho, world_step_terms' scalars (T, the weights, their flags, the
    kink branch, k), the loop's tolerances). Returns (that success, the loop's
    status, iterations, evaluations, daqp's last flag)."""
    n, rows, m = sizes
    delta, period, rho, terms, tolerances = scalars
    constants, box, bounds, scratch, qp_buffers, empties, _ = _cut(f64, i32, i64, flags, n, rows, m)
    q_lower, q_upper, speed_limit, lower, upper = box
    row_lower, row_upper = bounds
    for i in range(3):
        row_lower[i] = p_d_next[i] - delta
        row_upper[i] = p_d_next[i] + delta
    step_box(theta, q_lower, q_upper, speed_limit, period, lower, upper)
    status, iterations, evaluations, qp_code = compiled_sqp_loop(
        (theta, term_constants(terms, constants), empties[0], empties[1]),
        qp_buffers,
        previous,
        lower,
        upper,
        row_lower,
        row_upper,
        rho,
        state.reshape((n, n)),
        *tolerances,
        *scratch,
        qp_buffers[6],
        qp_buffers[7],
    )
    answer, B = scratch[-1], scratch[6]
    ok = status == sqp_loop.CONVERGED
    for i in range(n):
        ok = ok and np.isfinite(answer[i])
    if ok:
        for i in range(n):
            for j in range(n):
                state[i * n + j] = B[i, j]
    return ok, status, iterations, evaluations, qp_code


class PlainStep:
    """The plain step (module docstring) of one law: ``program`` its
    :class:`~drake_constrained.maths.step_terms.WorldStepProgram` (no linear rows;
    its weights and period read at each call), ``box`` = (q_lower, q_upper [rad],
    v [rad/s], T [s]), the tube's half-width ``delta`` [m] and rho. Its buffers are
    its own (nothing carries between calls but what the caller passes)."""

    def __init__(self, program, box, delta: float, rho: float):
        chain = program.chain
        n, m = chain.axes.shape[0], program.D_W.shape[1]
        rows = 3 + m
        self.sizes = (n, rows, m)
        self.f64 = np.zeros(0)
        self.i32 = np.zeros(4 * (n + rows), dtype=np.int32)
        self.i64 = np.zeros(sum(DAQP_STRUCT_WORDS), dtype=np.int64)
        self.flags = np.zeros(rows, dtype=np.bool_)
        # The float buffer's size from the layout itself, cut from a buffer larger
        # than any layout of these sizes (one source for the offsets).
        bound = 16 * (n + rows + 2) ** 2
        size = _cut(np.zeros(bound), self.i32, self.i64, self.flags, n, rows, m)[-1][0]
        self.f64 = np.zeros(size)
        views = _cut(self.f64, self.i32, self.i64, self.flags, n, rows, m)
        fill_constants(views[0], views[1][:3], chain, program.D_W, program.p_WC0, box)
        views[4][1][:] = daqp_native.settings(DEFAULT_OPTIONS.qp_primal_tolerance)
        #: The answer's view (the loop's ``answer``).
        self.answer = views[3][-1]
        self._fixed = (float(delta), float(box[3]), float(rho))
        self._tolerances = tuple(DEFAULT_OPTIONS[:-1])
        self.program = program
        self._seen = None  # the program's term arguments the scalars were made from
        self._scalars = None

    def __call__(self, theta, previous, p_d_next, state):
        """The step's command x [rad/s] from theta [rad], the warm start
        ``previous`` [rad/s], p_d(t+T) [m] and the carried BFGS matrix ``state``
        (n * n, float64, updated in place); ``None`` where the loop did not converge
        to a finite x (``state`` then untouched: the caller's general path solves
        the step again, the same numbers, and retries)."""
        terms = self.program._term_arguments
        if terms is not self._seen:  # the weights or the period changed
            self._seen = terms
            self._scalars = (*self._fixed, term_scalars(terms), self._tolerances)
            self._buffers = (self.f64, self.i32, self.i64, self.flags, self.sizes, self._scalars)
        if _plain_step(theta, previous, p_d_next, state, *self._buffers)[0]:
            return self.answer.copy()
        return None
