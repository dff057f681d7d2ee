"""The bound of one part of the branch and bound: sum_n T_n max_{S_n cap R_n} g.

:func:`evaluate_part` solves again only the knots where the parent's maximiser lies
outside the part's box (continuation along each stretch, random restarts at a
few); :class:`Finds` keeps the slice points found above a parent's maximum and
raises every part that holds them. The method: :mod:`.branch_bound`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from drake_constrained.horizon.task import HorizonTask
from drake_constrained.studies.bound import (
    REACHED_TOLERANCE,
    SliceSolver,
    follow_both_ways,
    follow_tracks,
    slice_values,
)
from drake_constrained.studies.branch_parts import Part, part_box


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
        follow_tracks(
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
            follow_tracks(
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


class Finds:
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
            stretch = next((a, b) for a, b in runs if a <= n <= b)
            follow_both_ways(
                slices, values, maximisers, n, best_value, best_q, stretch, refresh, on_track
            )
