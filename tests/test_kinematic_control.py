"""Closed-loop kinematic control (eqs. 22-32) in the Drake Diagram, and where it
goes unstable as K_r grows."""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies.stability import null_space_gain_limit
from drake_constrained.systems.controllers.base import ControlProblem
from drake_constrained.systems.controllers.kinematic import TABLE2_GAINS, KinematicController


def run(arm, **overrides):
    scenario = load_scenario("case1", overrides)
    return simulate(scenario=scenario, arm=arm)


@pytest.mark.parametrize("experiment", sorted(TABLE2_GAINS))
def test_table2_gains_track_and_hold_the_plane_for_40_s(arm, experiment):
    K_k, K_r = TABLE2_GAINS[experiment]
    result = run(arm, **{"controller.K_k": K_k, "controller.K_r": K_r})
    s = result.summary
    assert s["steps"] == 4000
    assert s["tracking_error_max_after_1s_m"] < 1e-3
    assert s["constraint_violation_max"] < 1e-6
    assert s["solver_failures"] == 0
    assert s["joint_limit_violations"] == 0
    # The integral is of the logged samples, over the whole 40 s.
    assert result.t[-1] == pytest.approx(40.0)
    assert s["W_r"] == pytest.approx(np.trapezoid(result.w_r, result.t))


def test_gradient_gains_raise_the_indices(arm):
    plain = run(arm, duration=10.0).summary
    k_gain = run(arm, duration=10.0, **{"controller.K_k": 5.0}).summary
    r_gain = run(arm, duration=10.0, **{"controller.K_r": 0.5}).summary
    # The paper: "increasing K_k does not change significantly the manipulability".
    assert k_gain["W_k"] > 1.001 * plain["W_k"]
    assert r_gain["W_r"] > plain["W_r"]


def test_command_meets_the_constraint_and_the_task_exactly(arm, q0):
    scenario = load_scenario("case1")
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = KinematicController(problem, 0.01, K_k=1.0, K_r=0.3)
    rng = np.random.default_rng(3)
    theta = q0 + 0.05 * rng.standard_normal(7)
    p_d = problem.kinematics.at(theta).p_WE + [0.002, -0.001, 0.003]
    p_d_dot = np.array([0.01, 0.02, -0.01])
    qd = controller.command(theta, p_d, p_d_dot)
    cfg = problem.kinematics.at(theta)
    f = problem.constraint.residual(cfg)
    A = problem.constraint.jacobian(cfg)
    np.testing.assert_allclose(A @ qd[:4], -problem.constraint.gain * f, atol=1e-12)
    u_p = controller.K_p * (p_d - cfg.p_WE) + p_d_dot
    np.testing.assert_allclose(cfg.Jv_WE @ qd, u_p, atol=1e-12)


def test_body_kind_keeps_the_velocity_residual_zero(arm):
    result = run(arm, duration=5.0, **{"constraint.kind": "body"})
    s = result.summary
    assert s["constraint_violation_kind"] == "velocity A(theta_n) theta_dot_d [m/s]"
    assert s["constraint_violation_max"] < 1e-12
    assert s["tracking_error_max_after_1s_m"] < 1e-3


def test_dynamic_internal_loop_tracks_with_a_lag(arm):
    ideal = run(arm, duration=5.0).summary
    dynamic = run(arm, duration=5.0, **{"internal_loop.kind": "dynamic"}).summary
    assert dynamic["tracking_error_max_after_1s_m"] < 1e-3
    assert dynamic["constraint_violation_max"] < 1e-6
    # What the ideal loop hides: the servo's lag shows as extra tracking error.
    assert dynamic["tracking_error_rms_m"] > 1.5 * ideal["tracking_error_rms_m"]


def test_kr_stability_boundary_matches_the_linearised_prediction(arm):
    """K_r* = 2 / (T |lambda|) predicts where the ideal loop diverges (see stability.py)."""
    settled = run(arm, duration=10.0, **{"controller.K_r": 200.0})
    scenario = settled.scenario
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    K_star = null_space_gain_limit(problem, settled.theta[-1], scenario.period)
    assert 3000 < K_star < 15000  # measured here: ~7000 for T = 0.01 s
    below = run(arm, duration=10.0, **{"controller.K_r": 0.6 * K_star}).summary
    above = run(arm, duration=10.0, **{"controller.K_r": 1.3 * K_star}).summary
    assert below["tracking_error_max_after_1s_m"] < 1e-3
    assert above["tracking_error_max_after_1s_m"] > 0.1


def test_kr_stability_boundary_of_the_dynamic_loop(arm):
    """The servo's lag lowers the boundary: fine at K_r = 300, diverged at 3000."""
    loop = {"internal_loop.kind": "dynamic", "duration": 10.0}
    stable = run(arm, **loop, **{"controller.K_r": 300.0}).summary
    unstable = run(arm, **loop, **{"controller.K_r": 3000.0}).summary
    assert stable["tracking_error_max_after_1s_m"] < 1e-3
    assert unstable["tracking_error_max_after_1s_m"] > 0.1
