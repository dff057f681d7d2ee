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
call, ~12 us). The loop itself is written once
(:func:`~drake_constrained.maths.sqp_loop.sqp_loop`); :func:`solve` runs it
interpreted (the given ``evaluate``, ``daqp.solve`` per QP) or, with
``compiled=True`` on a WorldStepProgram, compiled end to end (its evaluations
and each QP by daqp's C interface, :mod:`~drake_constrained.maths.daqp_native`):
the same operations in the same order on the same arrays, so the same numbers
bit for bit, without Python per iterate.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import daqp
import numpy as np
from numba import njit

from drake_constrained.maths import daqp_native, sqp_loop
from drake_constrained.maths.step_terms import program_terms


class SqpStatus(enum.IntEnum):
    """How :func:`solve` ended (its ``code``; daqp's exit flag is in ``qp_code``)."""

    CONVERGED = sqp_loop.CONVERGED
    #: The QP subproblem had no solution (daqp's exit flag <= 0).
    QP_FAILED = sqp_loop.QP_FAILED
    #: No step length lowered the merit function.
    LINE_SEARCH_FAILED = sqp_loop.LINE_SEARCH_FAILED
    ITERATION_LIMIT = sqp_loop.ITERATION_LIMIT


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


class SqpWorkspace:
    """The scratch arrays of :func:`solve` for programs of ``n`` variables and
    ``rows`` rows, made once and reused (e.g. one per controller): each call
    writes every entry before it reads it, so nothing carries from one call to
    the next. Allocating them per call cost more than a QP solve."""

    def __init__(self, n: int, rows: int):
        self.n, self.rows = n, rows
        self.B = np.empty((n, n))  # the BFGS matrix, read back after each solve
        self.no_curvature = np.zeros((n, n))
        # daqp's structs and scratch (the compiled loop's C calls; d and lam for
        # both loops).
        self.daqp = daqp_native.DaqpBuffers(n, n + rows, DEFAULT_OPTIONS.qp_primal_tolerance)
        self.answer = np.empty(n)
        self.points = np.empty((2, n))  # x and the trial point
        #: The loop's scratch arguments, in its order
        #: (:func:`~drake_constrained.maths.sqp_loop.sqp_loop`; then daqp's d and lam).
        self.loop_arguments = (
            self.points,
            np.empty((2, n)),  # grad phi at each point
            np.empty((2, n)),  # grad (phi + rho |x|^2) at each
            np.empty((2, rows)),  # the rows c(x) at each
            np.empty((2, rows, n)),  # their Jacobians
            np.empty((2, n + rows), dtype=np.int32),  # daqp's senses, per QP
            self.B,
            np.empty((n, n)),  # H
            np.empty(rows, dtype=np.bool_),  # which rows are equalities
            np.empty(n + rows),  # the QP's upper bounds
            np.empty(n + rows),  # and lower ones
            np.zeros(n),  # the first QP's primal start (d = 0)
            np.empty(n + rows, dtype=np.int32),  # a QP's senses after a restart of B
            self.answer,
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
    compiled: bool = False,
) -> SqpResult:
    """A local minimiser of the program in the module docstring, from ``x0``.

    ``row_lower == row_upper`` marks an equality row; ``regularization`` is rho.
    ``curvature`` is the BFGS matrix B to start from (n, n; positive
    semidefinite; ``None``: zeros), e.g. the previous step's result's: the
    problem moves by O(T) between steps, and a B learned there saves iterations
    (from zeros a step takes ~3x as many on case I). ``workspace`` (made here if
    ``None``) holds the scratch arrays; the result's arrays are copies.

    The loop (:func:`~drake_constrained.maths.sqp_loop.sqp_loop`) runs interpreted,
    calling ``evaluate`` and ``daqp.solve`` (daqp's Python binding) for each QP;
    ``compiled``: compiled end to end, ``evaluate`` a
    :class:`~drake_constrained.maths.step_terms.WorldStepProgram` (its
    :func:`~drake_constrained.maths.step_terms.program_terms`) and each QP daqp's
    C call (needs :data:`~drake_constrained.maths.daqp_native.AVAILABLE`).
    """
    n, rows = x0.size, row_lower.size
    w = workspace if workspace is not None else SqpWorkspace(n, rows)
    if (w.n, w.rows) != (n, rows):
        raise ValueError(f"a workspace for {w.n} variables and {w.rows} rows, not {n} and {rows}")
    buffers = w.daqp
    if compiled and options.qp_primal_tolerance != DEFAULT_OPTIONS.qp_primal_tolerance:
        buffers = daqp_native.DaqpBuffers(n, n + rows, options.qp_primal_tolerance)
    if compiled:
        loop, evaluation, qp_buffers = compiled_sqp_loop, evaluate.evaluation, buffers.arguments
    else:
        loop, evaluation = _python_loop, evaluate
        qp_buffers = (options.qp_primal_tolerance, buffers.x, buffers.lam)
    start = w.no_curvature if curvature is None else curvature
    program = (x0, lower, upper, row_lower, row_upper, float(regularization), start)
    # The loop takes the options but daqp's tolerance, in their order.
    tolerances = options[:-1]
    status, iterations, evaluations, qp_code = loop(
        evaluation, qp_buffers, *program, *tolerances, *w.loop_arguments, buffers.x, buffers.lam
    )
    # Copies: the workspace's arrays are overwritten by the next call.
    return SqpResult(
        w.answer.copy(), SqpStatus(status), iterations, evaluations, qp_code, w.B.copy()
    )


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
def quadprog_native(H, f, A, upper, lower, sense, primal_start, warm, qp_buffers):
    """The compiled loop's QP: daqp's C call into the buffers' x and lam
    (``qp_buffers``: :attr:`~drake_constrained.maths.daqp_native.DaqpBuffers.arguments`)."""
    return daqp_native.quadprog(H, f, A, upper, lower, sense, primal_start, warm, *qp_buffers)


#: The loop interpreted (solve's evaluate, daqp.solve) and compiled
#: (program_terms, daqp's C call; numba compiles it at its first call).
_python_loop = sqp_loop.loop_with(_evaluate_python, _quadprog_python)
compiled_sqp_loop = njit(cache=True)(sqp_loop.loop_with(program_terms, quadprog_native))
