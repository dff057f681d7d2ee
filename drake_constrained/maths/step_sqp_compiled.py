"""The compiled SQP loop: :func:`~drake_constrained.maths.step_sqp.solve` with its
evaluations and QPs compiled end to end (no Python per iterate).

:func:`solve_world` runs :func:`~drake_constrained.maths.step_sqp.sqp_loop`, the
loop's one source (see :mod:`~drake_constrained.maths.step_sqp` for the method: the
QP subproblem, the BFGS matrix and its restart, the l1 merit function, the
stopping tests), compiled in one numba kernel with
:func:`~drake_constrained.maths.step_terms.program_terms` as the evaluation (the
``plane`` and ``point`` kinds) and each QP by daqp's C interface
(:mod:`~drake_constrained.maths.daqp_native`). :func:`~drake_constrained.maths.
step_sqp.solve` runs the same source interpreted, with ``daqp.solve``: the same
operations in the same order on the same arrays, so the same bits
(tests/test_step_sqp.py: what that checks is the compilation and the two daqp
bindings; the loop's answer is checked against SNOPT's there too).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths import daqp_native
from drake_constrained.maths.step_sqp import (
    DEFAULT_OPTIONS,
    SqpOptions,
    SqpResult,
    SqpWorkspace,
    checked_workspace,
    loop_with,
    run_loop,
)
from drake_constrained.maths.step_terms import WorldStepProgram, program_terms


@njit(cache=True)
def _quadprog_native(H, f, A, upper, lower, sense, primal_start, warm, qp_buffers):
    """The compiled loop's QP: daqp's C call into the buffers' x and lam
    (``qp_buffers``: :attr:`~drake_constrained.maths.daqp_native.DaqpBuffers.arguments`)."""
    return daqp_native.quadprog(H, f, A, upper, lower, sense, primal_start, warm, *qp_buffers)


_compiled_loop = njit(cache=True)(loop_with(program_terms, _quadprog_native))


def solve_world(
    program: WorldStepProgram,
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
    """:func:`~drake_constrained.maths.step_sqp.solve` with ``evaluate = program``,
    the whole loop compiled: the evaluations are :func:`program_terms` and each QP
    is daqp's C call (:mod:`~drake_constrained.maths.daqp_native`), so no Python
    runs per iterate; the result is :func:`solve`'s bit for bit
    (tests/test_step_sqp.py). Needs
    :data:`~drake_constrained.maths.daqp_native.AVAILABLE`."""
    w = checked_workspace(workspace, x0, row_lower)
    buffers = w.daqp
    if options.qp_primal_tolerance != DEFAULT_OPTIONS.qp_primal_tolerance:
        buffers = daqp_native.DaqpBuffers(
            x0.size, x0.size + row_lower.size, options.qp_primal_tolerance
        )
    scratch = w.loop_arguments[:-2] + (buffers.x, buffers.lam)
    return run_loop(
        _compiled_loop,
        program.evaluation,
        buffers.arguments,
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
