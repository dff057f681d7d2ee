"""SQP controller (eqs. 33-42): gradients, closed-loop properties, solvers, fallback."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import ControlProblem, StepStatus
from drake_constrained.maths.constraint import Constraint, ConstraintKind, ConstraintSpec
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers.sqp import SqpController

CASES = ("case1", "case2")
ALPHAS = (0.0, 0.5, 1.0)
#: CI horizon [s]; the full 40 s runs are marked long.
SHORT = 4.0
FULL = 40.0
#: Slack on the tube: SNOPT's "Major feasibility tolerance" is 1e-9 m.
TUBE_SLACK = 1e-6
#: Central-difference step in x [rad/s]: theta~ moves by T * H_STEP = 1e-6 rad.
H_STEP = 1e-4


def run(case: str, duration: float, **controller) -> dict:
    overrides = {"duration": duration}
    overrides.update({f"controller.{key}": value for key, value in controller.items()})
    return simulate(scenario=load_scenario(case, overrides))


_CACHE: dict = {}


def cached_run(case: str, duration: float, **controller):
    key = (case, duration, tuple(sorted(controller.items())))
    if key not in _CACHE:
        _CACHE[key] = run(case, duration, **controller)
    return _CACHE[key]


def make_controller(arm, kind: str, **kwargs) -> SqpController:
    problem = ControlProblem.create(
        arm, ConstraintSpec(kind=ConstraintKind(kind)), load_scenario("case1").q0
    )
    return SqpController(problem, 0.01, **kwargs)


# --- analytic gradients -------------------------------------------------------------


def central_difference(f, x, h=H_STEP):
    columns = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = h
        columns.append((np.asarray(f(x + dx)) - np.asarray(f(x - dx))) / (2 * h))
    return np.stack(columns, axis=-1)


@pytest.mark.parametrize("kind", list(ConstraintKind))
@pytest.mark.parametrize("alpha", [0.0, 0.3, 1.0])
def test_autodiff_gradients_match_finite_differences_of_the_float_path(arm, kind, alpha):
    controller = make_controller(arm, kind, alpha=alpha)
    rng = np.random.default_rng(40)
    for _ in range(4):
        controller.law._step.theta = rng.uniform(arm.q_lower + 0.2, arm.q_upper - 0.2)
        x = rng.uniform(-0.5, 0.5, size=arm.n)
        # A non-identity input derivative checks the chain rule through dx.
        dx = rng.normal(size=(arm.n, arm.n))
        x_ad = InitializeAutoDiff(x, dx)

        cost = controller.law._objective(x_ad)
        cost_fd = central_difference(lambda z: controller.law._objective(z), x)
        assert cost.value() == pytest.approx(controller.law._objective(x), rel=1e-12)
        np.testing.assert_allclose(cost.derivatives(), cost_fd @ dx, rtol=1e-5, atol=1e-9)

        rows = controller.law._constraint_rows(x_ad)
        rows_fd = central_difference(lambda z: controller.law._constraint_rows(z), x)
        np.testing.assert_allclose(
            ExtractValue(rows).ravel(), controller.law._constraint_rows(x), atol=1e-15
        )
        np.testing.assert_allclose(ExtractGradient(rows), rows_fd @ dx, rtol=1e-6, atol=1e-9)


def test_constraint_rows_are_p_e_and_the_residual_at_theta_tilde(arm, kin):
    controller = make_controller(arm, "plane")
    theta = np.array(load_scenario("case1").q0) + 0.05
    controller.law._step.theta = theta
    x = np.linspace(-0.3, 0.3, arm.n)
    cfg = kin.at(theta + 0.01 * x)
    constraint = Constraint(ConstraintSpec(), kin.at(controller.problem.q0))
    rows = controller.law._constraint_rows(x)
    np.testing.assert_allclose(rows[:3], cfg.p_WE, atol=1e-15)
    np.testing.assert_allclose(rows[3:], constraint.residual(cfg), atol=1e-15)


# --- the program is built once --------------------------------------------------------


def test_program_is_built_once_and_only_its_bounds_change(arm):
    controller = make_controller(arm, "plane")
    prog = controller.program
    counts = (len(prog.GetAllCosts()), len(prog.GetAllConstraints()))
    theta = controller.problem.q0.copy()
    p_e = controller.problem.kinematics.at(theta).p_WE.copy()
    for step in range(3):
        target = p_e + np.array([0.0, 2e-4, 1e-4]) * (step + 1)
        result = controller.compute(0.01 * step, theta, target, np.zeros(3), target)
        assert result.status == StepStatus.OK
        theta = theta + 0.01 * result.theta_dot
    assert controller.program is prog
    assert (len(prog.GetAllCosts()), len(prog.GetAllConstraints())) == counts
    lower = controller.law._rows.evaluator().lower_bound()
    np.testing.assert_allclose(lower[:3], target - controller.delta)


def test_box_combines_joint_limits_and_the_speed_bound(arm):
    controller = make_controller(arm, "plane", velocity_bound=0.5)
    theta = controller.problem.q0.copy()
    theta[1] = arm.q_upper[1] - 1e-3  # 1 mrad below its upper limit
    lower, upper = controller.step_bounds(theta)
    assert upper[1] == pytest.approx(1e-3 / 0.01)
    assert lower[1] == -0.5
    np.testing.assert_array_equal(upper[[0, 2, 3, 4, 5, 6]], 0.5)


@pytest.mark.parametrize(
    "field, value", [("alpha", 1.5), ("solver", "gurobi"), ("delta", 0.0), ("kink_branch", 2)]
)
def test_bad_settings_are_refused_with_the_field_named(arm, field, value):
    with pytest.raises(ValidationError, match=field):
        make_controller(arm, "plane", **{field: value})


# --- closed loop ---------------------------------------------------------------------


def check_run_properties(result, delta: float = 1e-3) -> None:
    s = result.summary
    assert s.solver_failures == 0, s.failed_steps[:5]
    # Every step solved: OK, or SNOPT's info 3 (accepted, counted apart: a handful of
    # 4000 steps at alpha = 1), and the tube and plane below hold at those steps too.
    statuses = result.status[:, 0]
    assert np.all((statuses == StepStatus.OK) | (statuses == StepStatus.INACCURATE))
    assert s.inaccurate_steps == int(np.sum(statuses == StepStatus.INACCURATE)) <= 10
    assert s.tracking_error_max_axis_m <= delta + TUBE_SLACK
    assert s.constraint_violation_max < 1e-8  # [m], the plane
    assert s.joint_limit_violations == 0
    assert np.all(np.abs(result.theta_dot_d) <= 0.5 + 1e-9)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("alpha", ALPHAS)
def test_every_step_solves_inside_the_tube_on_the_plane(case, alpha):
    check_run_properties(cached_run(case, SHORT, kind="sqp", alpha=alpha))


@pytest.mark.parametrize("case", CASES)
def test_optimising_beats_kinematic_control_on_its_index(case):
    kinematic = cached_run(case, SHORT, kind="kinematic").summary
    for_w_k = cached_run(case, SHORT, kind="sqp", alpha=1.0).summary
    for_w_r = cached_run(case, SHORT, kind="sqp", alpha=0.0).summary
    assert for_w_k.W_k > 10 * kinematic.W_k
    assert for_w_r.W_r > 1.03 * kinematic.W_r
    # alpha trades one index for the other.
    assert for_w_k.W_k > for_w_r.W_k
    assert for_w_r.W_r > for_w_k.W_r


@pytest.mark.long
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("alpha", ALPHAS)
def test_full_horizon_every_step_solves_inside_the_tube(case, alpha):
    check_run_properties(cached_run(case, FULL, kind="sqp", alpha=alpha))


@pytest.mark.long
@pytest.mark.parametrize("case", CASES)
def test_full_horizon_optimising_beats_kinematic_control(case):
    kinematic = cached_run(case, FULL, kind="kinematic").summary
    assert cached_run(case, FULL, kind="sqp", alpha=1.0).summary.W_k > (10 * kinematic.W_k)
    assert cached_run(case, FULL, kind="sqp", alpha=0.0).summary.W_r > (1.03 * kinematic.W_r)


def test_ipopt_is_selectable_and_solves(arm):
    controller = make_controller(arm, "plane", solver="ipopt")
    assert controller.solver_name == "ipopt"
    result = run("case1", 0.2, kind="sqp", solver="ipopt", alpha=0.5)
    check_run_properties(result)
    # IPOPT's status 0 is Solve_Succeeded.
    np.testing.assert_array_equal(result.status[:, 1], 0)


def test_normalized_indices_are_a_labelled_other_problem(arm):
    controller = make_controller(arm, "plane", normalize_indices=True)
    assert controller.problem_label == "normalized"
    assert make_controller(arm, "plane").problem_label == "paper"
    scale_k, scale_r = controller.index_scales
    assert scale_k > 0 and 0.05 < scale_r < 0.12
    check_run_properties(run("case1", 0.5, kind="sqp", normalize_indices=True))


def test_body_kind_holds_the_velocity_constraint():
    result = simulate(
        scenario=load_scenario(
            "case1", {"duration": 0.5, "controller.kind": "sqp", "constraint.kind": "body"}
        )
    )
    assert result.summary.solver_failures == 0
    # A(theta~) x = 0 at theta~; at theta(t) the residual is O(T |dA| |x|^2).
    assert result.summary.constraint_violation_max < 1e-3
    assert result.summary.tracking_error_max_axis_m <= 1e-3 + TUBE_SLACK


def test_infeasible_steps_fall_back_and_are_counted():
    # 1e-4 rad/s cannot follow p_d: the tube is left within ~0.4 s.
    result = run("case1", 1.0, kind="sqp", velocity_bound=1e-4)
    s = result.summary
    failed = result.status[:, 0] == StepStatus.FALLBACK
    assert s.solver_failures == int(failed.sum()) > 0
    assert s.degraded
    assert np.all(np.isfinite(result.theta))
    # The fallback is clipped to the box: never faster than the bound.
    assert np.all(np.abs(result.theta_dot_d[failed]) <= 1e-4 + 1e-12)
    # ... and it is not a zero command (it still moves towards p_d).
    assert np.all(np.linalg.norm(result.theta_dot_d[failed], axis=1) > 0)
    # The solver's own codes are recorded (SNOPT's info is never 0).
    assert np.all(result.status[failed, 1] != 0)
