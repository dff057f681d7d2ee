"""A dense SQP for the per-step program (eqs. 33-42), on the QP solver daqp.

The program (``docs/formulation.md``; :mod:`~drake_constrained.systems.controllers.sqp`
states it and solves it with SNOPT) has n variables x = theta_dot^s [rad/s]:

    minimise    phi(x) + rho |x|^2,  phi = s (-alpha w_k - (1 - alpha) w_r)(theta + T x)
    subject to  row_lower <= c_i(x) <= row_upper      i = 1..3 (the tube, p_e [m])
                c_i(x) = 0                            the m constraint rows
                lower <= x <= upper                   (41, 42)

Every function is smooth away from an index's kink and nearly linear over one
step (theta moves by T |x| <= 5 mrad), so a local SQP from the previous step's
solution needs few iterations (2.1 QPs per step on average on case I's closed
loop):

- QP subproblem at x: min 1/2 d^T H d + grad^T d over the linearised rows and the
  box (exact, linear), solved by daqp (a dual active-set method for dense QPs);
  the first QP starts from the constraints active at x0 (the previous command,
  the only thing that carries between steps, as for SNOPT), the next ones from
  the QP before.
- H = 2 rho I (the regulariser's exact Hessian) + B, B a BFGS estimate of the
  rest of the Lagrangian's Hessian from zero (updated only along positive
  curvature, so H >= 2 rho I in exact arithmetic; daqp needs it positive
  definite). B carries from step to step (the controller keeps it in the
  Context), and the rank-two updates' rounding can still make it indefinite over
  thousands of steps: when daqp fails or its step d has d'Hd < 0, B restarts from
  zero and the QP is solved again. At a
  vertex (as many active rows and bounds as variables) H does not enter the
  solution; on the faces the paper's problem mostly has (two free directions on
  case I, theta7 among them) it sets how fast the iterates settle.
- Globalisation: an l1 merit function phi + rho |x|^2 + mu |violation|_1 with mu
  above the largest row multiplier, and backtracking on the step length.
- Stop: the QP model promises less than ``optimality_tolerance`` (relative) at a
  point within ``feasibility_tolerance``; or a full step shorter than
  ``step_tolerance`` [rad/s] with the same active set as the step before is
  accepted without another evaluation: the rows'
  curvature in x is T^2 |d^2 p| ~ 1e-4 m/(rad/s)^2, so the linearised rows hold
  at x + d to ~1e-4 |d|^2 m (1e-16 m for |d| = 1e-6), far inside the 1e-9 m
  feasibility tolerance SNOPT is given, and the objective is exact to O(|d|^2).

The evaluation is a callable ``evaluate(x, grad, rows, jacobian) -> phi`` that
fills grad (n), rows (3 + m) and jacobian (3 + m, n) in place;
:class:`~drake_constrained.maths.step_terms.WorldStepProgram` is the compiled one
for the ``plane`` and ``point`` kinds (kinematics, indices and rows in one numba
call, ~12 us), and
:func:`~drake_constrained.maths.step_sqp_compiled.solve_world` runs this loop
with it compiled end to end (each QP by daqp's C interface,
:mod:`~drake_constrained.maths.daqp_native`): the same numbers as :func:`solve`,
bit for bit, without Python per iterate.
"""

from __future__ import annotations

import enum
import types
from typing import NamedTuple

import daqp
import numpy as np
from numba import njit

from drake_constrained.maths import daqp_native


class SqpStatus(enum.IntEnum):
    """How :func:`solve` ended (its ``code``; daqp's exit flag is in ``qp_code``)."""

    CONVERGED = 0
    #: The QP subproblem had no solution (daqp's exit flag <= 0).
    QP_FAILED = 1
    #: No step length lowered the merit function.
    LINE_SEARCH_FAILED = 2
    ITERATION_LIMIT = 3


class SqpOptions(NamedTuple):
    """Tolerances of :func:`solve` (defaults match SNOPT's in ``sqp.py``)."""

    #: Accept a full step shorter than this [rad/s] with an unchanged active set.
    step_tolerance: float = 1e-7
    #: Row violation [m] a converged point may keep (SNOPT's major feasibility).
    feasibility_tolerance: float = 1e-9
    #: Converged when the QP model promises less than this relative decrease.
    optimality_tolerance: float = 1e-10
    max_iterations: int = 50
    max_backtracks: int = 20
    #: daqp's primal feasibility tolerance (its default 1e-6 is far too loose).
    qp_primal_tolerance: float = 1e-12


DEFAULT_OPTIONS = SqpOptions()


class SqpResult(NamedTuple):
    """x [rad/s], status, iterations (QP solves), evaluations, daqp's last flag,
    and the BFGS matrix B reached (to start the next step's solve from)."""

    x: np.ndarray
    status: SqpStatus
    iterations: int
    evaluations: int
    qp_code: int
    curvature: np.ndarray


#: daqp's constraint types: inequality, equality; active flags for a warm start.
_INEQUALITY, _EQUALITY = 0, 5
_ACTIVE_UPPER, _ACTIVE_LOWER = 1, 3


class SqpWorkspace:
    """The scratch arrays of :func:`solve` for programs of ``n`` variables and
    ``rows`` rows, made once and reused (e.g. one per controller): each call
    writes every entry before it reads it, so nothing carries from one call to
    the next. Allocating them per call cost more than a QP solve."""

    def __init__(self, n: int, rows: int):
        self.n, self.rows = n, rows
        self.points = np.empty((2, n))  # x and the trial point
        self.gradients = np.empty((2, n))  # grad phi at each
        self.full_gradients = np.empty((2, n))  # grad (phi + rho |x|^2) at each
        self.values = np.empty((2, rows))  # the rows c(x)
        self.jacobians = np.empty((2, rows, n))
        self.senses = np.empty((2, n + rows), dtype=np.int32)  # daqp's, per QP
        self.B, self.H = np.empty((n, n)), np.empty((n, n))
        self.equality = np.empty(rows, dtype=np.bool_)
        self.upper_bounds, self.lower_bounds = np.empty(n + rows), np.empty(n + rows)
        self.no_curvature = np.zeros((n, n))
        self.primal_start = np.zeros(n)
        # daqp's structs and scratch (the compiled loop's C calls; d and lam for
        # both loops), the senses of a QP solved again after a restart of B, the
        # answer.
        self.daqp = daqp_native.DaqpBuffers(n, n + rows, DEFAULT_OPTIONS.qp_primal_tolerance)
        self.restart_senses = np.empty(n + rows, dtype=np.int32)
        self.answer = np.empty(n)
        #: :func:`sqp_loop`'s scratch arguments, in its order (d and lam: daqp's).
        self.loop_arguments = (
            self.points,
            self.gradients,
            self.full_gradients,
            self.values,
            self.jacobians,
            self.senses,
            self.B,
            self.H,
            self.equality,
            self.upper_bounds,
            self.lower_bounds,
            self.primal_start,
            self.restart_senses,
            self.answer,
            self.daqp.x,
            self.daqp.lam,
        )


def solve(
    evaluate,
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    row_lower: np.ndarray,
    row_upper: np.ndarray,
    regularization: float,
    curvature: np.ndarray | None = None,
    options: SqpOptions = DEFAULT_OPTIONS,
    workspace: SqpWorkspace | None = None,
) -> SqpResult:
    """A local minimiser of the program in the module docstring, from ``x0``.

    ``row_lower == row_upper`` marks an equality row; ``regularization`` is rho.
    ``curvature`` is the BFGS matrix B to start from (n, n; positive
    semidefinite; ``None``: zeros), e.g. the previous step's result's: the
    problem moves by O(T) between steps, and a B learned there saves iterations
    (from zeros a step takes ~3x as many on case I). ``workspace`` (made here if
    ``None``) holds the scratch arrays; the result's arrays are copies.

    :func:`sqp_loop` run by the interpreter, calling ``evaluate`` and
    ``daqp.solve`` (daqp's Python binding) for each QP.
    """
    w = checked_workspace(workspace, x0, row_lower)
    qp_buffers = (options.qp_primal_tolerance, w.daqp.x, w.daqp.lam)
    scratch = w.loop_arguments
    return run_loop(
        _python_loop,
        evaluate,
        qp_buffers,
        scratch,
        x0,
        lower,
        upper,
        row_lower,
        row_upper,
        regularization,
        curvature,
        options,
        w,
    )


def checked_workspace(workspace: SqpWorkspace | None, x0, row_lower) -> SqpWorkspace:
    """``workspace``, or a new one, for x0's variables and row_lower's rows."""
    n, rows = x0.size, row_lower.size
    w = workspace if workspace is not None else SqpWorkspace(n, rows)
    if (w.n, w.rows) != (n, rows):
        raise ValueError(f"a workspace for {w.n} variables and {w.rows} rows, not {n} and {rows}")
    return w


def run_loop(
    loop,
    evaluation,
    qp_buffers,
    scratch,
    x0,
    lower,
    upper,
    row_lower,
    row_upper,
    regularization,
    curvature,
    options: SqpOptions,
    w: SqpWorkspace,
) -> SqpResult:
    """``loop`` (a copy of :func:`sqp_loop`: :func:`loop_with`) on the workspace's
    ``scratch``; the result's x and B are copies (the workspace's are overwritten by
    the next call)."""
    status, iterations, evaluations, qp_code = loop(
        evaluation,
        qp_buffers,
        x0,
        lower,
        upper,
        row_lower,
        row_upper,
        float(regularization),
        w.no_curvature if curvature is None else curvature,
        options.step_tolerance,
        options.feasibility_tolerance,
        options.optimality_tolerance,
        options.max_iterations,
        options.max_backtracks,
        *scratch,
    )
    return SqpResult(
        w.answer.copy(), SqpStatus(status), iterations, evaluations, qp_code, w.B.copy()
    )


#: SqpStatus as the loop returns it (an int: the compiled copy returns no enum).
_CONVERGED, _QP_FAILED = int(SqpStatus.CONVERGED), int(SqpStatus.QP_FAILED)
_LINE_SEARCH_FAILED = int(SqpStatus.LINE_SEARCH_FAILED)
_ITERATION_LIMIT = int(SqpStatus.ITERATION_LIMIT)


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
    """The SQP's loop (the module docstring), written once: :func:`solve` runs it
    interpreted, :func:`~drake_constrained.maths.step_sqp_compiled.solve_world`
    compiled. It calls two functions by the global names ``evaluate`` and
    ``quadprog``, which each copy binds (:func:`loop_with`):

    - ``evaluate(x, grad, rows, jacobian, evaluation) -> phi`` fills grad, rows
      and jacobian at x;
    - ``quadprog(H, f, A, upper, lower, sense, primal_start, warm, qp_buffers) ->
      daqp's flag`` solves the QP into d and lam (``warm``: from ``primal_start``'s
      active set).

    On the arrays of an :class:`SqpWorkspace` (:attr:`SqpWorkspace.loop_arguments`);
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
                False,
                qp_buffers,
            )
        warm = False
        if qp_code <= 0:
            _copy(x, answer)
            return _QP_FAILED, iteration, evaluations, qp_code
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
            return _CONVERGED, iteration, evaluations, qp_code
        # The QP model's decrease (``predicted``): on a flat face of the objective
        # (theta7, or alpha = 1 away from theta3) d can be long while gaining nothing.
        if (
            predicted <= optimality_tolerance * (1.0 + abs(value))
            and violation <= feasibility_tolerance
        ):
            _copy(x, answer)
            return _CONVERGED, iteration, evaluations, qp_code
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
            return _LINE_SEARCH_FAILED, iteration, evaluations, qp_code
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
    return _ITERATION_LIMIT, max_iterations, evaluations, qp_code


def loop_with(evaluate, quadprog):
    """A copy of :func:`sqp_loop` whose global names ``evaluate`` and ``quadprog``
    are these functions (the one source, bound to an evaluation and a QP solver:
    numba compiles such a copy to one kernel, and caches it, where a function
    passed as an argument costs ~10 us a call and cannot be cached)."""
    # A copy of the module's globals as they stand: call once the module is loaded.
    namespace = {**sqp_loop.__globals__, "evaluate": evaluate, "quadprog": quadprog}
    return types.FunctionType(sqp_loop.__code__, namespace, sqp_loop.__name__)


def _evaluate_python(x, grad, rows, jacobian, evaluate):
    """The interpreted loop's evaluation: ``evaluate`` (:func:`solve`'s) itself."""
    return evaluate(x, grad, rows, jacobian)


def _quadprog_python(H, f, A, upper, lower, sense, primal_start, warm, qp_buffers):
    """The interpreted loop's QP: ``daqp.solve`` into d and lam (``qp_buffers`` =
    (daqp's primal tolerance, d, lam))."""
    tolerance, d, lam = qp_buffers
    x, _, code, info = daqp.solve(
        H,
        f,
        A,
        upper,
        lower,
        sense,
        primal_tol=tolerance,
        primal_start=primal_start if warm else None,
    )
    d[:] = x
    lam[:] = info["lam"]
    return code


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


# Last: the copy takes the module's globals as they stand (the helpers above).
_python_loop = loop_with(_evaluate_python, _quadprog_python)
