"""The fast per-step solver (controller.solver = sqp-daqp) against SNOPT.

SNOPT runs the closed loop; on every state it visited the fast solver solves the
same program from the same warm start (SNOPT's previous command). Both answers
are scored by the SNOPT program's own callables (the Drake-kinematics, numpy path,
independent of the compiled evaluation the fast solver uses).
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import StepStatus
from drake_constrained.maths import daqp_native, step_sqp, step_terms
from drake_constrained.maths.constraint import ConstraintSpec
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import make_path, simulate
from drake_constrained.systems.controllers import ControlProblem, make_controller
from drake_constrained.systems.controllers.sqp import SqpController

#: SNOPT's "Major feasibility tolerance" (solvers.STEP_SNOPT_OPTIONS): rows [m].
FEASIBILITY = 1e-9
#: The issue's per-step agreement of the objective (relative).
OBJECTIVE = 1e-6


def score(controller: SqpController, theta, x):
    """(objective, rows) of the program at theta, x by SNOPT's float callables."""
    controller.law._step.theta = theta
    objective = controller.law._objective(x) + controller.regularization * float(x @ x)
    return objective, controller.law._constraint_rows(x)


def replay(case: str, alpha: float, duration: float):
    scenario = load_scenario(case).with_overrides(
        {"duration": duration, "controller.kind": "sqp", "controller.alpha": alpha}
    )
    arm = load_arm(scenario.robot)
    run = simulate(scenario=scenario, arm=arm)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    fast = make_controller(
        problem,
        scenario.period,
        scenario.controller.__class__(**{**scenario.controller.__dict__, "solver": "sqp-daqp"}),
    )
    reference = make_controller(
        ControlProblem.create(arm, scenario.constraint, scenario.q0),
        scenario.period,
        scenario.controller,
    )
    path, T = make_path(scenario, problem), scenario.period
    # The BFGS matrix the Context would carry from step to step (the law's state,
    # updated in place).
    curvature = np.zeros(arm.n * arm.n)
    for i in range(scenario.steps):
        t, theta = float(run.t[i]), run.theta[i]
        p_d, p_d_dot = path.evaluate(t)
        p_next = path.evaluate(t + T)[0]
        previous = run.theta_dot_d[i - 1] if i else np.zeros(arm.n)
        result = fast.compute(t, theta, p_d, p_d_dot, p_next, previous, state=curvature)
        yield (result, run.theta_dot_d[i], run.status[i], theta, p_next, fast, reference)


@pytest.mark.parametrize("case", ["case1", "case2"])
@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_fast_solver_reaches_snopts_optimum_step_by_step(case, alpha):
    worst_gain = 0.0
    for result, x_snopt, status, theta, p_next, fast, reference in replay(case, alpha, 0.5):
        assert status[0] == StepStatus.OK
        assert result.status == StepStatus.OK, result
        x = result.theta_dot
        lower, upper = fast.step_bounds(theta)
        assert np.all(x >= lower) and np.all(x <= upper)
        objective, rows = score(reference, theta, x)
        objective_snopt, _ = score(reference, theta, x_snopt)
        # Never worse than SNOPT by more than the agreement; SNOPT itself stops
        # within its optimality tolerance, so it may be the worse one.
        assert objective <= objective_snopt + OBJECTIVE * abs(objective_snopt)
        worst_gain = max(worst_gain, (objective_snopt - objective) / abs(objective_snopt))
        assert np.all(np.abs(rows[:3] - p_next) <= fast.delta + FEASIBILITY)
        assert np.all(np.abs(rows[3:]) <= FEASIBILITY)
    # Where the fast solver is the better one, it is by SNOPT's early stop (its
    # optimality tolerance is 1e-6 on a multiplier-scaled measure; case II at
    # alpha = 1, where |objective| is only s w_k ~ 0.16, shows 1.2e-5): the same
    # optimum, not another one.
    assert worst_gain < 1e-4


def test_fast_solver_is_selectable_and_defaults_stay(problem):
    fast = SqpController(problem, 0.01, solver="sqp-daqp")
    assert fast.solver_name == "sqp-daqp"
    assert SqpController(problem, 0.01).solver_name == "snopt"
    with pytest.raises(ValidationError, match="solver"):
        SqpController(problem, 0.01, solver="daqp")


def test_fast_solver_refuses_the_kinds_it_does_not_evaluate(arm):
    body = ControlProblem.create(arm, ConstraintSpec(kind="body"), load_scenario("case1").q0)
    with pytest.raises(ValidationError, match="sqp-daqp"):
        SqpController(body, 0.01, solver="sqp-daqp")


def test_sqp_on_a_problem_with_a_closed_form_answer():
    """min -x1 + rho |x|^2 on the unit circle's linearisation-hostile arc
    x1^2 + x2^2 = 1 (an equality row), box [-2, 2]^2: the answer is (1, 0)."""

    def evaluate(x, grad, rows, jacobian):
        grad[:] = (-1.0, 0.0)
        rows[0] = x @ x
        jacobian[0] = 2.0 * x
        return -x[0]

    result = step_sqp.solve(
        evaluate,
        np.array([0.1, 0.9]),
        -2 * np.ones(2),
        2 * np.ones(2),
        np.ones(1),
        np.ones(1),
        1e-4,
    )
    assert result.status is step_sqp.SqpStatus.CONVERGED
    np.testing.assert_allclose(result.x, [1.0, 0.0], atol=1e-7)


def test_a_reused_workspace_carries_nothing_between_solves():
    """Two different programs solved alternately in one workspace give, bit for
    bit, what each gives in a fresh one (the workspace is scratch, not state)."""

    def circle(x, grad, rows, jacobian):
        grad[:] = (-1.0, 0.0)
        rows[0] = x @ x
        jacobian[0] = 2.0 * x
        return -x[0]

    def parabola(x, grad, rows, jacobian):
        grad[:] = (0.0, -1.0)
        rows[0] = x[1] - x[0] ** 2
        jacobian[0] = (-2.0 * x[0], 1.0)
        return -x[1]

    box = -2 * np.ones(2), 2 * np.ones(2)
    problems = [
        (circle, np.array([0.1, 0.9]), np.ones(1), np.ones(1)),
        (parabola, np.array([1.5, -1.0]), -np.ones(1), np.zeros(1)),
    ]
    fresh = [step_sqp.solve(f, x0, *box, lo, hi, 1e-4) for f, x0, lo, hi in problems]
    workspace = step_sqp.SqpWorkspace(2, 1)
    for _ in range(2):
        for (f, x0, lo, hi), expected in zip(problems, fresh, strict=True):
            got = step_sqp.solve(f, x0, *box, lo, hi, 1e-4, workspace=workspace)
            assert got.status is step_sqp.SqpStatus.CONVERGED
            assert got.x.tobytes() == expected.x.tobytes()
            assert got.curvature.tobytes() == expected.curvature.tobytes()
            assert got.iterations == expected.iterations
    # The results are copies, not views of the workspace.
    assert not np.shares_memory(got.x, workspace.points)
    with pytest.raises(ValueError, match="workspace for 2 variables and 1 rows"):
        step_sqp.solve(
            circle,
            np.zeros(3),
            -np.ones(3),
            np.ones(3),
            np.ones(1),
            np.ones(1),
            1e-4,
            workspace=workspace,
        )


def test_an_indefinite_bfgs_matrix_is_reset_not_retried_by_snopt():
    """Case I at alpha = 0.995 in a 0.1 mm tube: from t = 5.67 s the BFGS matrix
    carried in the Context had lost positive semidefiniteness (rounding), daqp
    solved a non-convex model and the line search failed at every step, each one
    then re-solved by SNOPT. With the d'Hd < 0 check the SQP starts B afresh."""
    scenario = load_scenario("case1").with_overrides(
        {
            "duration": 6.0,
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.alpha": 0.995,
            "controller.delta": 1e-4,
        }
    )
    run = simulate(scenario=scenario)
    assert run.summary.solver_failures == 0
    assert run.summary.retried_steps == 0
    assert run.summary.tracking_error_max_axis_m <= 1e-4 + 1e-9


def test_a_1khz_run_reports_its_deadline_misses():
    scenario = load_scenario("case1").with_overrides(
        {
            "duration": 0.05,
            "period": 0.001,
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
        }
    )
    run = simulate(scenario=scenario)
    assert run.summary.steps == 50
    assert run.summary.solver_failures == 0
    missed = run.summary.deadline_miss_fraction
    assert missed == np.mean(run.status[:, 2] > 0.001)
    assert 0.0 <= missed <= 1.0


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_fast_solver_closed_loop_needs_no_fallback(case):
    # 1.5 s at alpha = 0: past the step (58 on case I) where a BFGS matrix carried
    # in the Context once went numerically indefinite and every later QP failed.
    scenario = load_scenario(case).with_overrides(
        {
            "duration": 1.5,
            "controller.kind": "sqp",
            "controller.alpha": 0.0,
            "controller.solver": "sqp-daqp",
        }
    )
    run = simulate(scenario=scenario)
    assert run.summary.solver_failures == 0
    assert run.summary.constraint_violation_max <= FEASIBILITY


@pytest.mark.long
@pytest.mark.parametrize("case", ["case1", "case2"])
@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_fast_solver_gives_snopts_W_k_and_W_r_over_40_s(case, alpha):
    figures = {}
    for solver in ("snopt", "sqp-daqp"):
        scenario = load_scenario(case).with_overrides(
            {
                "duration": 40.0,
                "controller.kind": "sqp",
                "controller.alpha": alpha,
                "controller.solver": solver,
            }
        )
        figures[solver] = simulate(scenario=scenario).summary
    assert figures["sqp-daqp"].solver_failures == 0
    # 1e-3, not the 1e-4: measured 6e-8 to 5.2e-4 (benchmarks/README.md),
    # always on the index the objective ignores at that alpha (W_k at 0, W_r at 1).
    # SNOPT against itself moves by 3.7e-4 there under 1e-13 of gradient round-off
    # (numpy against compiled indices, case II at alpha = 0): the steps are nearly
    # degenerate, and SNOPT stops within its 1e-6 optimality tolerance on them.
    daqp, snopt = figures["sqp-daqp"], figures["snopt"]
    assert daqp.W_k == pytest.approx(snopt.W_k, rel=1e-3)
    assert daqp.W_r == pytest.approx(snopt.W_r, rel=1e-3)


def test_a_step_the_fast_solver_does_not_converge_on_is_solved_by_snopt(monkeypatch):
    """Our SQP's line search once found no descent (case I, alpha = 0.2, t = 1.87 s
    of reproduce --quick): such a step is re-solved by SNOPT, RETRIED, not a fallback."""
    (result, _, _, theta, p_next, fast, reference), *_ = replay("case1", 0.5, 0.01)
    assert fast.compiled_loop == daqp_native.AVAILABLE
    real = step_sqp.solve

    def not_converging(*args, **kwargs):
        return real(*args, **kwargs)._replace(status=step_sqp.SqpStatus.LINE_SEARCH_FAILED)

    monkeypatch.setattr(step_sqp, "solve", not_converging)
    path = make_path(load_scenario("case1"), fast.problem)
    p_d, p_d_dot = path.evaluate(0.0)
    previous = np.zeros(theta.size)
    retried = fast.compute(0.0, theta, p_d, p_d_dot, p_next, previous)
    by_snopt = reference.compute(0.0, theta, p_d, p_d_dot, p_next, previous)
    assert retried.status == StepStatus.RETRIED
    assert retried.solver_code == int(step_sqp.SqpStatus.LINE_SEARCH_FAILED)
    assert by_snopt.status == StepStatus.OK
    np.testing.assert_array_equal(retried.theta_dot, by_snopt.theta_dot)
    # The converged answer it replaces is the same optimum, to SNOPT's tolerance.
    np.testing.assert_allclose(retried.theta_dot, result.theta_dot, atol=1e-6)


@pytest.mark.skipif(not daqp_native.AVAILABLE, reason="no daqp C interface")
@pytest.mark.parametrize(
    ("case", "alpha", "bound"),
    [
        ("case1", 0.5, 0.5),
        ("case2", 0.0, 0.5),
        ("case1", 1.0, 0.5),
        # 1 mrad/s cannot follow p_d: QPs without a solution, SNOPT's retries.
        ("case1", 0.5, 0.001),
    ],
)
def test_the_compiled_loop_is_the_python_loop_bit_for_bit(case, alpha, bound):
    """On every state of a closed-loop run, from the same warm start and the same
    carried BFGS matrix, solve compiled (daqp's C calls from numba) and
    interpreted (daqp.solve) give the same bits: command, B, counts, flags. The
    loop has one source (sqp_loop.sqp_loop), so
    this checks its compilation and the two daqp bindings; whether the loop finds
    the program's optimum is checked against SNOPT's
    (test_fast_solver_reaches_snopts_optimum_step_by_step)."""
    scenario = load_scenario(case).with_overrides(
        {
            "duration": 1.0,
            "controller.kind": "sqp",
            "controller.alpha": alpha,
            "controller.solver": "sqp-daqp",
            "controller.velocity_bound": bound,
        }
    )
    arm = load_arm(scenario.robot)
    run = simulate(scenario=scenario, arm=arm)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = make_controller(problem, scenario.period, scenario.controller)
    assert controller.compiled_loop
    path, T = make_path(scenario, problem), scenario.period
    rows = controller.law._workspace.rows
    workspaces = step_sqp.SqpWorkspace(arm.n, rows), step_sqp.SqpWorkspace(arm.n, rows)
    curvature = [np.zeros((arm.n, arm.n)), np.zeros((arm.n, arm.n))]
    qps, statuses = 0, set()
    for i in range(scenario.steps):
        theta = run.theta[i]
        p_next = path.evaluate(float(run.t[i]) + T)[0]
        previous = run.theta_dot_d[i - 1] if i else np.zeros(arm.n)
        lower, upper = controller.step_bounds(theta)
        row_lower = np.concatenate([p_next - controller.delta, np.zeros(rows - 3)])
        row_upper = np.concatenate([p_next + controller.delta, np.zeros(rows - 3)])
        controller.law._fast.theta = theta
        results = [
            step_sqp.solve(
                controller.law._fast,
                previous,
                lower,
                upper,
                row_lower,
                row_upper,
                controller.regularization,
                curvature=B,
                workspace=w,
                compiled=compiled,
            )
            for compiled, B, w in zip((False, True), curvature, workspaces, strict=True)
        ]
        python, compiled = results
        assert python.status is compiled.status
        assert (python.iterations, python.evaluations, python.qp_code) == (
            compiled.iterations,
            compiled.evaluations,
            compiled.qp_code,
        )
        assert python.x.tobytes() == compiled.x.tobytes(), i
        assert python.curvature.tobytes() == compiled.curvature.tobytes(), i
        if compiled.status is step_sqp.SqpStatus.CONVERGED:
            # The command the run logged is the compiled loop's (carried B too).
            assert compiled.x.tobytes() == run.theta_dot_d[i].tobytes(), i
        for B, result in zip(curvature, results, strict=True):
            B[:] = result.curvature
        qps += python.iterations
        statuses.add(compiled.status)
    if bound < 0.5:
        assert step_sqp.SqpStatus.QP_FAILED in statuses
    else:
        assert statuses == {step_sqp.SqpStatus.CONVERGED}
        assert qps > scenario.steps  # steps of more than one QP ran


def test_the_python_loop_stays_reachable(problem):
    assert SqpController(problem, 0.01, solver="sqp-daqp").compiled_loop == (daqp_native.AVAILABLE)
    assert not SqpController(problem, 0.01, solver="sqp-daqp", fast_path=False).compiled_loop
    assert not SqpController(problem, 0.01).compiled_loop  # SNOPT's has no loop


def test_the_compiled_box_is_step_bounds_bit_for_bit(problem):
    """Inside, at and beyond the joint limits (an empty box becomes its upper
    bounds' point)."""
    controller = SqpController(problem, 0.01, solver="sqp-daqp")
    arm = problem.arm
    rng = np.random.default_rng(3)
    lower, upper = np.empty(arm.n), np.empty(arm.n)
    span = arm.q_upper - arm.q_lower
    for _ in range(200):
        theta = rng.uniform(arm.q_lower - 0.1 * span, arm.q_upper + 0.1 * span)
        theta[0] = arm.q_upper[0]  # on a limit: (q_upper - theta) / T = 0
        step_terms.step_box(
            theta, arm.q_lower, arm.q_upper, controller.speed_limit, 0.01, lower, upper
        )
        expected = controller.step_bounds(theta)
        assert lower.tobytes() == expected[0].tobytes()
        assert upper.tobytes() == expected[1].tobytes()
