"""Drake's differential IK baselines: the plain end-effector task leaves the plane,
the stacked-constraint workaround holds it; both track.

Measured on case I (T = 0.01 s): plain diffik |f| reaches 1.17 mm after 4 s and
23.2 mm after 40 s; diffik-constrained stays below 3.5e-8 m; both track within
11 um per axis. Short horizons run in CI, the 40 s ones under ``-m long``.
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.problem import ControlProblem, StepStatus
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import make_path, simulate
from drake_constrained.systems.controllers import make_controller
from drake_constrained.systems.controllers.diffik import (
    ConstrainedDiffIkController,
    DiffIkController,
)
from drake_constrained.systems.controllers.kinematic import KinematicController

#: Both variants track p_d to this, per axis [m] (measured 1.1e-5).
TRACKING = 2e-5
#: The constrained variant's worst |f| [m] (measured 3.4e-8 over 40 s).
HELD = 1e-6


def run(arm, kind: str, case: str, duration: float, **controller):
    overrides = {"controller.kind": kind, "duration": duration}
    overrides.update({f"controller.{key}": value for key, value in controller.items()})
    return simulate(scenario=load_scenario(case, overrides=overrides), arm=arm)


@pytest.fixture(scope="module")
def step(arm):
    """(theta, p_d, p_d_dot) at t = 2 s of a kinematic run, with p_d 0.3 mm off."""
    scenario = load_scenario("case1", overrides={"duration": 2.0})
    result = simulate(scenario=scenario, arm=arm)
    path = make_path(scenario, ControlProblem.create(arm, scenario.constraint, scenario.q0))
    p_d, p_d_dot = path.evaluate(result.t[-1])
    return result.theta[-1], p_d + np.array([3e-4, -2e-4, 1e-4]), p_d_dot


def test_plain_diffik_is_the_least_norm_task_solution(problem, step):
    theta, p_d, p_d_dot = step
    controller = DiffIkController(problem, 0.01)
    result = controller.compute(0.0, theta, p_d, p_d_dot, p_d)
    assert result.status == StepStatus.OK
    cfg = problem.kinematics.at(theta)
    u_p = controller.K_p * (p_d - cfg.p_WE) + p_d_dot
    np.testing.assert_allclose(result.theta_dot, np.linalg.pinv(cfg.Jv_WE) @ u_p, atol=1e-8)


def test_constrained_diffik_is_the_kinematic_command(problem, step):
    """Without active limits both are the least-norm solution of the stacked task."""
    theta, p_d, p_d_dot = step
    controller = ConstrainedDiffIkController(problem, 0.01)
    result = controller.compute(0.0, theta, p_d, p_d_dot, p_d)
    assert result.status == StepStatus.OK
    kinematic = KinematicController(problem, 0.01).command(theta, p_d, p_d_dot)
    np.testing.assert_allclose(result.theta_dot, kinematic, atol=1e-8)
    cfg = problem.kinematics.at(theta)
    constraint = problem.constraint
    np.testing.assert_allclose(
        constraint.jacobian(cfg) @ result.theta_dot[: cfg.k],
        -constraint.gain * constraint.residual(cfg),
        atol=1e-10,
    )


@pytest.mark.parametrize("cls", [DiffIkController, ConstrainedDiffIkController])
def test_no_solution_is_a_fallback_to_zero(problem, step, arm, cls):
    theta, p_d, p_d_dot = step
    theta = theta.copy()
    theta[0] = arm.q_upper[0] + 0.5  # re-entering needs 50 rad/s; the bound is 0.5
    result = cls(problem, 0.01).compute(0.0, theta, p_d, p_d_dot, p_d)
    assert result.status == StepStatus.FALLBACK
    assert result.solver_code == 1  # kNoSolutionFound
    np.testing.assert_array_equal(result.theta_dot, np.zeros(arm.n))


@pytest.mark.parametrize("kind", ["diffik", "diffik-constrained"])
def test_registry_builds_both(problem, kind):
    scenario = load_scenario(
        "case1", overrides={"controller.kind": kind, "controller.velocity_bound": 0.3}
    )
    controller = make_controller(problem, scenario.period, scenario.controller)
    expected = DiffIkController if kind == "diffik" else ConstrainedDiffIkController
    assert type(controller) is expected
    assert np.all(controller.speed_limit == 0.3)


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_short_horizon_plain_leaves_the_plane_constrained_holds_it(arm, case):
    plain = run(arm, "diffik", case, 4.0).summary
    held = run(arm, "diffik-constrained", case, 4.0).summary
    for s in (plain, held):
        assert s.solver_failures == 0
        assert s.tracking_error_max_axis_m < TRACKING
        assert s.joint_limit_violations == 0
    # Measured after 4 s: 1.2 mm (case I), 2.8 mm (case II).
    assert plain.constraint_violation_max > 5e-4
    assert held.constraint_violation_max < HELD


def test_unreachable_speed_bound_is_counted(arm):
    result = run(arm, "diffik-constrained", "case1", 0.5, velocity_bound=1e-4)
    s = result.summary
    assert s.solver_failures == len(result.status) == 50
    # The documented fallback: hold still.
    np.testing.assert_array_equal(result.theta_dot_d, 0.0)
    assert {f.solver_code for f in s.failed_steps} <= {1, 2}


@pytest.mark.long
def test_full_horizon_case1(arm):
    plain = run(arm, "diffik", "case1", 40.0).summary
    held = run(arm, "diffik-constrained", "case1", 40.0).summary
    for s in (plain, held):
        assert s.solver_failures == 0
        assert s.tracking_error_max_axis_m < TRACKING
    assert plain.constraint_violation_max > 1e-2  # measured 23.2 mm
    assert held.constraint_violation_max < HELD
