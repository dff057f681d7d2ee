"""A bound that sees the journey: branch and bound over the feasible trajectories.

The per-knot bound of :mod:`.bound`, J <= sum_n T_n max_{S_n cap R_n} g, lets every
knot sit at the best configuration its reach box allows, with nothing paid for the
way between two of them: it can never go below the envelope sum_n T_n max over all
feasible trajectories of g(theta_n) (docs/optimal.md). This module partitions the
feasible trajectories instead, and bounds each part per knot.

A *part* is a set of box conditions theta(t_b) in [lo_b, hi_b] at branch knots b (the
start, theta_0 = q0, is one: the root part is the reach-limited bound). The speed
rows give |theta_n,i - theta_b,i| <= |n - b| T v_i for every feasible trajectory, so
one of the part's has, at every knot n,

    theta_n in R_n = cap_b [lo_b - |n - b| T v, hi_b + |n - b| T v]  cap the limits,

and the part's bound is sum_n T_n max_{S_n cap R_n} g (v, and the tube of S_n,
widened to the acceptance checks' tolerances as in :mod:`.bound`). Splitting a part
at a knot b on joint j at c into theta_j(t_b) <= c and theta_j(t_b) >= c covers it
(every trajectory of the part is in one child), so with the leaves P of the tree

    J <= max_{P} J_bound(P)

for every accepted trajectory, as far as every slice maximum is global (the same
premise as the root's). A child's box lies inside its parent's, so at every knot
where the parent's maximiser is in the child's box the child's maximum is the
parent's: only the other knots are solved (continuation from the neighbouring
knot's maximiser, the parent's maximiser clipped into the box, and seeded random
restarts at a few of them). A part whose box is empty at some knot (lo > hi: the
conditions cannot be joined within the speed bound) has no trajectory: it is
dropped, a proof, not an estimate.

Where to cut: the part's maximisers, knot after knot, are a trajectory that breaks
the speed bound exactly where the bound is loose (a jump from one family to
another). The cut is at the largest jump |theta*_n,j - theta*_n-1,j| / (T v_j) over
the joints that move anything, at c between the two values such that both children
exclude one side of the jump. The part with the largest bound is split until the
gap 1 - J / bound reaches ``target_gap`` or the budget (parts, time) is spent.

The parts, their boxes and their cuts: :mod:`.branch_parts`; the bound of one part:
:mod:`.part_bound`; the loop that splits them: here. No file I/O here.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import numpy as np

from drake_constrained.horizon.families import active_joints
from drake_constrained.horizon.task import HorizonTask, check_feasibility
from drake_constrained.studies.bound import UpperBound, relaxed_task
from drake_constrained.studies.branch_parts import (
    BranchedBound,
    Cut,
    Part,
    candidate_cuts,
    child_conditions,
    part_box,
)
from drake_constrained.studies.part_bound import Finds, evaluate_part


def _strong_split(
    task: HorizonTask, top: Part, cuts: list[Cut], finds: Finds, **options
) -> tuple[Cut, list[Part]]:
    """Strong branching: each candidate's children are bounded and the cut whose worse
    child is lowest is kept (the others' finds above ``top`` are kept in ``finds``)."""
    n = task.problem.arm.n
    best = None
    spent = 0
    for cut in cuts:
        children = []
        for side in ("<=", ">="):
            child = evaluate_part(
                task, top, child_conditions(top.conditions, cut, side, n), **options
            )
            child.cuts = top.cuts + [cut.text(task.period, side)]
            children.append(child)
            spent += child.solves
            if not child.empty:
                finds.add(child, top)
        worst = max(c.objective for c in children)
        if best is None or worst < best[0]:
            best = (worst, cut, children)
    _, cut, children = best
    # The solves of the candidates not kept count too (in the kept children's total).
    children[0].solves += spent - sum(c.solves for c in children)
    return cut, children


def branch_and_bound(
    task: HorizonTask,
    root: UpperBound,
    J: float,
    *,
    floors: Sequence[np.ndarray] = (),
    target_gap: float = 0.01,
    max_parts: int = 48,
    time_limit: float | None = 600.0,
    restarts: int = 4,
    samples: int = 2,
    strong: int = 3,
    seed: int = 0,
    solver: str = "snopt",
    progress: Callable[[dict], None] | None = None,
) -> BranchedBound:
    """The branched bound of ``task`` from the per-knot bound ``root`` (module
    docstring), split until 1 - J / bound <= ``target_gap``, ``max_parts`` leaves or
    ``time_limit`` [s]. ``J`` is the best trajectory's (only for the stop);
    ``floors`` feasible trajectories (their points are candidates, never needed for
    validity)."""
    started = time.perf_counter()
    relaxed = relaxed_task(task)
    floors = [
        np.asarray(f, dtype=float)
        for f in floors
        if check_feasibility(relaxed, np.asarray(f, dtype=float)).ok
    ]
    q0 = task.q0.astype(float)
    first = Part(
        {0: (q0.copy(), q0.copy())},
        root.per_knot.copy(),
        root.maximisers.copy(),
        float(task.knot_weights() @ root.per_knot),
    )
    first.box = part_box(task, first.conditions)
    leaves = [first]
    finds = Finds(first)
    active = active_joints(task, root.maximisers[:: max(1, task.N // 40)])
    rng = np.random.default_rng(seed)
    splits = empty = solves = 0
    history = [(0, first.objective)]
    stop = "target"
    while True:
        top = max(leaves, key=lambda p: p.objective)
        if 1.0 - J / top.objective <= target_gap:
            stop = "target"
            break
        if len(leaves) >= max_parts:
            stop = "parts"
            break
        if time_limit is not None and time.perf_counter() - started > time_limit:
            stop = "time"
            break
        cuts = candidate_cuts(task, top, active, count=strong)
        if not cuts:
            # Its maximisers are a trajectory within the speed bound: this part's
            # bound is as low as per-knot bounding gets.
            top.tight = True
            stop = "tight"
            break
        cut, children = _strong_split(
            task,
            top,
            cuts,
            finds,
            floors=floors,
            restarts=restarts,
            samples=samples,
            rng=rng,
            solver=solver,
        )
        solves += sum(c.solves for c in children)
        leaves = [p for p in leaves if p is not top]
        splits += 1
        for child in children:
            if child.empty:
                empty += 1
            else:
                leaves.append(child)
        if finds.by_knot:
            for leaf in leaves:
                finds.apply(task, leaf)
        if not leaves:
            # Every part empty would mean no feasible trajectory: impossible with a
            # feasible J; keep the split part rather than claim it.
            leaves.append(top)
            stop = "empty"
            break
        value = max(p.objective for p in leaves)
        history.append((splits, value))
        if progress is not None:
            progress(
                {
                    "bound": "branch",
                    "split": splits,
                    "cut": cut.text(task.period, "|"),
                    "jump": cut.jump,
                    "leaves": len(leaves),
                    "objective": value,
                    "gap": 1.0 - J / value,
                    "wall_time_s": time.perf_counter() - started,
                }
            )
    return BranchedBound(
        objective=max(p.objective for p in leaves),
        root_objective=history[0][1],
        leaves=leaves,
        splits=splits,
        empty_parts=empty,
        solves=solves,
        wall_time_s=time.perf_counter() - started,
        stop=stop,
        history=history,
        target_gap=target_gap,
        finds=sum(len(v) for v in finds.by_knot.values()),
        finds_excess=finds.excess(task),
    )


def with_branches(bound: UpperBound, branched: BranchedBound) -> UpperBound:
    """``bound`` with the branched value as its objective (the per-knot one kept in
    ``branched.root_objective``): what the outputs report as ``upper_bound``."""
    return dataclasses.replace(bound, objective=branched.objective, branched=branched)
