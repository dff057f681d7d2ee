"""The upper bound (studies/bound.py): above the J of every feasible trajectory.

The trajectories are made independently of the bound: the per-step SQP run, the
horizon optimum from it, and feasible trajectories towards random configurations
(each step the nearest feasible point: horizon/starts.reconfiguring_start), each
checked feasible on the full grid before it is compared.
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.horizon import families, starts
from drake_constrained.horizon.optimiser import optimise
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies import bound


def _task(case: str, alpha: float, duration: float):
    scenario = load_scenario(
        case, {"controller.kind": "sqp", "controller.alpha": alpha, "duration": duration}
    )
    return HorizonTask.from_scenario(scenario), simulate(scenario=scenario).theta


def _random_feasible(task, reference, seed: int) -> np.ndarray:
    """A feasible trajectory heading for a random configuration in the limits."""
    arm = task.problem.arm
    rng = np.random.default_rng(seed)
    target = arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower)
    family = families.Family("random", np.array([1]), target[None, :], np.array([np.nan]), 0.0, [])
    return starts.reconfiguring_start(task, reference, family, starts.Plan(0.0, task.period))


@pytest.fixture(scope="module")
def short():
    task, sqp = _task("case1", 0.5, 0.3)
    found = bound.upper_bound(task, [sqp], samples=4, restarts=4, decoupled=True)
    return task, sqp, found


def test_bound_is_above_every_feasible_trajectory(short):
    task, sqp, found = short
    optimum = optimise(task, sqp)
    trajectories = [sqp, optimum.theta] + [_random_feasible(task, sqp, s) for s in (1, 2, 3)]
    checked = 0
    for theta in trajectories:
        if not check_feasibility(task, theta).ok:
            continue
        checked += 1
        J = objective(task, theta)
        assert J <= found.objective
        # and knot by knot: every slice maximum is above the trajectory's value.
        g = bound.slice_values(task, theta)
        assert np.all(g[1:] <= found.per_knot[1:] * (1 + 1e-7) + 1e-12)
    assert checked >= 4
    # The random trajectories are real competitors, not the bound's own guides.
    assert found.gap(objective(task, trajectories[2])) > 1e-4


def test_the_reach_box_tightens_the_plain_decoupled_bound(short):
    task, sqp, found = short
    assert found.decoupled is not None
    assert found.objective <= found.decoupled * (1 + 1e-12)
    # Over 0.3 s no joint can move more than 0.15 rad: the better family (~1 rad
    # away at t = 1 s, docs/optimal.md) is out of reach, so the bound drops.
    assert found.objective < found.decoupled * (1 - 1e-3)
    # Every maximiser lies in its reach box and its slice.
    for n in range(1, task.N + 1):
        lower, upper = bound.reach_box(bound.relaxed_task(task), n)
        q = found.maximisers[n]
        assert np.all(q >= lower - 1e-9) and np.all(q <= upper + 1e-9)
        radius = n * task.period * task.speed * (1 + 1e-6)
        assert np.all(np.abs(q - task.q0) <= radius + 1e-9)


def test_bound_evidence_counts_restarts(short):
    _, _, found = short
    s = found.summary()
    assert s["sampled_knots"] == len(found.evidence) > 0
    assert s["restarts_per_knot"] == 4
    for e in found.evidence:
        assert 0 <= e.reached <= e.converged <= e.restarts
        assert e.spread >= 0
    assert s["restarts_converged"] > 0


def test_bound_of_a_body_constraint_is_refused():
    scenario = load_scenario(
        "case1", {"controller.kind": "sqp", "duration": 0.05, "constraint.kind": "body"}
    )
    task = HorizonTask.from_scenario(scenario)
    with pytest.raises(Exception, match="holonomic"):
        bound.SliceSolver(task)
