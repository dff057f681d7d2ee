"""The linearised per-step QP controller: one step against its constraints, and the
closed loop (tube, constraint, indices against the kinematic controller, failures).

Short horizons (4 s) run in CI; the paper's 40 s runs are under ``-m long``.
Measured on case I, 40 s (T = 0.01 s, delta = 1 mm): kinematic W_k = 5.13e-4,
W_r = 3.150; qp alpha = 1: W_k = 6.48e-3; alpha = 0: W_r = 3.362; worst axis
error 1.015 mm (the tube plus the linearisation's second-order term), worst
|f| = 1.1e-8 m (2.6e-5 m with the velocity-level row A x = -k_c f).
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.kinematic import kinematic_command
from drake_constrained.laws.problem import ControlProblem, StepStatus, index_scales
from drake_constrained.laws.qp import DAQP_INFEASIBLE, EMPTY_BOX_CODE, OSQP_SOLVED
from drake_constrained.maths.constraint import ConstraintSpec
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import make_path, simulate
from drake_constrained.systems.controllers import make_controller
from drake_constrained.systems.controllers.qp import QpController

SHORT = 4.0
DELTA = 0.001
#: What the linearisation may add to the tube over one step [m] (measured <= 15 um).
LINEARISATION_ALLOWANCE = 3e-5
#: Worst |f| the QP may leave [m]: the issue's bound (measured at most 1.1e-8 m on
#: every scenario in sims/ over 40 s: experiments/qp_constraint_accuracy.py).
CONSTRAINT_ALLOWANCE = 1e-6
#: Worst |f| of the velocity-level row A x = -k_c f at 0.5 rad/s [m] (measured
#: 2.6e-5 m over 40 s on case I).
VELOCITY_LEVEL_ALLOWANCE = 5e-5


def run(arm, case: str, duration: float, **controller):
    overrides = {"controller.kind": "qp", "duration": duration}
    overrides.update({f"controller.{key}": value for key, value in controller.items()})
    return simulate(scenario=load_scenario(case, overrides=overrides), arm=arm)


def run_kinematic(arm, case: str, duration: float):
    overrides = {"controller.kind": "kinematic", "duration": duration}
    return simulate(scenario=load_scenario(case, overrides=overrides), arm=arm)


@pytest.fixture(scope="module")
def kinematic_short(arm):
    return run_kinematic(arm, "case1", SHORT).summary


@pytest.fixture(scope="module")
def on_path(arm):
    """theta at t = 2 s of a kinematic run (on the plane), and the path there."""
    scenario = load_scenario("case1", overrides={"duration": 2.0})
    result = simulate(scenario=scenario, arm=arm)
    path = make_path(scenario, ControlProblem.create(arm, scenario.constraint, scenario.q0))
    return result.theta[-1], path, result.t[-1]


@pytest.fixture
def step(on_path):
    """(theta, p_d, p_d_dot, p_d_next) at t = 2 s, with p_d(t + T) 0.3 mm off."""
    theta, path, t = on_path
    T = 0.01
    p_d, p_d_dot = path.evaluate(t)
    p_d_next = path.evaluate(t + T)[0] + np.array([3e-4, -2e-4, 1e-4])
    return theta, p_d, p_d_dot, p_d_next


def check_step(controller, problem, theta, x, p_d_next, tol=1e-7, constraint_tol=None):
    """x satisfies (39')-(42) of the controller's QP at theta; the constraint is
    checked where the step lands, f(theta + T x) [m], not through the QP's model."""
    T = controller.period
    constraint = problem.constraint
    cfg = problem.kinematics.at(theta)
    tube = p_d_next - cfg.p_WE - T * cfg.Jv_WE @ x
    assert np.all(np.abs(tube) <= controller.delta + tol * T)
    landed = constraint.residual(problem.kinematics.at(theta + T * x))
    assert np.all(np.abs(landed) <= (tol if constraint_tol is None else constraint_tol))
    lo, hi = controller.step_bounds(theta)
    assert np.all(x >= lo - tol) and np.all(x <= hi + tol)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_one_step_is_feasible_and_both_solvers_agree(problem, step, alpha):
    theta, p_d, p_d_dot, p_d_next = step
    results = {}
    for solver in ("osqp", "clarabel"):
        controller = QpController(problem, 0.01, alpha=alpha, qp_solver=solver)
        result = controller.compute(0.0, theta, p_d, p_d_dot, p_d_next)
        assert result.status == StepStatus.OK
        check_step(controller, problem, theta, result.theta_dot, p_d_next)
        results[solver] = result.theta_dot
    assert results["osqp"][0] != 0.0  # a real solution, not a held zero
    # Two unrelated algorithms (ADMM + polishing, interior point) find the same x.
    np.testing.assert_allclose(results["osqp"], results["clarabel"], atol=1e-5)


def test_step_improves_the_weighted_index_over_the_kinematic_command(problem, step):
    theta, p_d, p_d_dot, p_d_next = step
    for alpha in (0.0, 1.0):
        controller = QpController(problem, 0.01, alpha=alpha)
        x = controller.compute(0.0, theta, p_d, p_d_dot, p_d_next).theta_dot
        x_kin = kinematic_command(problem, theta, p_d, p_d_dot, controller.K_p)
        ind = evaluate_indices(problem.kinematics.at(theta), problem.constraint)
        g = alpha * ind.grad_w_k + (1 - alpha) * ind.grad_w_r
        # The kinematic command is feasible here (up to its velocity-level drift,
        # second order in T), so the optimum is at least as good.
        check_step(controller, problem, theta, x_kin, p_d_next, tol=1e-6, constraint_tol=1e-5)
        assert g @ x > g @ x_kin + 1e-3 * abs(g @ x_kin)


@pytest.mark.parametrize("kind", ["plane", "point", "rcm"])
def test_step_lands_on_the_constraint_to_third_order(arm, on_path, kind):
    """From a point 0.2 mm off the constraint (anchor at theta(2 s) moved by 1 mrad)
    and from rest (a cold guess, so the second-order term is re-linearised), the
    step lands on it: f(theta + T x), computed by the kinematics, not by the QP's
    model. The velocity-level row A x = -k_c f misses by about f (1 - k_c T)."""
    theta, path, t = on_path
    anchor = theta + 1e-3 * np.array([1.0, -1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    problem = ControlProblem.create(arm, ConstraintSpec(kind=kind), anchor)
    p_d, p_d_dot = path.evaluate(t)
    p_d_next = path.evaluate(t + 0.01)[0]
    f0 = problem.constraint.residual(problem.kinematics.at(theta))
    assert np.abs(f0).max() > 1e-4
    landed = {}
    for level in ("position", "velocity"):
        controller = QpController(problem, 0.01, alpha=0.5, constraint_level=level)
        result = controller.compute(t, theta, p_d, p_d_dot, p_d_next)
        assert result.status == StepStatus.OK
        x = result.theta_dot
        landed[level] = problem.constraint.residual(problem.kinematics.at(theta + 0.01 * x))
        if level == "position":
            assert result.solves >= 2  # the cold guess was corrected
            check_step(controller, problem, theta, x, p_d_next, constraint_tol=1e-8)
    assert np.abs(landed["velocity"]).max() > 0.5 * np.abs(f0).max()


@pytest.mark.parametrize(
    "case, duration",
    [("case1", SHORT), ("panda_case1", 1.0), ("panda_surgery", 1.0), ("panda_surgery_rcm", 1.0)],
)
def test_closed_loop_holds_every_holonomic_kind_to_a_micrometre(case, duration):
    """plane (two arms), point (m = 2) and rcm: |f| <= 1e-6 m at every sample, where
    the velocity-level row leaves micrometres (measured 1.9e-5, 6.0e-6, 2.4e-6 and
    3.0e-6 m over 4 s)."""
    position = simulate(
        scenario=load_scenario(case, {"controller.kind": "qp", "duration": duration})
    ).summary
    velocity = simulate(
        scenario=load_scenario(
            case,
            {"controller.kind": "qp", "duration": duration, "controller.qp_constraint": "velocity"},
        )
    ).summary
    assert position.solver_failures == 0
    assert position.constraint_violation_max <= CONSTRAINT_ALLOWANCE
    assert velocity.constraint_violation_max > 10 * position.constraint_violation_max


def test_feedback_tracking_is_an_equality(problem, step):
    theta, p_d, p_d_dot, p_d_next = step
    controller = QpController(problem, 0.01, alpha=0.0, tracking="feedback")
    result = controller.compute(0.0, theta, p_d, p_d_dot, p_d_next)
    assert result.status == StepStatus.OK
    cfg = problem.kinematics.at(theta)
    u_p = controller.K_p * (p_d - cfg.p_WE) + p_d_dot
    np.testing.assert_allclose(cfg.Jv_WE @ result.theta_dot, u_p, atol=1e-7)


def test_empty_joint_box_falls_back_without_solving(problem, arm, step):
    theta, p_d, p_d_dot, p_d_next = step
    theta = theta.copy()
    theta[0] = arm.q_upper[0] + 0.5  # needs -50 rad/s to re-enter in one step
    controller = QpController(problem, 0.01)
    result = controller.compute(0.0, theta, p_d, p_d_dot, p_d_next)
    assert result.status == StepStatus.FALLBACK
    assert result.solver_code == EMPTY_BOX_CODE
    assert np.all(np.isfinite(result.theta_dot))
    assert result.theta_dot[0] < 0.0  # back towards the limits


def test_normalised_indices_are_labelled_and_scaled(problem):
    scales = index_scales(problem)
    # formulation.md: w_k peaks at about 1.64e-4 m^3; w_r is ~0.08 m^3 near theta(0).
    assert 1.2e-4 < scales.w_k < 1.7e-4
    assert 0.05 < scales.w_r < 1.0
    plain = QpController(problem, 0.01)
    normalised = QpController(problem, 0.01, normalize_indices=True)
    assert "not the paper" in normalised.objective_label
    assert "paper" in plain.objective_label and "not" not in plain.objective_label


def test_bad_settings_are_named(problem):
    from drake_constrained.errors import ValidationError

    with pytest.raises(ValidationError, match="alpha"):
        QpController(problem, 0.01, alpha=1.5)
    with pytest.raises(ValidationError, match="tracking"):
        QpController(problem, 0.01, tracking="box")


def test_registry_builds_the_qp_from_settings(problem):
    scenario = load_scenario(
        "case1",
        overrides={
            "controller.kind": "qp",
            "controller.alpha": 0.25,
            "controller.qp_solver": "clarabel",
        },
    )
    controller = make_controller(problem, scenario.period, scenario.controller)
    assert isinstance(controller, QpController)
    assert controller.alpha == 0.25 and controller.qp_solver == "clarabel"


def check_closed_loop(result, velocity_bound=0.5):
    s = result.summary
    assert s.solver_failures == 0
    assert set(result.status[:, 1].astype(int)) == {OSQP_SOLVED}
    assert s.tracking_error_max_axis_m <= DELTA + LINEARISATION_ALLOWANCE
    assert s.constraint_violation_max < CONSTRAINT_ALLOWANCE
    assert s.joint_limit_violations == 0
    assert np.abs(result.theta_dot_d).max() <= velocity_bound + 1e-6


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_closed_loop_tracks_in_the_tube_and_holds_the_plane(arm, case):
    check_closed_loop(run(arm, case, SHORT, alpha=0.5))


def test_alpha_one_beats_kinematic_on_w_k(arm, kinematic_short):
    qp = run(arm, "case1", SHORT, alpha=1.0).summary
    # Measured over 4 s: 5.6e-4 against 5.4e-6 (the kinematic run sits on w_k's zero).
    assert qp.W_k > 10 * kinematic_short.W_k


def test_alpha_zero_beats_kinematic_on_w_r(arm, kinematic_short):
    qp = run(arm, "case1", SHORT, alpha=0.0).summary
    assert qp.W_r > kinematic_short.W_r * 1.02


def test_infeasible_setting_counts_failures_and_stays_in_bounds(arm):
    # 1 mrad/s cannot follow p_d_dot (~2 cm/s): the tube becomes infeasible.
    bound = 0.001
    result = run(arm, "case1", 1.0, velocity_bound=bound)
    s = result.summary
    failed = result.status[:, 0] == StepStatus.FALLBACK
    assert s.solver_failures == int(failed.sum()) > 50
    assert s.degraded
    assert {f.solver_code for f in s.failed_steps} == {DAQP_INFEASIBLE}
    # The fallback is brought inside the speed bound.
    assert np.abs(result.theta_dot_d[failed]).max() <= bound + 1e-12


def test_clarabel_closed_loop_matches_osqp(arm):
    osqp = run(arm, "case1", 2.0, alpha=0.0, qp_solver="osqp").summary
    clarabel = run(arm, "case1", 2.0, alpha=0.0, qp_solver="clarabel").summary
    assert clarabel.solver_failures == 0
    assert clarabel.W_r == pytest.approx(osqp.W_r, rel=1e-4)


@pytest.mark.long
def test_full_horizon_case1(arm):
    kinematic = run_kinematic(arm, "case1", 40.0).summary
    at_one = run(arm, "case1", 40.0, alpha=1.0)
    at_zero = run(arm, "case1", 40.0, alpha=0.0)
    for result in (at_one, at_zero):
        check_closed_loop(result)
    assert at_one.summary.W_k > 10 * kinematic.W_k
    assert at_zero.summary.W_r > 1.05 * kinematic.W_r


@pytest.mark.long
@pytest.mark.parametrize(
    "case", ["case1", "case2", "panda_case1", "panda_surgery", "panda_surgery_rcm"]
)
def test_full_horizon_holds_the_constraint_on_every_scenario(case):
    """Every scenario in sims/ over 40 s (measured at most 1.1e-8 m)."""
    summary = simulate(
        scenario=load_scenario(case, {"controller.kind": "qp", "duration": 40.0})
    ).summary
    assert summary.solver_failures == 0
    assert summary.constraint_violation_max <= CONSTRAINT_ALLOWANCE


@pytest.mark.long
def test_full_horizon_case2(arm):
    kinematic = run_kinematic(arm, "case2", 40.0).summary
    at_zero = run(arm, "case2", 40.0, alpha=0.0)
    check_closed_loop(at_zero)
    assert at_zero.summary.W_r > kinematic.W_r


def test_osqp_non_convergence_is_retried_with_clarabel_not_failed():
    """A Panda constraint offset where ADMM runs out of iterations on some steps
    (found by tests/test_generality.py's sweep of offsets): Clarabel solves them."""
    overrides = {
        "controller.kind": "qp",
        "controller.qp_solver": "osqp",
        "duration": 1.0,
        "robot.constraint_offset": [0.04, 0.03, 0.05],
    }
    summary = simulate(scenario=load_scenario("panda_case1", overrides=overrides)).summary
    assert summary.retried_steps > 0
    assert summary.solver_failures == 0 and not summary.degraded
    assert summary.constraint_violation_max < 1e-5
    assert summary.tracking_error_max_axis_m < 1e-3 + 2e-5
