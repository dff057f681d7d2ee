"""The branched bound (studies/branch_bound.py): a partition of the feasible trajectories.

On case I, alpha = 0.5, over 3 s the per-knot bound is loose (its maximisers jump to
another configuration family at ~2.5 s: ~0.1 % above the SQP run) while the SQP run
is horizon-optimal to ~1e-6 there (docs/optimal.md): the planted case where branching
must close the gap. The trajectories it is checked against are made independently:
the SQP run, the horizon optimum from it (IPOPT), and feasible trajectories towards
random configurations.
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.horizon import families, starts
from drake_constrained.horizon.optimiser import optimise
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies import bound, branch_bound, branch_parts, part_bound


def _random_feasible(task, reference, seed: int) -> np.ndarray:
    arm = task.problem.arm
    rng = np.random.default_rng(seed)
    target = arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower)
    family = families.Family("random", np.array([1]), target[None, :], np.array([np.nan]), 0.0, [])
    return starts.reconfiguring_start(task, reference, family, starts.Plan(0.0, task.period))


@pytest.fixture(scope="module")
def planted():
    scenario = load_scenario(
        "case1", {"controller.kind": "sqp", "controller.alpha": 0.5, "duration": 3.0}
    )
    task = HorizonTask.from_scenario(scenario)
    sqp = simulate(scenario=scenario).theta
    # 6 x 6 restarts find a family the speed bound cannot join (it raises the root).
    root = bound.upper_bound(task, [sqp], samples=6, restarts=6)
    J = objective(task, sqp)
    branched = branch_bound.branch_and_bound(
        task, root, J, floors=[sqp], target_gap=0.0, max_parts=8, time_limit=300
    )
    return task, sqp, root, branched


def test_branching_tightens_a_loose_per_knot_bound(planted):
    task, sqp, root, branched = planted
    J = objective(task, sqp)
    assert root.gap(J) > 5e-4  # the premise: the per-knot bound is loose here
    assert branched.splits >= 1
    assert branched.gap(J) < 0.1 * root.gap(J)
    # It only goes down (no restart found more than a parent's maximum here).
    assert branched.finds == 0
    assert branched.objective <= root.objective
    values = [v for _, v in branched.history]
    assert all(b <= a for a, b in zip(values, values[1:], strict=False))


def test_branched_bound_is_above_every_feasible_trajectory(planted):
    task, sqp, _, branched = planted
    optimum = optimise(task, sqp, window=150)
    trajectories = [sqp, optimum.theta] + [_random_feasible(task, sqp, s) for s in (1, 2)]
    checked = 0
    for theta in trajectories:
        if not check_feasibility(task, theta).ok:
            continue
        checked += 1
        J = objective(task, theta)
        assert J <= branched.objective
        # The parts cover it: some leaf's boxes hold it at every knot, and that leaf's
        # own bound is above its J, knot by knot.
        holders = [p for p in branched.leaves if np.all((theta >= p.box[0]) & (theta <= p.box[1]))]
        assert holders, "a feasible trajectory in no part"
        g = bound.slice_values(task, theta)
        assert any(
            J <= p.objective and np.all(g[1:] <= p.per_knot[1:] * (1 + 1e-7) + 1e-12)
            for p in holders
        )
    assert checked >= 3
    assert optimum.objective > objective(task, sqp)  # a real competitor


def test_part_box_by_hand():
    scenario = load_scenario("case1", {"controller.kind": "sqp", "duration": 0.1})
    task = HorizonTask.from_scenario(scenario)
    arm, q0, T = task.problem.arm, task.q0, task.period
    v = task.speed * (1 + 1e-6)
    b, lo, hi = 6, q0 + 0.01, q0 + 0.2
    lower, upper = branch_parts.part_box(task, {0: (q0, q0), b: (lo, hi)})
    for n in (0, 3, 6, 10):
        for i in range(arm.n):
            want_lo = max(arm.q_lower[i], q0[i] - n * T * v[i], lo[i] - abs(n - b) * T * v[i])
            want_hi = min(arm.q_upper[i], q0[i] + n * T * v[i], hi[i] + abs(n - b) * T * v[i])
            assert lower[n, i] == pytest.approx(want_lo, abs=1e-15)
            assert upper[n, i] == pytest.approx(want_hi, abs=1e-15)
    # theta(t_6) >= q0 + 0.01 is within reach (0.06 s at 0.5 rad/s: 0.03 rad), q0 + 0.05
    # is not: that box is empty at knot 6.
    assert not np.any(lower > upper)
    lower, upper = branch_parts.part_box(task, {0: (q0, q0), b: (q0 + 0.05, hi)})
    assert np.all(lower[b] > upper[b])
    # The root part's box is the reach box of studies/bound.py, bit for bit.
    lower0, upper0 = branch_parts.part_box(task, {0: (q0, q0)})
    for n in (0, 1, 5, task.N):
        box = bound.reach_box(bound.relaxed_task(task), n)
        assert np.array_equal(lower0[n], box[0]) and np.array_equal(upper0[n], box[1])


def test_an_unjoinable_part_is_empty(planted):
    task, _, root, _ = planted
    q0 = task.q0
    first = branch_parts.Part(
        {0: (q0, q0)},
        root.per_knot.copy(),
        root.maximisers.copy(),
        float(task.knot_weights() @ root.per_knot),
    )
    # theta_1 1 rad above q0 after 0.5 s is out of reach at 0.5 rad/s.
    lo = np.full_like(q0, -np.inf)
    lo[0] = q0[0] + 1.0
    part = part_bound.evaluate_part(
        task, first, {0: (q0, q0), 50: (lo, np.full_like(q0, np.inf))}, rng=np.random.default_rng(0)
    )
    assert part.empty and part.objective == -np.inf
    # and one within reach is not, and lies below its parent.
    lo[0] = q0[0] + 0.1
    part = part_bound.evaluate_part(
        task, first, {0: (q0, q0), 50: (lo, np.full_like(q0, np.inf))}, rng=np.random.default_rng(0)
    )
    assert not part.empty and part.resolved > 0
    assert part.objective <= first.objective
