"""The branch and bound's parts: their box conditions, their boxes, the cuts that split them.

A part (:class:`Part`) is a set of box conditions theta(t_b) in [lo_b, hi_b] at
branch knots b; :func:`part_box` spreads them by the speed bound into a box R_n at
every knot; :func:`candidate_cuts` proposes where to split one (at the largest
jumps of its maximisers); :class:`BranchedBound` is the partition's outcome. The
method: :mod:`.branch_bound`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drake_constrained.horizon.task import HorizonTask
from drake_constrained.studies.bound import relaxed_task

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
    raised: int = 0  # knots raised by another part's find (see Finds)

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
    finds_excess: tuple[float, float] = (0.0, 0.0)  # Finds.excess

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


def child_conditions(conditions, cut: Cut, side: str, n: int):
    out = {k: (lo.copy(), hi.copy()) for k, (lo, hi) in conditions.items()}
    lo, hi = out.get(cut.knot, (np.full(n, -math.inf), np.full(n, math.inf)))
    lo, hi = lo.copy(), hi.copy()
    if side == "<=":
        hi[cut.joint] = min(hi[cut.joint], cut.value)
    else:
        lo[cut.joint] = max(lo[cut.joint], cut.value)
    out[cut.knot] = (lo, hi)
    return out
