"""theta(0) is a zero of w_k: the branch an optimiser leaves it by is a setting,
reported, and it matters (formulation.md, "Known properties")."""

from __future__ import annotations

import pytest

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate


@pytest.fixture(scope="module")
def branches(arm):
    runs = {}
    for branch in (1, -1):
        scenario = load_scenario(
            "case1",
            {
                "controller.kind": "sqp",
                "controller.alpha": 1.0,
                "controller.kink_branch": branch,
                "duration": 3.0,
            },
        )
        runs[branch] = simulate(scenario=scenario, arm=arm).summary
    return runs


def test_the_branch_is_reported_and_sets_which_way_theta3_leaves_pi_over_2(branches):
    up, down = branches[1], branches[-1]
    assert up.kink_branch == 1 and down.kink_branch == -1
    # theta3 goes towards 3 pi / 4 on branch +1 and towards pi / 4 on branch -1.
    assert up.theta_change_first_second[2] > 0.3
    assert down.theta_change_first_second[2] < -0.3


def test_both_branches_reach_the_same_w_k_peak_but_not_the_same_w_r(branches):
    up, down = branches[1], branches[-1]
    # w_k depends on theta3 alone and is symmetric about pi / 2 ...
    assert up.W_k == pytest.approx(down.W_k, rel=1e-3)
    # ... the rest of the arm is not: the choice changes W_r noticeably.
    assert abs(up.W_r - down.W_r) > 0.01 * up.W_r
    for run in (up, down):
        assert run.solver_failures == 0
