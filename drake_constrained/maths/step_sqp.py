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
INEQUALITY, EQUALITY = 0, 5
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
        # For the compiled loop (:func:`~.step_sqp_compiled.solve_world`): daqp's
        # structs and scratch, the senses of a QP solved again after a restart of B,
        # the answer.
        self.daqp = daqp_native.DaqpBuffers(n, n + rows, DEFAULT_OPTIONS.qp_primal_tolerance)
        self.restart_senses = np.empty(n + rows, dtype=np.int32)
        self.answer = np.empty(n)
        b = self.daqp
        #: :func:`~.step_sqp_compiled.solve_world`'s scratch arguments, in its kernel's order.
        self.kernel_arguments = (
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
            *b.arguments,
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
    """
    n, rows = x0.size, row_lower.size
    w = workspace if workspace is not None else SqpWorkspace(n, rows)
    if (w.n, w.rows) != (n, rows):
        raise ValueError(f"a workspace for {w.n} variables and {w.rows} rows, not {n} and {rows}")
    rho = float(regularization)
    regularizer = max(2.0 * rho, 1e-8)  # on H's diagonal: daqp needs H > 0
    x, x_trial = w.points
    grad, trial_grad = w.gradients
    gradient, gradient_trial = w.full_gradients
    c, trial_c = w.values
    J, trial_J = w.jacobians
    sense, new_sense = w.senses
    B, H, equality = w.B, w.H, w.equality
    begin(
        x0,
        lower,
        upper,
        row_lower,
        row_upper,
        w.no_curvature if curvature is None else curvature,
        regularizer,
        x,
        B,
        H,
        sense,
        equality,
    )
    phi = evaluate(x, grad, c, J)
    evaluations = 1
    value = objective_terms(phi, grad, x, rho, gradient)
    mu = 0.0
    # The first QP's active set: the constraints active at x0 (daqp reads them off
    # primal_start = 0, i.e. d = 0); later QPs start from the one before.
    primal_start = w.primal_start
    previous_active = False  # no QP before the first
    upper_bounds, lower_bounds = w.upper_bounds, w.lower_bounds
    qp_code = 0
    # The loop's small vector algebra is compiled (numba helpers below): as numpy
    # calls of ~1 us each it cost more than the evaluations and the QPs together.
    for iteration in range(1, options.max_iterations + 1):
        qp_bounds(x, lower, upper, c, row_lower, row_upper, upper_bounds, lower_bounds)
        d, _, qp_code, info = daqp.solve(
            H,
            gradient,
            J,
            upper_bounds,
            lower_bounds,
            sense,
            primal_tol=options.qp_primal_tolerance,
            primal_start=primal_start,
        )
        if B.any() and (qp_code <= 0 or curvature_along(d, H) < 0.0):
            # A BFGS matrix gone indefinite (rounding in the rank-two updates, carried
            # from step to step in the Context) makes H indefinite: daqp fails, or
            # solves a model that is not convex, whose long step promises a decrease
            # the function does not give (d'Hd < 0; the line search then fails:
            # 668 of 4000 steps on case I at alpha = 0.995, delta = 0.1 mm, before
            # this check). Start B afresh and solve again.
            B[:] = 0.0
            H[:] = regularizer * np.eye(n)
            d, _, qp_code, info = daqp.solve(
                H,
                gradient,
                J,
                upper_bounds,
                lower_bounds,
                np.where(sense == EQUALITY, EQUALITY, INEQUALITY).astype(np.int32),
                primal_tol=options.qp_primal_tolerance,
            )
        primal_start = None
        if qp_code <= 0:
            return _result(x, SqpStatus.QP_FAILED, iteration, evaluations, qp_code, B)
        lam = info["lam"]
        step, predicted, linear, violation, lam_max, same_active = after_qp(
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
        if step <= options.step_tolerance and same_active:
            clipped_step(x, d, 1.0, lower, upper, x_trial)
            return _result(x_trial, SqpStatus.CONVERGED, iteration, evaluations, qp_code, B)
        # The QP model's decrease (``predicted``): on a flat face of the objective
        # (theta7, or alpha = 1 away from theta3) d can be long while gaining nothing.
        if (
            predicted <= options.optimality_tolerance * (1.0 + abs(value))
            and violation <= options.feasibility_tolerance
        ):
            return _result(x, SqpStatus.CONVERGED, iteration, evaluations, qp_code, B)
        mu = max(mu, 1.5 * lam_max)
        merit = value + mu * violation
        # Directional derivative of the merit along d (d meets the linearised rows).
        slope = linear - mu * violation
        alpha = 1.0
        for _ in range(options.max_backtracks):
            clipped_step(x, d, alpha, lower, upper, x_trial)
            phi_trial = evaluate(x_trial, trial_grad, trial_c, trial_J)
            evaluations += 1
            value_trial, merit_trial = merit_terms(
                phi_trial, x_trial, rho, mu, trial_c, row_lower, row_upper
            )
            if merit_trial <= merit + 1e-4 * alpha * min(slope, 0.0) or (
                alpha == 1.0 and step <= options.step_tolerance
            ):
                break
            alpha *= 0.5
        else:
            return _result(x, SqpStatus.LINE_SEARCH_FAILED, iteration, evaluations, qp_code, B)
        # BFGS on the Lagrangian's Hessian less the regulariser (this QP's
        # multipliers): y is the change of grad phi + J^T lam.
        bfgs_step(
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
    return _result(x, SqpStatus.ITERATION_LIMIT, options.max_iterations, evaluations, qp_code, B)


def _result(x, status, iterations, evaluations, qp_code, B) -> SqpResult:
    # Copies: x and B live in the workspace the next call overwrites.
    return SqpResult(x.copy(), status, iterations, evaluations, qp_code, B.copy())


@njit(cache=True)
def begin(x0, lower, upper, row_lower, row_upper, curvature, regularizer, x, B, H, sense, equality):
    """x = x0 clipped to the box, B = curvature, H = B + regularizer I, and daqp's
    senses (the box, then the rows: equality where row_lower == row_upper)."""
    n = x.size
    for i in range(n):
        x[i] = min(max(x0[i], lower[i]), upper[i])
        sense[i] = INEQUALITY
        for j in range(n):
            B[i, j] = curvature[i, j]
            H[i, j] = B[i, j] + (regularizer if i == j else 0.0)
    for r in range(row_lower.size):
        equality[r] = row_lower[r] == row_upper[r]
        sense[n + r] = EQUALITY if equality[r] else INEQUALITY


@njit(cache=True)
def objective_terms(phi, grad, x, rho, gradient):
    """phi + rho |x|^2, and its gradient grad + 2 rho x into ``gradient``."""
    value = phi
    for i in range(x.size):
        value += rho * x[i] * x[i]
        gradient[i] = grad[i] + 2.0 * rho * x[i]
    return value


@njit(cache=True)
def qp_bounds(x, lower, upper, c, row_lower, row_upper, ub, lb):
    """The QP's bounds on d: the box less x, then the rows' bounds less c."""
    n = x.size
    for i in range(n):
        ub[i] = upper[i] - x[i]
        lb[i] = lower[i] - x[i]
    for r in range(c.size):
        ub[n + r] = row_upper[r] - c[r]
        lb[n + r] = row_lower[r] - c[r]


@njit(cache=True)
def after_qp(
    d, lam, gradient, H, c, row_lower, row_upper, equality, sense, has_previous, new_sense
):
    """(|d|_inf, the QP model's decrease, grad . d, the rows' l1 violation,
    max |row lam|, whether the active set is unchanged), and the new active set into
    new_sense
    (daqp's sign convention: lam > 0 at an upper bound, < 0 at a lower one)."""
    n = d.size
    same = has_previous
    for i in range(lam.size):
        flag = _ACTIVE_UPPER if lam[i] > 0.0 else (_ACTIVE_LOWER if lam[i] < 0.0 else INEQUALITY)
        if i >= n and equality[i - n]:
            flag = EQUALITY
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
def curvature_along(d, H):
    """d' H d."""
    total = 0.0
    for i in range(d.size):
        for j in range(d.size):
            total += d[i] * H[i, j] * d[j]
    return total


@njit(cache=True)
def clipped_step(x, d, alpha, lower, upper, out):
    """x + alpha d clipped to the box [lower, upper], into ``out``."""
    for i in range(x.size):
        out[i] = min(max(x[i] + alpha * d[i], lower[i]), upper[i])


@njit(cache=True)
def merit_terms(phi, x, rho, mu, c, row_lower, row_upper):
    """(phi + rho |x|^2, that + mu * the rows' l1 violation)."""
    value = phi
    for i in range(x.size):
        value += rho * x[i] * x[i]
    violation = 0.0
    for r in range(c.size):
        violation += max(c[r] - row_upper[r], 0.0) + max(row_lower[r] - c[r], 0.0)
    return value, value + mu * violation


@njit(cache=True)
def bfgs_step(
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
