"""Trouble on purpose: infeasible steps, paths out of reach, singular configurations.

A run that cannot do what it is asked runs to the end anyway (with the scenario's
stop thresholds off: by default a run that far off its path stops at 0.1 m,
tests/test_divergence.py): every failed step
is counted with its solver code, the documented fallback is used, the summary
says ``degraded``, and no NaN reaches the state.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drake_constrained.laws.problem import ControlProblem, StepResult, StepStatus
from drake_constrained.laws.qp import DAQP_INFEASIBLE
from drake_constrained.maths.constraint import ConstraintKind, ConstraintSpec
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.maths.robot import PAPER_THETA0
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers.kinematic import KinematicController

#: A path of metres around p(0): far out of the arm's reach (~1.1 m), run to the end.
OUT_OF_REACH = {
    "trajectory.amplitude": [2.0, 2.0, 2.0],
    "trajectory.period": 4.0,
    "stop.tracking_error": None,
    "stop.constraint_residual": None,
}


def run(overrides: dict, duration: float = 1.0):
    scenario = load_scenario("case1", {"duration": duration, **overrides})
    return simulate(scenario=scenario)


def assert_ran_to_the_end_finite(result):
    assert len(result.t) == result.scenario.steps + 1
    assert np.all(np.isfinite(result.theta))
    assert np.all(np.isfinite(result.theta_dot_d))
    assert np.all(np.isfinite(result.w_k)) and np.all(np.isfinite(result.w_r))


def assert_failures_reported(result):
    """Every FALLBACK step is in the summary with its solver code; degraded is set."""
    s = result.summary
    failed = np.flatnonzero(result.status[:, 0] == StepStatus.FALLBACK)
    assert s.solver_failures == failed.size > 0
    assert s.degraded is True
    listed = s.failed_steps
    assert [entry.step for entry in listed] == failed[: len(listed)].tolist()
    for entry in listed:
        assert entry.solver_code == int(result.status[entry.step, 1])
        assert entry.t == pytest.approx(entry.step * result.scenario.period)


# --- the kinematic controller: no solver, so no failed steps; it must stay finite ---


@pytest.mark.parametrize("kind", ["plane", "point", "body"])
def test_kinematic_out_of_reach_stays_finite_and_says_how_badly_it_tracks(kind):
    result = run({**OUT_OF_REACH, "constraint.kind": kind, "constraint.H": None}, 2.0)
    assert_ran_to_the_end_finite(result)
    s = result.summary
    assert s.solver_failures == 0 and s.failed_steps == ()
    # Not silent: the summary shows the path was not followed.
    assert s.tracking_error_max_m > 1.0
    assert s.joint_limit_violations > 0


def test_kinematic_command_at_a_stretched_arm_is_finite_but_unbounded(arm):
    """q = 0 with the point constraint: J_rp has a zero singular value (~1e-15).

    The kinematic law uses a plain pseudo-inverse (no singular-value cut-off, no
    damping), so the command is finite but astronomically large. Recorded as is:
    this documents an unhandled failure mode, not a desired behaviour.
    """
    problem = ControlProblem.create(arm, ConstraintSpec(kind=ConstraintKind.POINT), PAPER_THETA0)
    controller = KinematicController(problem, 0.01)
    q = np.zeros(7)
    p_e = problem.kinematics.at(q).p_WE
    theta_dot = controller.command(q, p_e, np.zeros(3))
    assert np.all(np.isfinite(theta_dot))
    assert np.abs(theta_dot).max() > 1e6  # the blow-up; see docs/errors.md


def test_a_nan_command_is_replaced_by_zero_and_counted(monkeypatch):
    """ControllerSystem's last guard: a non-finite command never reaches theta."""
    original = KinematicController.compute

    def sometimes_nan(self, t, theta, p_d, p_d_dot, p_d_next, previous=None):
        result = original(self, t, theta, p_d, p_d_dot, p_d_next, previous)
        if 0.2 <= t < 0.3:
            return StepResult(np.full_like(result.theta_dot, np.nan), StepStatus.OK, 0)
        return result

    monkeypatch.setattr(KinematicController, "compute", sometimes_nan)
    result = run({}, 0.5)
    assert_ran_to_the_end_finite(result)
    assert_failures_reported(result)
    bad = np.flatnonzero(result.status[:, 0] == StepStatus.FALLBACK)
    assert bad.tolist() == list(range(20, 30))
    np.testing.assert_array_equal(result.theta_dot_d[bad], 0.0)


@pytest.mark.parametrize(
    "command, kept",
    [
        ([1e308] * 7, True),  # finite, though its sum overflows: kept
        ([-1e308, -1e308] + [0.0] * 5, True),
        ([0.1] * 6 + [math.nan], False),
        ([math.inf, -math.inf] + [0.0] * 5, False),  # a NaN sum
        ([0.0] * 6 + [-math.inf], False),
    ],
)
@pytest.mark.parametrize("as_list", [False, True])
def test_the_finite_guard_holds_exactly_the_commands_with_a_non_finite_entry(
    monkeypatch, arm, command, kept, as_list
):
    # The guard checks the command's sum first, term by term only where the sum is
    # not finite: a command is held iff every entry is finite (also a law that
    # returns a list).
    scenario = load_scenario("case1", {"controller.kind": "kinematic"})
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = KinematicController(problem, scenario.period)
    returned = list(command) if as_list else np.array(command)
    monkeypatch.setattr(
        controller, "compute", lambda *args, **kwargs: StepResult(returned, StepStatus.OK, 4)
    )
    context = controller.CreateDefaultContext()
    for port, value in (
        (controller.theta_input, scenario.q0),
        (controller.p_d_input, np.zeros(3)),
        (controller.p_d_dot_input, np.zeros(3)),
        (controller.p_d_next_input, np.zeros(3)),
    ):
        port.FixValue(context, np.asarray(value, dtype=float))
    # The update first, then the Context's state (get_mutable_discrete_state()
    # marks what depends on it out of date when called: after the update).
    update = controller.EvalUniquePeriodicDiscreteUpdate(context)
    context.get_mutable_discrete_state().SetFrom(update)
    held = controller.theta_dot_d_output.Eval(context)
    status = controller.status_output.Eval(context)
    if kept:
        np.testing.assert_array_equal(held, command)
        assert status.tolist() == [float(StepStatus.OK), 4.0]
    else:
        np.testing.assert_array_equal(held, 0.0)
        assert status.tolist() == [float(StepStatus.FALLBACK), 4.0]


# --- singular configurations: the gradients stay finite ---

SINGULAR = {
    "theta0 (w_k = 0, theta3 = pi/2)": PAPER_THETA0,
    "theta3 = 0 (w_k = 0)": (0.0, -math.pi / 6, 0.0, math.pi / 4, -math.pi / 3, math.pi / 4, 0.0),
    "stretched (q = 0)": (0.0,) * 7,
    "elbow straight (theta4 = 0)": (
        0.0,
        -math.pi / 6,
        math.pi / 2,
        0.0,
        -math.pi / 3,
        math.pi / 4,
        0.0,
    ),
}


@pytest.mark.parametrize("kind", list(ConstraintKind), ids=lambda k: k.value)
@pytest.mark.parametrize("q", list(SINGULAR.values()), ids=list(SINGULAR))
@pytest.mark.parametrize("branch", [1, -1, 0])
def test_gradients_at_singular_configurations_are_finite(arm, kind, q, branch):
    problem = ControlProblem.create(arm, ConstraintSpec(kind=kind), PAPER_THETA0)
    ind = evaluate_indices(
        problem.kinematics.at(np.array(q)), problem.constraint, kink_branch=branch
    )
    assert np.isfinite(ind.w_k) and np.isfinite(ind.w_r)
    assert np.all(np.isfinite(ind.grad_w_k)) and np.all(np.isfinite(ind.grad_w_r))
    # A gradient is bounded by the index's own scale per radian (no blow-up).
    assert np.abs(ind.grad_w_k).max() < 1e-2 and np.abs(ind.grad_w_r).max() < 10.0


def test_kink_branches_at_theta0_differ_in_sign_and_zero_is_their_mean(arm):
    problem = ControlProblem.create(arm, ConstraintSpec(), PAPER_THETA0)
    cfg = problem.kinematics.at(np.array(PAPER_THETA0))
    up, down, mid = (
        evaluate_indices(cfg, problem.constraint, kink_branch=b).grad_w_k for b in (1, -1, 0)
    )
    assert np.abs(up - down).max() > 1e-5  # the one-sided part is not round-off
    np.testing.assert_allclose(mid, (up + down) / 2, atol=1e-15)


def test_kinematic_gradient_gains_from_theta0_stay_finite():
    """Table 2's experiment 4 (K_k = 5, K_r = 0.5) starts on the kink of w_k."""
    result = run({"controller.K_k": 5.0, "controller.K_r": 0.5}, 1.0)
    assert_ran_to_the_end_finite(result)
    assert result.summary.degraded is False
    assert result.summary.tracking_error_max_m < 1e-3


# --- the optimising controllers: infeasible steps, counted, with the fallback ---

#: Solver codes that the controllers' docstrings name for an infeasible step.
# SNOPT's infeasibility infos; daqp's (the QP's default solver) infeasible exit flag.
INFEASIBLE_CODES = {"sqp": {11, 12, 13}, "qp": {DAQP_INFEASIBLE}}

INFEASIBLE = {
    "out-of-reach": OUT_OF_REACH,
    "velocity-bound-too-tight": {"controller.velocity_bound": 1e-4},
    "delta-tiny-at-a-slow-speed": {"controller.delta": 1e-9, "controller.velocity_bound": 0.01},
}


def optimiser(kind: str) -> str:
    pytest.importorskip(f"drake_constrained.systems.controllers.{kind}")
    return kind


def documented_fallback(kind: str, result, step: int, arm) -> np.ndarray:
    """The fallback command their docstrings describe, recomputed from the logs.

    Both start from the kinematic law with K_k = K_r = 0 and the scenario's K_p.
    Both scale it by one factor into the speed bound (capped by the model's own
    speed limits), then clip it to the joint-limit box.
    """
    from drake_constrained.simulation import make_path

    scenario = result.scenario
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    law = KinematicController(problem, scenario.period, K_p=scenario.controller.K_p)
    theta, t, T = result.theta[step], result.t[step], scenario.period
    p_d_dot = make_path(scenario, problem).evaluate(t)[1]
    command = law.command(theta, result.p_d[step], p_d_dot)
    v = np.minimum(scenario.controller.velocity_bound, arm.v_max)
    command = command / max(1.0, float(np.max(np.abs(command) / v)))
    lower = np.maximum(-v, (arm.q_lower - theta) / T)
    upper = np.minimum(v, (arm.q_upper - theta) / T)
    return np.minimum(np.maximum(command, lower), upper)


@pytest.mark.parametrize("overrides", list(INFEASIBLE.values()), ids=list(INFEASIBLE))
@pytest.mark.parametrize("kind", ["sqp", "qp"])
def test_infeasible_steps_are_counted_and_fall_back(arm, kind, overrides):
    result = run({"controller.kind": optimiser(kind), "controller.alpha": 0.9, **overrides}, 0.5)
    assert_ran_to_the_end_finite(result)
    assert_failures_reported(result)
    failed = np.flatnonzero(result.status[:, 0] == StepStatus.FALLBACK)
    codes = {int(code) for code in result.status[failed, 1]}
    assert codes <= INFEASIBLE_CODES[kind], codes
    for step in failed[:: max(1, failed.size // 5)]:
        np.testing.assert_allclose(
            result.theta_dot_d[step],
            documented_fallback(kind, result, step, arm),
            rtol=1e-9,
            atol=1e-12,
        )
    # The fallback stays inside the bounds the solver was given.
    bound = result.scenario.controller.velocity_bound
    assert np.abs(result.theta_dot_d).max() <= bound * (1 + 1e-9)
    assert result.summary.joint_limit_violations == 0


@pytest.mark.parametrize("kind", ["sqp", "qp"])
def test_a_tiny_delta_alone_is_not_infeasible(kind):
    """delta = 1e-9 m: the 7 joints can put p_e(theta~) on p_d(t+T) exactly.

    So no step fails. SNOPT keeps the tube to its feasibility tolerance (1e-9 m,
    :data:`~drake_constrained.solvers.STEP_SNOPT_OPTIONS`), not to delta when
    delta is smaller; the QP keeps the *linearised* tube, so the true error is
    the second-order term, ~1e-5 m here, whatever delta is.
    """
    result = run(
        {"controller.kind": optimiser(kind), "controller.alpha": 0.9, "controller.delta": 1e-9}, 0.5
    )
    assert_ran_to_the_end_finite(result)
    s = result.summary
    assert s.solver_failures == 0 and s.degraded is False
    if kind == "sqp":
        assert s.tracking_error_max_axis_m < 5e-9
    else:
        assert 1e-8 < s.tracking_error_max_axis_m < 1e-4


def test_sqp_fallback_keeps_the_constraint_out_of_reach():
    result = run({"controller.kind": optimiser("sqp"), **OUT_OF_REACH}, 0.5)
    assert result.summary.solver_failures > 0
    assert result.summary.constraint_violation_max < 1e-3


def test_qp_fallback_keeps_the_constraint_out_of_reach():
    result = run({"controller.kind": optimiser("qp"), **OUT_OF_REACH}, 0.5)
    assert result.summary.solver_failures > 0
    assert result.summary.constraint_violation_max < 1e-3
