"""Configuration families of a horizon task: the global search's parts, and the
reconfiguring controller's search at initialisation.

A per-step method stays in the configuration family it starts in; the horizon
optimum can leave it (docs/optimal.md). This module finds the families of a task
(each family's best configurations along the task):

- :func:`find_families`: local maxima of g = a_k w_k + a_r w_r over the slices
  (tube, constraint, limits; no speed bound) of a few sample knots along the task,
  from seeded random starts in the limits and from the reference run; each
  maximum is followed by continuation over a coarse grid of knots (its *ridge*:
  the family's best configuration at every time), and maxima whose ridges
  coincide (median joint distance below ``distance`` rad over the grid) are one
  family. The reference's own family (the SQP's) is always kept, ``sqp``.
  ``cheap=True`` (a controller's initialisation, issue 22) samples two knots, solves
  all their restarts first and follows only the best few new maxima, over a 1 s
  grid instead of 0.25 s, with a looser SNOPT table: the follows were nearly all of
  the time, and the ridges are smooth enough that the ridge objectives move by
  < 1e-3 relative (benchmarks/family_search.py, docs/optimal.md).
The starts into a family: :mod:`~drake_constrained.horizon.starts`.

No file I/O here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.program import WindowProgram
from drake_constrained.horizon.task import HorizonTask, check_feasibility, index_values, restrict
from drake_constrained.solvers import CHEAP_SLICE_SNOPT_OPTIONS

#: The ridges' grid [s]: the full search's, and the cheap one's (a controller's
#: initialisation: on case I and II, 40 s, the full search's families with ridge
#: objectives within 3.5e-4 relative, in a quarter of the slice solves; the table
#: in docs/optimal.md).
GRID_STEP_S = 0.25
CHEAP_GRID_STEP_S = 1.0


@dataclass
class Family:
    """One configuration family of a task.

    Attributes:
        label: ``sqp`` (the reference run's own family) or ``family-<i>``.
        knots: (K,) the coarse grid of knots its ridge is known at.
        ridge: (K, n) [rad] the family's slice maximiser at those knots (NaN rows
            where continuation lost it).
        values: (K,) g there (NaN where lost).
        ridge_objective: sum of T_n g over the grid (each grid knot standing for
            its stretch of knots): J of a trajectory that could sit on the ridge
            all the way, an optimistic figure used for ranking.
        found_at: the sample knots at which a random restart landed in it.
    """

    label: str
    knots: np.ndarray
    ridge: np.ndarray
    values: np.ndarray
    ridge_objective: float
    found_at: list[int]
    active: np.ndarray | None = None  # (n,) bool: the joints that move anything

    def at(self, knot: int) -> np.ndarray:
        """The ridge's configuration nearest ``knot`` (a known grid point) [rad]."""
        known = np.flatnonzero(np.all(np.isfinite(self.ridge), axis=1))
        if not len(known):
            raise ValueError(f"family {self.label} has no known configuration")
        i = known[np.argmin(np.abs(self.knots[known] - knot))]
        return self.ridge[i]

    def as_dict(self) -> dict:
        return {
            "label": self.label,
            "ridge_objective": self.ridge_objective,
            "found_at_knots": [int(k) for k in self.found_at],
            "ridge_first": [float(v) for v in self.at(int(self.knots[0]))],
        }


class SliceLoad(NamedTuple):
    """A load every slice's configuration must keep: |load(q)| <= bound per row.
    ``load(q)`` -> (values (r,), their derivative (r, n)) in the bound's units
    (behind the servo: gravity's torque [N m] on the limited actuators, bound
    (1 - gravity_margin) of their effort limits)."""

    load: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    bound: np.ndarray
    #: The last (q bytes, values, gradient): the solver asks the same point for
    #: values and for gradients.
    last: list | None = None

    def at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(values, gradient) at q, the last point's reused."""
        key = np.asarray(q, dtype=float).tobytes()
        if self.last is not None and self.last[0] == key:
            return self.last[1], self.last[2]
        values, gradient = self.load(np.asarray(q, dtype=float))
        if self.last is not None:
            self.last[:] = key, values, gradient
        return values, gradient

    def holds(self, q: np.ndarray) -> bool:
        """Whether q keeps the bound (to :data:`LOAD_TOLERANCE` of it)."""
        return bool(np.all(np.abs(self.at(q)[0]) <= self.bound * (1.0 + LOAD_TOLERANCE)))


#: Relative slack on a :class:`SliceLoad`'s bound in the check after a slice's solve
#: (the solver's feasibility tolerance).
LOAD_TOLERANCE = 1e-6


def _slice_max(
    task: HorizonTask,
    knot: int,
    guess: np.ndarray,
    scratch: np.ndarray,
    solver: str,
    options: Mapping | None = None,
    load: SliceLoad | None = None,
) -> tuple[float, np.ndarray] | None:
    scratch[knot] = np.clip(guess, task.problem.arm.q_lower, task.problem.arm.q_upper)
    program = WindowProgram(task, scratch, knot, knot, coupled=False, load=load)
    x, result = program.solve(solver, options=options)
    q = np.asarray(x, dtype=float).reshape(-1)
    piece = restrict(task, knot, knot)
    if not (
        result.is_success() and np.all(np.isfinite(q)) and check_feasibility(piece, q[None, :]).ok
    ):
        return None
    if load is not None and not load.holds(q):
        return None
    a_k, a_r = task.weights
    wk, wr = index_values(piece, q[None, :])
    return float(a_k * wk[0] + a_r * wr[0]), q


def _follow(
    task: HorizonTask,
    grid: np.ndarray,
    start_index: int,
    q: np.ndarray,
    scratch: np.ndarray,
    solver: str,
    max_misses: int = 8,
    options: Mapping | None = None,
    halve: bool = False,
    load: SliceLoad | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Continuation of a maximum found at grid[start_index] both ways over ``grid``.
    ``halve``: a failed knot is tried once more from the maximum of the knot halfway
    back to the last one found (the cheap search's 1 s steps: case II's family-4
    lost its first second, 2.5 % of its ridge objective, to one such failure)."""
    n = task.problem.arm.n
    ridge = np.full((len(grid), n), np.nan)
    values = np.full(len(grid), np.nan)
    ridge[start_index] = q
    a_k, a_r = task.weights
    piece = restrict(task, int(grid[start_index]), int(grid[start_index]))
    wk, wr = index_values(piece, q[None, :])
    values[start_index] = a_k * wk[0] + a_r * wr[0]
    for order in (range(start_index + 1, len(grid)), range(start_index - 1, -1, -1)):
        previous, previous_knot = q, int(grid[start_index])
        misses = 0
        for i in order:
            found = _slice_max(task, int(grid[i]), previous, scratch, solver, options, load)
            if found is None and halve:
                found = _halved(
                    task, previous_knot, int(grid[i]), previous, scratch, solver, options, load
                )
            if found is None:
                # A failed solve (a corner of the path, a solver stop) is skipped: the
                # next grid knot starts from the last maximum found.
                misses += 1
                if misses > max_misses:
                    break
                continue
            misses = 0
            values[i], ridge[i] = found
            previous, previous_knot = found[1], int(grid[i])
    return ridge, values


def _halved(task, known: int, knot: int, q, scratch, solver, options, load=None):
    """The slice maximum at ``knot`` continued from ``q`` (the maximum at knot
    ``known``) through the knot halfway between (None: either solve failed)."""
    middle = (known + knot) // 2
    if middle in (known, knot):
        return None
    step = _slice_max(task, middle, q, scratch, solver, options, load)
    if step is None:
        return None
    return _slice_max(task, knot, step[1], scratch, solver, options, load)


def ridge_distance(a: np.ndarray, b: np.ndarray, active: np.ndarray) -> float:
    """Median over the grid (where both are known) of the max distance [rad] of the
    ``active`` joints."""
    both = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    if not both.any():
        return math.inf
    return float(np.median(np.abs(a[both][:, active] - b[both][:, active]).max(axis=1)))


def _moved_quantities(task: HorizonTask, q: np.ndarray) -> np.ndarray:
    """What a joint can move at q [rad]: p_WE [m], the constraint's residual (the
    holonomic kinds) [m], w_k and w_r."""
    kin, constraint = task.problem.kinematics, task.problem.constraint
    cfg = kin.at(q)
    return np.concatenate(
        [
            cfg.p_WE,
            constraint.residual(cfg) if constraint.holonomic else [],
            index_values(task, q[None, :])[0],
            index_values(task, q[None, :])[1],
        ]
    )


def active_joints(task: HorizonTask, configurations: np.ndarray) -> np.ndarray:
    """(n,) bool: the joints that move the end effector, the constraint or the indices
    at some of ``configurations`` (e.g. a last joint turning a flange on its axis
    moves none: two maxima differing only there are one family)."""
    n = task.problem.arm.n
    active = np.zeros(n, dtype=bool)
    h = 1e-4
    for q in configurations:
        values = _moved_quantities(task, q)
        for j in range(n):
            if active[j]:
                continue
            moved = q.copy()
            moved[j] += h
            other = _moved_quantities(task, moved)
            active[j] = np.abs(other - values).max() > 1e-10
    return active


#: The cheap search's restarts per sample knot, and how many new maxima of each
#: knot it follows (the best by g there; the full search follows every one).
CHEAP_RESTARTS = 12
CHEAP_FOLLOWS = 3


class _Ridges:
    """The ridges found so far over ``grid`` (each: ridge, values, the sample knots
    restarts landed on it at), and how a new maximum joins them."""

    def __init__(
        self, task, grid, scratch, solver, active, distance, options=None, halve=False, load=None
    ):
        self.task, self.grid, self.scratch, self.solver = task, grid, scratch, solver
        self.active, self.distance, self.options = active, distance, options
        self.halve, self.load = halve, load
        self.found: list[tuple[np.ndarray, np.ndarray, list[int]]] = []

    def slice_max(self, knot: int, guess: np.ndarray):
        return _slice_max(
            self.task, knot, guess, self.scratch, self.solver, self.options, self.load
        )

    def known_at(self, i: int, q: np.ndarray):
        """The first ridge within ``distance`` of ``q`` at grid[i] (None: none)."""
        for f in self.found:
            if np.all(np.isfinite(f[0][i])) and np.abs(f[0][i] - q)[self.active].max() < (
                self.distance
            ):
                return f
        return None

    def follow(self, i: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The ridge through the maximum ``q`` at grid[i] (:func:`_follow`)."""
        return _follow(
            self.task,
            self.grid,
            i,
            q,
            self.scratch,
            self.solver,
            options=self.options,
            halve=self.halve,
            load=self.load,
        )

    def add(self, i: int, q: np.ndarray, knot: int) -> None:
        """Follow the maximum ``q`` at grid[i]; a new family unless its ridge is a
        known one's twin (then ``knot`` counts as a landing on that one)."""
        ridge, values = self.follow(i, q)
        twin = [f for f in self.found if ridge_distance(f[0], ridge, self.active) < self.distance]
        if twin:
            twin[0][2].append(knot)
        else:
            self.found.append((ridge, values, [knot]))

    def restart(self, i: int, knot: int, guess: np.ndarray) -> None:
        """One random restart at ``knot``, followed at once when it is new (the full
        search)."""
        hit = self.slice_max(knot, guess)
        if hit is None:
            return
        same = self.known_at(i, hit[1])  # the cheap test first, at this knot
        if same is not None:
            same[2].append(knot)
        else:
            self.add(i, hit[1], knot)

    def screen(self, i: int, knot: int, guesses: list[np.ndarray], follows: int) -> None:
        """All restarts at ``knot`` first, then only the ``follows`` best new maxima
        by g there are followed (the cheap search: the follows are its cost)."""
        new: list[tuple[float, np.ndarray]] = []
        for guess in guesses:
            hit = self.slice_max(knot, guess)
            if hit is None:
                continue
            same = self.known_at(i, hit[1])
            if same is not None:
                same[2].append(knot)
            elif not any(np.abs(q - hit[1])[self.active].max() < self.distance for _, q in new):
                new.append(hit)
        for _, q in sorted(new, key=lambda h: -h[0])[:follows]:
            if self.known_at(i, q) is None:
                self.add(i, q, knot)


def find_families(
    task: HorizonTask,
    reference: np.ndarray,
    *,
    times: Sequence[float] | None = None,
    restarts: int = 12,
    seed: int = 0,
    distance: float = 0.1,
    grid_step: float | None = None,
    max_families: int = 6,
    cheap: bool = False,
    follows: int | None = None,
    solver: str = "snopt",
    progress: Callable[[dict], None] | None = None,
    load: SliceLoad | None = None,
) -> list[Family]:
    """The families of ``task`` (see the module), best ridge first, the reference's
    own (``sqp``) always among them; at most ``max_families`` others.

    ``reference`` (N + 1, n) [rad]: a feasible run (the SQP's), or theta(0) held
    (a controller's initialisation). ``times`` [s]: the sample times (default 1 s
    and 1/4, 1/2, 3/4 of the horizon; ``cheap``: 1 s and the middle, at most
    :data:`CHEAP_RESTARTS` restarts each). ``grid_step`` [s]: the ridges' grid
    (default :data:`GRID_STEP_S`, ``cheap``: :data:`CHEAP_GRID_STEP_S`).
    ``follows``: follow only that many new maxima per sample knot, the best by g
    there, after all its restarts (default: every one as it is found;
    ``cheap``: :data:`CHEAP_FOLLOWS`). ``cheap`` also solves the slices to
    :data:`~drake_constrained.solvers.CHEAP_SLICE_SNOPT_OPTIONS`. ``load``: a
    constraint of every slice (:class:`SliceLoad`; behind the servo, gravity within
    its margin of the effort limits), so every ridge point keeps it and a family
    whose configurations cannot is not returned (``None``: the slices as they were).
    """
    N, T, arm = task.N, task.period, task.problem.arm
    reference = np.asarray(reference, dtype=float)
    if reference.shape != (N + 1, arm.n):
        raise ValidationError(
            "reference", list(reference.shape), f"a trajectory of shape ({N + 1}, {arm.n})"
        )
    duration = N * T
    if times is None:
        times = (
            [1.0, 0.5 * duration]
            if cheap
            else [1.0, 0.25 * duration, 0.5 * duration, 0.75 * duration]
        )
    if cheap:
        restarts = min(restarts, CHEAP_RESTARTS)
        follows = CHEAP_FOLLOWS if follows is None else follows
    if grid_step is None:
        grid_step = CHEAP_GRID_STEP_S if cheap else GRID_STEP_S
    sample_knots = sorted({min(N, max(1, int(round(t / T)))) for t in times})
    stride = max(1, int(round(grid_step / T)))
    grid = np.unique(np.concatenate([np.arange(1, N + 1, stride), [N], sample_knots]))
    scratch = np.repeat(task.q0[None, :], N + 1, axis=0)
    rng = np.random.default_rng(seed)
    picks = reference[np.linspace(0, N, 5).round().astype(int)]
    active = active_joints(
        task, np.vstack([picks, arm.q_lower + rng.random((3, arm.n)) * (arm.q_upper - arm.q_lower)])
    )
    options = CHEAP_SLICE_SNOPT_OPTIONS if cheap and solver == "snopt" else None
    ridges = _Ridges(task, grid, scratch, solver, active, distance, options, cheap, load)
    # The reference's family: its ridge from the reference's own configuration.
    first = int(np.searchsorted(grid, sample_knots[0]))
    own = ridges.slice_max(int(grid[first]), reference[grid[first]])
    start_q = own[1] if own is not None else reference[grid[first]]
    ridge, values = ridges.follow(first, start_q)
    ridges.found.append((ridge, values, []))
    for knot in sample_knots:
        i = int(np.searchsorted(grid, knot))
        guesses = [
            arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower) for _ in range(restarts)
        ]
        if follows is None:
            for guess in guesses:
                ridges.restart(i, knot, guess)
        else:
            ridges.screen(i, knot, guesses, follows)
        if progress is not None:
            progress({"families": len(ridges.found), "knot": int(knot)})
    return _ranked(ridges.found, task, grid, max_families, active, trapezoid=cheap)


def _ranked(
    found, task: HorizonTask, grid: np.ndarray, max_families: int, active, trapezoid: bool
) -> list[Family]:
    """The reference's family first, then the ``max_families`` best by ridge
    objective. ``trapezoid``: J's own trapezoid over every knot of the ridge's
    values interpolated between its grid knots (the cheap search's coarse grid; a
    rectangle per grid knot is off by half a grid step's change of g, 0.8 % on a
    2 s task); else a rectangle per grid knot (the full search's figures)."""
    weights = np.diff(np.concatenate([[0], grid])) * task.period  # each grid knot's stretch
    knots = np.arange(task.N + 1)

    def ridge_objective(values: np.ndarray) -> float:
        # A knot whose solve failed takes its neighbours' value; a stretch where the
        # ridge was lost for good (before its first or after its last known knot)
        # counts as nothing: such a ridge is not followable there.
        known = np.flatnonzero(np.isfinite(values))
        if not len(known):
            return 0.0
        if trapezoid:
            lo = 0 if known[0] == 0 else grid[known[0]]
            inside = (knots >= lo) & (knots <= grid[known[-1]])
            filled = np.where(inside, np.interp(knots, grid[known], values[known]), 0.0)
            return float(task.knot_weights() @ filled)
        filled = np.zeros_like(values)
        inside = slice(known[0], known[-1] + 1)
        filled[inside] = np.interp(np.arange(len(values))[inside], known, values[known])
        return float(weights @ filled)

    families = [
        Family(
            "sqp", grid, found[0][0], found[0][1], ridge_objective(found[0][1]), found[0][2], active
        )
    ]
    others = sorted(found[1:], key=lambda f: -ridge_objective(f[1]))[:max_families]
    families += [
        Family(f"family-{j + 1}", grid, r, v, ridge_objective(v), at, active)
        for j, (r, v, at) in enumerate(others)
    ]
    return families
