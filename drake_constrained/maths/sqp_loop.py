"""The SQP's loop, written once (:func:`sqp_loop`), and its compiled helpers.

The method is :mod:`~drake_constrained.maths.step_sqp`'s (its docstring: the QP
subproblem, the BFGS matrix and its restart, the l1 merit function, the stopping
tests); :func:`~drake_constrained.maths.step_sqp.solve` runs this loop. The loop
calls an evaluation and a QP solver by name, which :func:`loop_with` binds: to
the caller's Python ``evaluate`` and ``daqp.solve`` (the loop interpreted), or to
:func:`~drake_constrained.maths.step_terms.program_terms` and daqp's C call (the
loop compiled by numba end to end, no Python per iterate). One source, so the two
can differ only by their bindings and the compilation (tests/test_step_sqp.py
checks they do not, bit for bit).
"""

from __future__ import annotations

import types

import numpy as np
from numba import njit

#: How :func:`sqp_loop` ends (:class:`~drake_constrained.maths.step_sqp.SqpStatus`'s
#: values; plain ints: the compiled copy returns no enum).
CONVERGED, QP_FAILED, LINE_SEARCH_FAILED, ITERATION_LIMIT = 0, 1, 2, 3

#: daqp's constraint types: inequality, equality; active flags for a warm start.
_INEQUALITY, _EQUALITY = 0, 5
_ACTIVE_UPPER, _ACTIVE_LOWER = 1, 3


def sqp_loop(
    evaluation,
    qp_buffers,
    x0,
    lower,
    upper,
    row_lower,
    row_upper,
    rho,
    curvature,
    step_tolerance,
    feasibility_tolerance,
    optimality_tolerance,
    max_iterations,
    max_backtracks,
    points,
    gradients,
    full_gradients,
    values,
    jacobians,
    senses,
    B,
    H,
    equality,
    upper_bounds,
    lower_bounds,
    primal_start,
    restart_senses,
    answer,
    d,
    lam,
):
    """The SQP's loop (:mod:`~drake_constrained.maths.step_sqp`'s method), written
    once: :func:`~drake_constrained.maths.step_sqp.solve` runs it interpreted or
    compiled. It calls two functions by the global names ``evaluate`` and
    ``quadprog``, which each copy binds (:func:`loop_with`):

    - ``evaluate(x, grad, rows, jacobian, evaluation) -> phi`` fills grad, rows
      and jacobian at x;
    - ``quadprog(H, f, A, upper, lower, sense, primal_start, warm, qp_buffers) ->
      daqp's flag`` solves the QP into d and lam (``warm``: from ``primal_start``'s
      active set).

    On the arrays of an :class:`~drake_constrained.maths.step_sqp.SqpWorkspace`
    (its ``loop_arguments``);
    the answer into ``answer``, B stays in ``B``. Returns (status, iterations,
    evaluations, daqp's last flag). The small vector algebra is in the compiled
    helpers below: as numpy calls of ~1 us each it cost the interpreted copy
    more than the evaluations and the QPs together."""
    n = x0.size
    regularizer = max(2.0 * rho, 1e-8)  # on H's diagonal: daqp needs H > 0
    x, x_trial = points[0], points[1]
    grad, trial_grad = gradients[0], gradients[1]
    gradient, gradient_trial = full_gradients[0], full_gradients[1]
    c, trial_c = values[0], values[1]
    J, trial_J = jacobians[0], jacobians[1]
    sense, new_sense = senses[0], senses[1]
    _begin(x0, lower, upper, row_lower, row_upper, curvature, regularizer, x, B, H, sense, equality)
    phi = evaluate(x, grad, c, J, evaluation)  # noqa: F821 (bound by loop_with)
    evaluations = 1
    value = _objective_terms(phi, grad, x, rho, gradient)
    mu = 0.0
    # The first QP's active set: the constraints active at x0 (daqp reads them off
    # primal_start = 0, i.e. d = 0); later QPs start from the one before.
    warm = True
    previous_active = False  # no QP before the first
    qp_code = 0
    for iteration in range(1, max_iterations + 1):
        _qp_bounds(x, lower, upper, c, row_lower, row_upper, upper_bounds, lower_bounds)
        qp_code = quadprog(  # noqa: F821 (bound by loop_with)
            H, gradient, J, upper_bounds, lower_bounds, sense, primal_start, warm, qp_buffers
        )
        if _any_nonzero(B) and (qp_code <= 0 or _curvature_along(d, H) < 0.0):
            # A BFGS matrix gone indefinite (rounding in the rank-two updates, carried
            # from step to step in the Context) makes H indefinite: daqp fails, or
            # solves a model that is not convex, whose long step promises a decrease
            # the function does not give (d'Hd < 0; the line search then fails:
            # 668 of 4000 steps on case I at alpha = 0.995, delta = 0.1 mm, before
            # this check). Start B afresh and solve again, from no active set.
            _restart(B, H, regularizer, sense, restart_senses)
            qp_code = quadprog(  # noqa: F821 (bound by loop_with)
                H,
                gradient,
                J,
                upper_bounds,
                lower_bounds,
                restart_senses,
                primal_start,
                np.bool_(False),  # not a literal: it would compile quadprog again
                qp_buffers,
            )
        warm = False
        if qp_code <= 0:
            _copy(x, answer)
            return QP_FAILED, iteration, evaluations, qp_code
        step, predicted, linear, violation, lam_max, same_active = _after_qp(
            d,
            lam,
            gradient,
            H,
            c,
            row_lower,
            row_upper,
            equality,
            sense,
            previous_active,
            new_sense,
        )
        sense, new_sense = new_sense, sense
        previous_active = True
        if step <= step_tolerance and same_active:
            _clipped_step(x, d, 1.0, lower, upper, x_trial)
            _copy(x_trial, answer)
            return CONVERGED, iteration, evaluations, qp_code
        # The QP model's decrease (``predicted``): on a flat face of the objective
        # (theta7, or alpha = 1 away from theta3) d can be long while gaining nothing.
        if (
            predicted <= optimality_tolerance * (1.0 + abs(value))
            and violation <= feasibility_tolerance
        ):
            _copy(x, answer)
            return CONVERGED, iteration, evaluations, qp_code
        mu = max(mu, 1.5 * lam_max)
        merit = value + mu * violation
        # Directional derivative of the merit along d (d meets the linearised rows).
        slope = linear - mu * violation
        alpha = 1.0
        accepted = False
        value_trial = 0.0
        for _ in range(max_backtracks):
            _clipped_step(x, d, alpha, lower, upper, x_trial)
            phi_trial = evaluate(x_trial, trial_grad, trial_c, trial_J, evaluation)  # noqa: F821
            evaluations += 1
            value_trial, merit_trial = _merit(
                phi_trial, x_trial, rho, mu, trial_c, row_lower, row_upper
            )
            if merit_trial <= merit + 1e-4 * alpha * min(slope, 0.0) or (
                alpha == 1.0 and step <= step_tolerance
            ):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            _copy(x, answer)
            return LINE_SEARCH_FAILED, iteration, evaluations, qp_code
        # BFGS on the Lagrangian's Hessian less the regulariser (this QP's
        # multipliers): y is the change of grad phi + J^T lam.
        _bfgs_step(
            B,
            x,
            x_trial,
            grad,
            trial_grad,
            J,
            trial_J,
            lam[n:],
            rho,
            regularizer,
            H,
            gradient_trial,
        )
        x, x_trial = x_trial, x
        gradient, gradient_trial = gradient_trial, gradient
        value = value_trial
        grad, trial_grad = trial_grad, grad
        c, trial_c = trial_c, c
        J, trial_J = trial_J, J
    _copy(x, answer)
    return ITERATION_LIMIT, max_iterations, evaluations, qp_code


def loop_with(evaluate, quadprog):
    """A copy of :func:`sqp_loop` whose global names ``evaluate`` and ``quadprog``
    are these functions (the one source, bound to an evaluation and a QP solver:
    numba compiles such a copy to one kernel, and caches it, where a function
    passed as an argument costs ~10 us a call and cannot be cached)."""
    # A copy of the module's globals as they stand: call once the module is loaded.
    namespace = {**sqp_loop.__globals__, "evaluate": evaluate, "quadprog": quadprog}
    return types.FunctionType(sqp_loop.__code__, namespace, sqp_loop.__name__)


@njit(cache=True)
def _copy(source, out):
    for i in range(source.size):
        out[i] = source[i]


@njit(cache=True)
def _any_nonzero(B):
    """B.any() (NaN counts, as there)."""
    for i in range(B.shape[0]):
        for j in range(B.shape[1]):
            if B[i, j] != 0.0:
                return True
    return False


@njit(cache=True)
def _restart(B, H, regularizer, sense, restart_senses):
    """B = 0, H = regularizer I, and the senses without their active flags (the
    box and the inequality rows inactive, the equality rows kept)."""
    n = B.shape[0]
    for i in range(n):
        for j in range(n):
            B[i, j] = 0.0
            H[i, j] = regularizer if i == j else 0.0
    for i in range(sense.size):
        restart_senses[i] = _EQUALITY if sense[i] == _EQUALITY else _INEQUALITY


@njit(cache=True)
def _begin(
    x0, lower, upper, row_lower, row_upper, curvature, regularizer, x, B, H, sense, equality
):
    """x = x0 clipped to the box, B = curvature, H = B + regularizer I, and daqp's
    senses (the box, then the rows: equality where row_lower == row_upper)."""
    n = x.size
    for i in range(n):
        x[i] = min(max(x0[i], lower[i]), upper[i])
        sense[i] = _INEQUALITY
        for j in range(n):
            B[i, j] = curvature[i, j]
            H[i, j] = B[i, j] + (regularizer if i == j else 0.0)
    for r in range(row_lower.size):
        equality[r] = row_lower[r] == row_upper[r]
        sense[n + r] = _EQUALITY if equality[r] else _INEQUALITY


@njit(cache=True)
def _objective_terms(phi, grad, x, rho, gradient):
    """phi + rho |x|^2, and its gradient grad + 2 rho x into ``gradient``."""
    value = phi
    for i in range(x.size):
        value += rho * x[i] * x[i]
        gradient[i] = grad[i] + 2.0 * rho * x[i]
    return value


@njit(cache=True)
def _qp_bounds(x, lower, upper, c, row_lower, row_upper, ub, lb):
    """The QP's bounds on d: the box less x, then the rows' bounds less c."""
    n = x.size
    for i in range(n):
        ub[i] = upper[i] - x[i]
        lb[i] = lower[i] - x[i]
    for r in range(c.size):
        ub[n + r] = row_upper[r] - c[r]
        lb[n + r] = row_lower[r] - c[r]


@njit(cache=True)
def _after_qp(
    d, lam, gradient, H, c, row_lower, row_upper, equality, sense, has_previous, new_sense
):
    """(|d|_inf, the QP model's decrease, grad . d, the rows' l1 violation,
    max |row lam|, whether the active set is unchanged), and the new active set into
    new_sense
    (daqp's sign convention: lam > 0 at an upper bound, < 0 at a lower one)."""
    n = d.size
    same = has_previous
    for i in range(lam.size):
        flag = _ACTIVE_UPPER if lam[i] > 0.0 else (_ACTIVE_LOWER if lam[i] < 0.0 else _INEQUALITY)
        if i >= n and equality[i - n]:
            flag = _EQUALITY
        new_sense[i] = flag
        if flag != sense[i]:
            same = False
    step = 0.0
    linear = 0.0
    quadratic = 0.0
    for i in range(n):
        step = max(step, abs(d[i]))
        linear += gradient[i] * d[i]
        for j in range(n):
            quadratic += d[i] * H[i, j] * d[j]
    violation = 0.0
    lam_max = 0.0
    for r in range(c.size):
        violation += max(c[r] - row_upper[r], 0.0) + max(row_lower[r] - c[r], 0.0)
        lam_max = max(lam_max, abs(lam[n + r]))
    return step, -(linear + 0.5 * quadratic), linear, violation, lam_max, same


@njit(cache=True)
def _curvature_along(d, H):
    """d' H d."""
    total = 0.0
    for i in range(d.size):
        for j in range(d.size):
            total += d[i] * H[i, j] * d[j]
    return total


@njit(cache=True)
def _clipped_step(x, d, alpha, lower, upper, out):
    for i in range(x.size):
        out[i] = min(max(x[i] + alpha * d[i], lower[i]), upper[i])


@njit(cache=True)
def _merit(phi, x, rho, mu, c, row_lower, row_upper):
    """(phi + rho |x|^2, that + mu * the rows' l1 violation)."""
    value = phi
    for i in range(x.size):
        value += rho * x[i] * x[i]
    violation = 0.0
    for r in range(c.size):
        violation += max(c[r] - row_upper[r], 0.0) + max(row_lower[r] - c[r], 0.0)
    return value, value + mu * violation


@njit(cache=True)
def _bfgs_step(
    B, x, x_trial, grad, trial_grad, J, trial_J, lam_rows, rho, regularizer, H, gradient_trial
):
    """B (in place) by :func:`_bfgs` along s = x_trial - x, y = d(grad phi + J^T
    lam); H = B + regularizer I and the trial point's full gradient (into H,
    gradient_trial)."""
    n = x.size
    s = x_trial - x
    y = trial_grad - grad
    for r in range(lam_rows.size):
        for i in range(n):
            y[i] += (trial_J[r, i] - J[r, i]) * lam_rows[r]
    updated = _bfgs(B, s, y)
    # Element loops, not B[:] = ...: numba compiles an array-to-array slice
    # assignment with its shape-check error path, seconds of a fresh process.
    for i in range(n):
        gradient_trial[i] = trial_grad[i] + 2.0 * rho * x_trial[i]
        for j in range(n):
            B[i, j] = updated[i, j]
            H[i, j] = B[i, j] + (regularizer if i == j else 0.0)


@njit(cache=True)
def _bfgs(B, s, y):
    """BFGS update of the curvature B of the non-quadratic part (positive
    semidefinite), skipped where that part curves down along s (the index terms
    are not convex): H = 2 rho I + B then stays at least 2 rho I, which daqp
    needs (a damped update of H itself drifted to eigenvalues of 1e-16)."""
    sy = s @ y
    if sy <= 1e-12 * (s @ s):
        return B.copy()
    Bs = B @ s
    sBs = s @ Bs
    B = B + np.outer(y, y) / sy
    if sBs > 0.0:
        B -= np.outer(Bs, Bs) / sBs
    return B
