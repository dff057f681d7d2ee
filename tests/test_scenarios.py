"""Every scenario in sims/ loads, passes every check, and means what it says."""

from __future__ import annotations

import pytest

from drake_constrained.scenario import SIMS_DIR, check_scenario, load_scenario

FILES = sorted(SIMS_DIR.glob("*.yaml"))


def test_there_are_scenarios():
    assert {"case1.yaml", "case2.yaml"} <= {f.name for f in FILES}


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_every_scenario_file_loads_and_checks(path):
    scenario = load_scenario(path)
    arm = check_scenario(scenario)
    assert len(scenario.q0) == arm.n
    assert scenario.steps >= 1


def test_paper_cases_hold_the_paper_values():
    case1, case2 = load_scenario("case1"), load_scenario("case2")
    for s in (case1, case2):
        assert s.period == 0.01 and s.duration == 40.0
        assert s.controller.delta == 0.001 and s.controller.velocity_bound == 0.5
        assert s.controller.K_p == (2.5, 3.0, 3.75)
        assert s.constraint.kind.value == "plane"
        assert s.robot.constraint_joint == 4
        assert s.robot.constraint_offset == (0.05, 0.0, 0.0)
    assert case1.trajectory.shape == "smooth" and case2.trajectory.shape == "triangle"
