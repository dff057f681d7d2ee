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

No file I/O here.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from drake_constrained.horizon.families import active_joints
from drake_constrained.horizon.task import HorizonTask, check_feasibility
from drake_constrained.studies.bound import (
    REACHED_TOLERANCE,
    SliceSolver,
    UpperBound,
    _tracks,
    relaxed_task,
    slice_values,
)

#: A speed step counts as a jump above this many T v (the relaxed speeds' own slack).
JUMP_TOLERANCE = 1e-6


@dataclass(eq=False)
class Part:
    """One part of the partition: its conditions, its per-knot bound and evidence.

    Attributes:
        conditions: knot -> (lower, upper) (n,) [rad]: theta(t_knot) in the box.
        per_knot: (N + 1,) slice maxima within the part's boxes.
        maximisers: (N + 1, n) [rad].
        objective: the part's bound sum_n T_n per_knot (-inf: empty).
        cuts: the conditions added from the root, as text.
        resolved: knots whose maximum was solved again (the parent's maximiser lay
            outside this part's box there); solves: slice programs of this part.
        restarts, restarts_converged, restarts_above: the random restarts at its
            sampled re-solved knots, those converged, those above the track (the
            bound was raised from them).
        fallback: re-solved knots where no solve succeeded (the parent's maximum is
            kept there: still an upper bound).
        exceeded: knots where this part found more than its parent's maximum (the
            parent's was not global there; kept, so the bound stays an upper one).
        empty: the boxes cannot be joined within the speed bound (no trajectory).
    """

    conditions: dict[int, tuple[np.ndarray, np.ndarray]]
    per_knot: np.ndarray
    maximisers: np.ndarray
    objective: float
    cuts: list[str] = field(default_factory=list)
    resolved: int = 0
    solves: int = 0
    restarts: int = 0
    restarts_converged: int = 0
    restarts_above: int = 0
    fallback: int = 0
    exceeded: int = 0
    empty: bool = False
    tight: bool = False  # its maximisers obey the speed bound: nothing left to cut
    # (N + 1,) bool: the maximiser lies in the part's box (False at fallback knots,
    # whose value is the parent's); None: everywhere.
    inbox: np.ndarray | None = None
    box: tuple[np.ndarray, np.ndarray] | None = None  # part_box of its conditions
    raised: int = 0  # knots raised by another part's find (see _Finds)

    def as_dict(self) -> dict:
        return {
            "objective": self.objective,
            "cuts": list(self.cuts),
            "resolved_knots": self.resolved,
            "solves": self.solves,
            "restarts": self.restarts,
            "restarts_converged": self.restarts_converged,
            "restarts_above_track": self.restarts_above,
            "fallback_knots": self.fallback,
            "exceeded_parent_knots": self.exceeded,
            "raised_knots": self.raised,
            "empty": self.empty,
            "tight": self.tight,
        }


@dataclass
class Cut:
    """theta_joint(t_knot) <= value or >= value [rad]."""

    knot: int
    joint: int
    value: float
    jump: float  # the largest step of the part's maximisers, in T v of that joint

    def text(self, period: float, side: str) -> str:
        return f"theta{self.joint + 1}({self.knot * period:.2f} s) {side} {self.value:.4f} rad"


@dataclass
class BranchedBound:
    """max over the leaves' bounds, and how it was reached.

    Attributes:
        objective: the branched bound (max over the leaves).
        root_objective: the unbranched (reach-limited) bound it started from.
        leaves: the parts of the final partition (empty ones dropped, counted in
            ``empty_parts``).
        splits: parts split; solves; wall_time_s; stop: why it stopped
            (``target``, ``parts``, ``time``, ``tight``).
        history: (splits, bound) after each split.
    """

    objective: float
    root_objective: float
    leaves: list[Part]
    splits: int
    empty_parts: int
    solves: int
    wall_time_s: float
    stop: str
    history: list[tuple[int, float]]
    target_gap: float
    finds: int = 0  # slice points found above a parent's maximum (the root's not global)
    finds_excess: tuple[float, float] = (0.0, 0.0)  # _Finds.excess

    def gap(self, J: float) -> float:
        return 1.0 - J / self.objective if self.objective else math.nan

    def summary(self, top: int = 48) -> dict:
        """The keys under ``bound`` → ``branched`` in summary.json."""
        leaves = sorted(self.leaves, key=lambda p: -p.objective)
        return {
            "definition": "max over the parts of a partition of the feasible trajectories "
            "(box conditions on theta at branch times) of each part's "
            "per-knot bound within the boxes the speed bound spreads",
            "objective": self.objective,
            "root_objective": self.root_objective,
            "splits": self.splits,
            "leaves": len(self.leaves),
            "empty_parts": self.empty_parts,
            "solves": self.solves,
            "wall_time_s": self.wall_time_s,
            "stop": self.stop,
            "target_gap": self.target_gap,
            "restarts": sum(p.restarts for p in self.leaves),
            "restarts_converged": sum(p.restarts_converged for p in self.leaves),
            "restarts_above_track": sum(p.restarts_above for p in self.leaves),
            "fallback_knots": sum(p.fallback for p in self.leaves),
            "exceeded_parent_knots": sum(p.exceeded for p in self.leaves),
            "finds_above_parent": self.finds,
            "finds_above_root_objective": self.finds_excess[0],
            "finds_above_root_relative_max": self.finds_excess[1],
            "raised_knots": sum(p.raised for p in self.leaves),
            "history": [[s, v] for s, v in self.history],
            "top_parts": [p.as_dict() for p in leaves[:top]],
        }


def part_box(
    task: HorizonTask, conditions: dict[int, tuple[np.ndarray, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper), each (N + 1, n) [rad]: R_n of the part (module docstring) with
    the relaxed speeds, cut by the joint limits. The root's ({0: (q0, q0)}) is
    :func:`~drake_constrained.studies.bound.reach_box` at every knot."""
    relaxed = relaxed_task(task)
    arm = task.problem.arm
    knots = np.arange(task.N + 1)
    lower = np.repeat(arm.q_lower[None, :], task.N + 1, axis=0)
    upper = np.repeat(arm.q_upper[None, :], task.N + 1, axis=0)
    for b, (lo, hi) in conditions.items():
        # The same product order as reach_box (knot * T * v), so the root agrees bit for bit.
        spread = (np.abs(knots - b) * task.period)[:, None] * relaxed.speed[None, :]
        lower = np.maximum(lower, np.asarray(lo)[None, :] - spread)
        upper = np.minimum(upper, np.asarray(hi)[None, :] + spread)
    return lower, upper


def _runs(knots: np.ndarray) -> list[tuple[int, int]]:
    """Consecutive stretches (first, last) of sorted ``knots``."""
    if not len(knots):
        return []
    breaks = np.flatnonzero(np.diff(knots) > 1)
    starts = np.concatenate([[knots[0]], knots[breaks + 1]])
    ends = np.concatenate([knots[breaks], [knots[-1]]])
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def evaluate_part(
    task: HorizonTask,
    parent: Part,
    conditions: dict[int, tuple[np.ndarray, np.ndarray]],
    *,
    floors: Sequence[np.ndarray] = (),
    restarts: int = 4,
    samples: int = 2,
    refresh: int = 10,
    rescue: int = 3,
    rng: np.random.Generator,
    solver: str = "snopt",
) -> Part:
    """The per-knot bound of the part ``conditions`` (a subset of ``parent``'s):
    the parent's maximum wherever its maximiser is in the part's box, solved again
    elsewhere. ``floors`` are feasible trajectories (relaxed task): a point of one
    inside the box is a candidate of its knot."""
    N = task.N
    lower, upper = part_box(task, conditions)
    if np.any(lower > upper):
        return Part(
            conditions, parent.per_knot.copy(), parent.maximisers.copy(), -math.inf, empty=True
        )
    inside = np.all((parent.maximisers >= lower) & (parent.maximisers <= upper), axis=1)
    inside[0] = True
    values = parent.per_knot.copy()
    maximisers = parent.maximisers.copy()
    # Where the parent itself kept its own parent's value (every solve failed there),
    # a smaller box will not do better: the child keeps that value without a solve.
    inherited = ~inside & (
        ~parent.inbox if parent.inbox is not None else np.zeros(N + 1, dtype=bool)
    )
    todo = np.flatnonzero(~inside & ~inherited)
    values[todo] = -math.inf
    for theta in floors:
        own = slice_values(task, theta)
        fits = np.all((theta >= lower) & (theta <= upper), axis=1)
        better = fits & ~inside & (own > values)
        values[better], maximisers[better] = own[better], theta[better]
    slices = SliceSolver(task, solver=solver, boxes=(lower, upper))
    guide = np.clip(parent.maximisers, lower, upper)
    on_track = np.zeros(N + 1, dtype=bool)
    runs = _runs(todo)
    for a, b in runs:
        _tracks(
            slices,
            values,
            maximisers,
            range(a, b + 1),
            [np.clip(maximisers[a - 1], lower[a], upper[a])],
            [guide],
            refresh,
            on_track,
        )
        if b < N:
            _tracks(
                slices,
                values,
                maximisers,
                range(b, a - 1, -1),
                [np.clip(maximisers[b + 1], lower[b], upper[b])],
                [None],
                refresh,
                on_track,
                stop_on_known=True,
            )
    # Knots every start failed at (a box the clipped starts land badly in): from the
    # previous knot's maximiser again, then a few random points of the box.
    for n in np.flatnonzero(~np.isfinite(values)):
        starts = (
            [np.clip(maximisers[n - 1], lower[n], upper[n])] if np.isfinite(values[n - 1]) else []
        )
        starts += [
            lower[n] + rng.random(len(lower[n])) * (upper[n] - lower[n]) for _ in range(rescue)
        ]
        for q in starts:
            hit = slices.solve(n, q)
            if hit is not None:
                values[n], maximisers[n] = hit
                break
    part = Part(
        conditions, values, maximisers, -math.inf, resolved=len(todo), fallback=int(inherited.sum())
    )
    _restart(
        slices,
        part,
        parent,
        todo,
        runs,
        on_track,
        restarts=restarts,
        samples=samples,
        refresh=refresh,
        rng=rng,
    )
    lost = ~np.isfinite(values)
    part.fallback += int(lost.sum())
    values[lost] = parent.per_knot[lost]
    part.inbox = np.all((maximisers >= lower) & (maximisers <= upper), axis=1)
    part.inbox[0] = True
    part.exceeded = int(np.sum(values > parent.per_knot + 1e-9 * np.abs(parent.per_knot)))
    part.solves = slices.solves
    part.box = (lower, upper)
    part.objective = float(task.knot_weights() @ values)
    return part


class _Finds:
    """Slice points above a parent's maximum (its maximum was not global there).

    Such a point lies in every part whose box holds it at that knot, and each of those
    parts' maximum there is at least its g: every leaf is raised by it, and so is every
    later part, or the max over the leaves could miss what one part found."""

    def __init__(self, root: Part):
        self.by_knot: dict[int, list[tuple[float, np.ndarray]]] = {}
        self.root = root.per_knot.copy()

    def excess(self, task: HorizonTask) -> tuple[float, float]:
        """(sum_k T_k (best find - root's maximum), the largest relative excess): how
        much the root's per-knot bound was below slice points found later."""
        weights = task.knot_weights()
        total = largest = 0.0
        for k, points in self.by_knot.items():
            above = max(v for v, _ in points) - self.root[k]
            if above > 0:
                total += weights[k] * above
                largest = max(largest, above / abs(self.root[k]) if self.root[k] else 0.0)
        return total, largest

    def add(self, child: Part, parent: Part) -> bool:
        more = np.flatnonzero(child.per_knot > parent.per_knot + 1e-9 * np.abs(parent.per_knot))
        for k in more:
            self.by_knot.setdefault(int(k), []).append(
                (float(child.per_knot[k]), child.maximisers[k].copy())
            )
        return bool(len(more))

    def apply(self, task: HorizonTask, part: Part) -> None:
        lower, upper = part.box
        for k, points in self.by_knot.items():
            for value, q in points:
                if value > part.per_knot[k] and np.all(q >= lower[k]) and np.all(q <= upper[k]):
                    part.per_knot[k], part.maximisers[k] = value, q
                    part.raised += 1
        part.objective = float(task.knot_weights() @ part.per_knot)


def _restart(
    slices: SliceSolver,
    part: Part,
    parent: Part,
    todo: np.ndarray,
    runs: list[tuple[int, int]],
    on_track: np.ndarray,
    *,
    restarts: int,
    samples: int,
    refresh: int,
    rng: np.random.Generator,
) -> None:
    """Seeded restarts where the part lost most against its parent (and at
    ``samples`` - 1 more re-solved knots): a basin the continuation missed would make
    the part's bound too low; one found is followed through its stretch of knots."""
    if not len(todo) or samples <= 0:
        return
    values, maximisers = part.per_knot, part.maximisers
    loss = np.where(np.isfinite(values[todo]), parent.per_knot[todo] - values[todo], math.inf)
    picks = [int(todo[int(np.argmax(loss))])]
    if samples > 1:
        picks += [
            int(todo[i])
            for i in np.linspace(0, len(todo) - 1, samples + 1).round().astype(int)[1:-1]
        ]
    for n in dict.fromkeys(picks):
        lower, upper = slices.box(n)
        found = [
            hit
            for hit in (
                slices.solve(n, lower + rng.random(len(lower)) * (upper - lower))
                for _ in range(restarts)
            )
            if hit is not None
        ]
        part.restarts += restarts
        part.restarts_converged += len(found)
        if not found:
            continue
        best_value, best_q = max(found, key=lambda h: h[0])
        if best_value > values[n] + REACHED_TOLERANCE * abs(values[n]):
            part.restarts_above += 1
            values[n], maximisers[n] = best_value, best_q
            on_track[n] = True
            first, last = next((a, b) for a, b in runs if a <= n <= b)
            for knots in (range(n + 1, last + 1), range(n - 1, first - 1, -1)):
                _tracks(
                    slices,
                    values,
                    maximisers,
                    knots,
                    [best_q],
                    [None],
                    refresh,
                    on_track,
                    stop_on_known=True,
                )


def candidate_cuts(
    task: HorizonTask, part: Part, active: np.ndarray, count: int = 3, spacing_s: float = 0.25
) -> list[Cut]:
    """Up to ``count`` cuts at the part's largest jumps (module docstring), at knots at
    least ``spacing_s`` apart or on different joints; none when its maximisers obey
    the speed bound on every joint that moves anything (the part is tight)."""
    step = task.period * relaxed_task(task).speed
    jumps = np.abs(np.diff(part.maximisers, axis=0)) / step[None, :]
    jumps[:, ~active] = 0.0
    if part.inbox is not None:
        # A fallback knot keeps its parent's maximiser (outside this part's box): a cut
        # there would repeat a condition the part already has.
        jumps[~(part.inbox[:-1] & part.inbox[1:])] = 0.0
    spacing = max(1, int(round(spacing_s / task.period)))
    cuts: list[Cut] = []
    for flat in np.argsort(jumps, axis=None)[::-1]:
        i, j = np.unravel_index(int(flat), jumps.shape)
        if jumps[i, j] <= 1.0 + JUMP_TOLERANCE or len(cuts) >= count:
            break
        n = int(i) + 1
        if any(c.joint == j and abs(c.knot - n) < spacing for c in cuts):
            continue
        before, after = part.maximisers[n - 1, j], part.maximisers[n, j]
        # c between them so that theta_j(t_n) <= c excludes one side and >= c (hence
        # theta_j(t_n-1) >= c - T v_j) the other.
        c = 0.5 * (before + after + (step[j] if after > before else -step[j]))
        cuts.append(Cut(knot=n, joint=int(j), value=float(c), jump=float(jumps[i, j])))
    return cuts


def _child_conditions(conditions, cut: Cut, side: str, n: int):
    out = {k: (lo.copy(), hi.copy()) for k, (lo, hi) in conditions.items()}
    lo, hi = out.get(cut.knot, (np.full(n, -math.inf), np.full(n, math.inf)))
    lo, hi = lo.copy(), hi.copy()
    if side == "<=":
        hi[cut.joint] = min(hi[cut.joint], cut.value)
    else:
        lo[cut.joint] = max(lo[cut.joint], cut.value)
    out[cut.knot] = (lo, hi)
    return out


def _strong_split(
    task: HorizonTask, top: Part, cuts: list[Cut], finds: _Finds, **options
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
                task, top, _child_conditions(top.conditions, cut, side, n), **options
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
    finds = _Finds(first)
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
