"""Trouble on purpose: infeasible steps, paths out of reach, singular configurations.

A run that cannot do what it is asked runs to the end anyway: every failed step
is counted with its solver code, the documented fallback is used, the summary
says ``degraded``, and no NaN reaches the state.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drake_constrained.constraint import ConstraintKind, ConstraintSpec
from drake_constrained.controllers.base import ControlProblem, StepResult, StepStatus
from drake_constrained.controllers.kinematic import KinematicController
from drake_constrained.indices import evaluate_indices
from drake_constrained.robot import PAPER_THETA0
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

#: A path of metres around p(0): far out of the arm's reach (~1.1 m).
OUT_OF_REACH = {"trajectory.amplitude": [2.0, 2.0, 2.0], "trajectory.period": 4.0}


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
    assert s["solver_failures"] == failed.size > 0
    assert s["degraded"] is True
    listed = s["failed_steps"]
    assert [entry["step"] for entry in listed] == failed[: len(listed)].tolist()
    for entry in listed:
        assert entry["solver_code"] == int(result.status[entry["step"], 1])
        assert entry["t"] == pytest.approx(entry["step"] * result.scenario.period)


# --- the kinematic controller: no solver, so no failed steps; it must stay finite ---

@pytest.mark.parametrize("kind", ["plane", "point", "body"])
def test_kinematic_out_of_reach_stays_finite_and_says_how_badly_it_tracks(kind):
    result = run({**OUT_OF_REACH, "constraint.kind": kind, "constraint.H": None}, 2.0)
    assert_ran_to_the_end_finite(result)
    s = result.summary
    assert s["solver_failures"] == 0 and s["failed_steps"] == []
    # Not silent: the summary shows the path was not followed.
    assert s["tracking_error_max_m"] > 1.0
    assert s["joint_limit_violations"] > 0


def test_kinematic_command_at_a_stretched_arm_is_finite_but_unbounded(arm):
    """q = 0 with the point constraint: J_rp has a zero singular value (~1e-15).

    The kinematic law uses a plain pseudo-inverse (no singular-value cut-off, no
    damping), so the command is finite but astronomically large. Recorded as is:
    this documents an unhandled failure mode, not a desired behaviour.
    """
    problem = ControlProblem.create(arm, ConstraintSpec(kind=ConstraintKind.POINT),
                                    PAPER_THETA0)
    controller = KinematicController(problem, 0.01)
    q = np.zeros(7)
    p_e = problem.kinematics.at(q).p_WE
    theta_dot = controller.command(q, p_e, np.zeros(3))
    assert np.all(np.isfinite(theta_dot))
    assert np.abs(theta_dot).max() > 1e6  # the blow-up; see docs/errors.md


def test_a_nan_command_is_replaced_by_zero_and_counted(monkeypatch):
    """ControllerSystem's last guard: a non-finite command never reaches theta."""
    original = KinematicController.compute

    def sometimes_nan(self, t, theta, p_d, p_d_dot, p_d_next):
        result = original(self, t, theta, p_d, p_d_dot, p_d_next)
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


# --- singular configurations: the gradients stay finite ---

SINGULAR = {
    "theta0 (w_k = 0, theta3 = pi/2)": PAPER_THETA0,
    "theta3 = 0 (w_k = 0)": (0.0, -math.pi / 6, 0.0, math.pi / 4, -math.pi / 3,
                             math.pi / 4, 0.0),
    "stretched (q = 0)": (0.0,) * 7,
    "elbow straight (theta4 = 0)": (0.0, -math.pi / 6, math.pi / 2, 0.0, -math.pi / 3,
                                    math.pi / 4, 0.0),
}


@pytest.mark.parametrize("kind", list(ConstraintKind), ids=lambda k: k.value)
@pytest.mark.parametrize("q", list(SINGULAR.values()), ids=list(SINGULAR))
@pytest.mark.parametrize("branch", [1, -1, 0])
def test_gradients_at_singular_configurations_are_finite(arm, kind, q, branch):
    problem = ControlProblem.create(arm, ConstraintSpec(kind=kind), PAPER_THETA0)
    ind = evaluate_indices(problem.kinematics.at(np.array(q)), problem.constraint,
                           kink_branch=branch)
    assert np.isfinite(ind.w_k) and np.isfinite(ind.w_r)
    assert np.all(np.isfinite(ind.grad_w_k)) and np.all(np.isfinite(ind.grad_w_r))
    # A gradient is bounded by the index's own scale per radian (no blow-up).
    assert np.abs(ind.grad_w_k).max() < 1e-2 and np.abs(ind.grad_w_r).max() < 10.0


def test_kink_branches_at_theta0_differ_in_sign_and_zero_is_their_mean(arm):
    problem = ControlProblem.create(arm, ConstraintSpec(), PAPER_THETA0)
    cfg = problem.kinematics.at(np.array(PAPER_THETA0))
    up, down, mid = (evaluate_indices(cfg, problem.constraint, kink_branch=b).grad_w_k
                     for b in (1, -1, 0))
    assert np.abs(up - down).max() > 1e-5  # the one-sided part is not round-off
    np.testing.assert_allclose(mid, (up + down) / 2, atol=1e-15)


def test_kinematic_gradient_gains_from_theta0_stay_finite():
    """Table 2's experiment 4 (K_k = 5, K_r = 0.5) starts on the kink of w_k."""
    result = run({"controller.K_k": 5.0, "controller.K_r": 0.5}, 1.0)
    assert_ran_to_the_end_finite(result)
    assert result.summary["degraded"] is False
    assert result.summary["tracking_error_max_m"] < 1e-3
