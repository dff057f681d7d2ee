"""The compiled SQP loop: :func:`~drake_constrained.maths.step_sqp.solve` with its
evaluations and QPs compiled end to end (no Python per iterate).

:func:`solve_world` runs the loop of :mod:`~drake_constrained.maths.step_sqp` (see
its docstring for the method: the QP subproblem, the BFGS matrix and its restart,
the l1 merit function, the stopping tests) line for line in one numba kernel, with
:func:`~drake_constrained.maths.step_terms.world_step_terms` as the evaluation
(the ``plane`` and ``point`` kinds) and each QP by daqp's C interface
(:mod:`~drake_constrained.maths.daqp_native`): the same operations in the same
order on the same arrays (the workspace's), so the result is the Python loop's
bit for bit (tests/test_step_sqp.py). The Python loop stays as the reference.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths import daqp_native
from drake_constrained.maths.step_sqp import (
    DEFAULT_OPTIONS,
    EQUALITY,
    INEQUALITY,
    SqpOptions,
    SqpResult,
    SqpStatus,
    SqpWorkspace,
    after_qp,
    begin,
    bfgs_step,
    clipped_step,
    curvature_along,
    merit_terms,
    objective_terms,
    qp_bounds,
)
from drake_constrained.maths.step_terms import (
    WorldStepProgram,
    linear_rows_into,
    world_step_terms,
)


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
    """:func:`solve` with ``evaluate = program``, the whole loop compiled: the
    evaluations are :func:`world_step_terms` and each QP is daqp's C call
    (:mod:`~drake_constrained.maths.daqp_native`), so no Python runs per
    iterate. The same operations in the same order on the same arrays: the
    result is :func:`solve`'s bit for bit (tests/test_step_sqp.py). Needs
    :data:`~drake_constrained.maths.daqp_native.AVAILABLE`."""
    n, rows = x0.size, row_lower.size
    w = workspace if workspace is not None else SqpWorkspace(n, rows)
    if (w.n, w.rows) != (n, rows):
        raise ValueError(f"a workspace for {w.n} variables and {w.rows} rows, not {n} and {rows}")
    scratch = w.kernel_arguments
    if options.qp_primal_tolerance != DEFAULT_OPTIONS.qp_primal_tolerance:
        buffers = daqp_native.DaqpBuffers(n, n + rows, options.qp_primal_tolerance)
        scratch = scratch[:-8] + buffers.arguments
    # The constant arguments come as tuples made once (the program's, the
    # workspace's): looking up ~40 attributes per call cost ~1 us.
    status, iterations, evaluations, qp_code = _solve_world(
        program.theta,
        *program.kernel_arguments,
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


#: SqpStatus as the compiled loop returns it.
_CONVERGED, _QP_FAILED = int(SqpStatus.CONVERGED), int(SqpStatus.QP_FAILED)
_LINE_SEARCH_FAILED = int(SqpStatus.LINE_SEARCH_FAILED)
_ITERATION_LIMIT = int(SqpStatus.ITERATION_LIMIT)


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
def _solve_world(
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
    no_hessians,
    linear_rows,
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
    problem,
    settings,
    result,
    daqp_workspace,
    sense_copy,
    setup_time,
    d,
    lam,
):
    """:func:`solve`'s loop line for line (see there for the why), on the
    workspace's arrays; the answer into ``answer``, B stays in ``B``. Returns
    (status, iterations, evaluations, daqp's last flag)."""
    n = x0.size
    regularizer = max(2.0 * rho, 1e-8)
    x, x_trial = points[0], points[1]
    grad, trial_grad = gradients[0], gradients[1]
    gradient, gradient_trial = full_gradients[0], full_gradients[1]
    c, trial_c = values[0], values[1]
    J, trial_J = jacobians[0], jacobians[1]
    sense, new_sense = senses[0], senses[1]
    begin(x0, lower, upper, row_lower, row_upper, curvature, regularizer, x, B, H, sense, equality)
    phi = world_step_terms(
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
        c,
        J,
        no_hessians,
    )
    if linear_rows.shape[0]:
        linear_rows_into(x, linear_rows, c, J)
    evaluations = 1
    value = objective_terms(phi, grad, x, rho, gradient)
    mu = 0.0
    warm = True  # the first QP starts from the constraints active at x0
    previous_active = False
    qp_code = 0
    for iteration in range(1, max_iterations + 1):
        qp_bounds(x, lower, upper, c, row_lower, row_upper, upper_bounds, lower_bounds)
        qp_code = daqp_native.quadprog(
            H,
            gradient,
            J,
            upper_bounds,
            lower_bounds,
            sense,
            primal_start,
            warm,
            problem,
            settings,
            result,
            daqp_workspace,
            sense_copy,
            setup_time,
            d,
            lam,
        )
        if _any_nonzero(B) and (qp_code <= 0 or curvature_along(d, H) < 0.0):
            # B gone indefinite: start it afresh and solve again (solve()).
            for i in range(n):
                for j in range(n):
                    B[i, j] = 0.0
                    H[i, j] = regularizer if i == j else 0.0
            for i in range(sense.size):
                restart_senses[i] = EQUALITY if sense[i] == EQUALITY else INEQUALITY
            qp_code = daqp_native.quadprog(
                H,
                gradient,
                J,
                upper_bounds,
                lower_bounds,
                restart_senses,
                primal_start,
                False,
                problem,
                settings,
                result,
                daqp_workspace,
                sense_copy,
                setup_time,
                d,
                lam,
            )
        warm = False
        if qp_code <= 0:
            _copy(x, answer)
            return _QP_FAILED, iteration, evaluations, qp_code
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
        if step <= step_tolerance and same_active:
            clipped_step(x, d, 1.0, lower, upper, x_trial)
            _copy(x_trial, answer)
            return _CONVERGED, iteration, evaluations, qp_code
        if (
            predicted <= optimality_tolerance * (1.0 + abs(value))
            and violation <= feasibility_tolerance
        ):
            _copy(x, answer)
            return _CONVERGED, iteration, evaluations, qp_code
        mu = max(mu, 1.5 * lam_max)
        merit = value + mu * violation
        slope = linear - mu * violation
        alpha = 1.0
        accepted = False
        value_trial = 0.0
        for _ in range(max_backtracks):
            clipped_step(x, d, alpha, lower, upper, x_trial)
            phi_trial = world_step_terms(
                x_trial,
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
                trial_grad,
                trial_c,
                trial_J,
                no_hessians,
            )
            if linear_rows.shape[0]:
                linear_rows_into(x_trial, linear_rows, trial_c, trial_J)
            evaluations += 1
            value_trial, merit_trial = merit_terms(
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
    _copy(x, answer)
    return _ITERATION_LIMIT, max_iterations, evaluations, qp_code
