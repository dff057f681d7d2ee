"""The remote-centre-of-motion kind: the instrument's line passes through the port."""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.problem import ControlProblem
from drake_constrained.scenario import check_scenario, load_scenario
from drake_constrained.simulation import simulate


def port_distance_and_slide(scenario, theta):
    """Distance [m] from P = C(q0) to the shaft's line (through C along F_c's z), and
    the slide of C along the q0 axis [m], computed here from the poses alone."""
    arm = check_scenario(scenario)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    cfg0 = problem.kinematics.at(problem.q0)
    P, axis0 = cfg0.p_WC.copy(), cfg0.R_WC[:, 2].copy()
    distance, slide = [], []
    for q in theta:
        cfg = problem.kinematics.at(q)
        a, r = cfg.R_WC[:, 2], P - cfg.p_WC
        distance.append(np.linalg.norm(r - (a @ r) * a))
        slide.append(axis0 @ (cfg.p_WC - P))
    return np.array(distance), np.array(slide)


@pytest.mark.parametrize("controller", ["kinematic", "sqp", "qp"])
def test_rcm_keeps_the_shaft_through_the_port_while_it_slides(controller):
    scenario = load_scenario("panda_surgery_rcm", {"controller.kind": controller, "duration": 6.0})
    result = simulate(scenario=scenario)
    distance, slide = port_distance_and_slide(scenario, result.theta)
    assert np.ptp(slide) > 1e-3  # the insertion depth really changes (mm)
    # The residual f is that distance (two components across the shaft).
    np.testing.assert_allclose(np.linalg.norm(result.f, axis=1), distance, atol=1e-12)
    assert distance.max() < (5e-6 if controller == "qp" else 1e-6)
    assert result.summary.solver_failures == 0
    assert result.summary.tracking_error_max_axis_m < scenario.controller.delta + 2e-5


def test_the_point_kind_is_not_a_remote_centre_of_motion():
    """Holding a material point on a line lets the shaft miss the port by slide x tilt."""
    scenario = load_scenario("panda_surgery", {"duration": 6.0})
    result = simulate(scenario=scenario)
    assert result.summary.constraint_violation_max < 1e-6  # what the point kind holds
    distance, _ = port_distance_and_slide(scenario, result.theta)
    assert distance.max() > 2e-5
