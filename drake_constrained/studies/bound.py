"""An upper bound on the horizon objective J of every feasible trajectory.

J = sum_n T_n g(theta_n), g = a_k w_k + a_r w_r (:mod:`.optimal`). Any feasible
trajectory has each theta_n in the n-th slice S_n (tube, constraint, limits) and,
by the speed bound summed over the first n steps, in the reach box

    R_n = { theta : |theta_i - theta_0,i| <= n T v_i (1 + 1e-6) per joint }

(the speed rows of the horizon program, eq. 42, chained from the fixed theta_0).
Dropping every other coupling,

    J <= J_bound = sum_n T_n max_{S_n cap R_n} g,

the *reach-limited* decoupled bound; without R_n it is the plain decoupled bound
(:func:`~drake_constrained.studies.optimal.decoupled_bound`). R_n is what the
issue calls "what is reachable by time t": it only bites in the first seconds
(n T v < the joint range), exactly where a reconfiguring trajectory pays for its
journey to a better configuration family.

The slices are relaxed to the acceptance checks' tolerances (tube delta (1 + 1e-6),
speeds v (1 + 1e-6)), so the bound holds for every trajectory those checks accept,
not only for exactly feasible ones.

The bound is only as good as each slice maximum is global. Every slice maximum is
found by continuation along *tracks* (one per guide trajectory: the SQP run, the
optimum, a family's ridge; each knot started from the track's previous maximiser
and, every ``refresh`` knots, from the guide itself), and ``samples`` knots get
``restarts`` seeded random starts in R_n cap limits. The evidence
(:class:`SliceEvidence`) says per sampled knot how many restarts converged, how
many reached the bound's value there, their spread, and whether any restart found
more (then a new track starts from it, forward and backward, and the bound rises:
``raised``). No file I/O here.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from drake_constrained.horizon.program import WindowProgram
from drake_constrained.horizon.task import (
    SPEED_TOLERANCE,
    TUBE_TOLERANCE,
    HorizonTask,
    check_feasibility,
    index_values,
    restrict,
)

#: A restart "reached" the slice maximum when within this (relative) of it.
REACHED_TOLERANCE = 1e-6


@dataclass
class SliceEvidence:
    """The random restarts of one sampled knot.

    Attributes:
        knot, t: the knot and its time [s].
        restarts: random starts tried; converged: those the solver brought to a
            feasible local maximum.
        reached: converged restarts within :data:`REACHED_TOLERANCE` (relative) of
            the bound's value at this knot (after any raise).
        spread: (best - worst) / |best| over the converged restarts.
        excess: (best restart - tracks' value) / |tracks' value| (> 0: a restart
            found more than every track, and the bound was raised).
        reach_active: whether R_n cut into the joint limits here.
    """

    knot: int
    t: float
    restarts: int
    converged: int
    reached: int
    spread: float
    excess: float
    reach_active: bool

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class UpperBound:
    """J_bound and how it was found.

    Attributes:
        objective: J_bound = sum_n T_n max_{S_n cap R_n} g (the reach-limited bound).
        decoupled: the same without R_n (the plain decoupled bound), or None when not
            computed.
        per_knot: (N + 1,) the slice maxima found (with R_n); theta_0's is g(q0).
        maximisers: (N + 1, n) [rad] their configurations.
        reach_knots: knots at which R_n cut into the joint limits.
        tracks: the number of continuation tracks (guides plus raised ones).
        evidence: one :class:`SliceEvidence` per sampled knot.
        raised: whether a restart found more than every track somewhere.
        solves: slice programs solved; wall_time_s.
    """

    objective: float
    decoupled: float | None
    per_knot: np.ndarray
    maximisers: np.ndarray
    reach_knots: int
    tracks: int
    evidence: list[SliceEvidence]
    raised: bool
    solves: int
    wall_time_s: float
    branched: object | None = None  # a branch_parts.BranchedBound when branched

    def gap(self, J: float) -> float:
        """1 - J / J_bound (how much at most is left above J)."""
        return 1.0 - J / self.objective if self.objective else math.nan

    def summary(self) -> dict:
        """The keys ``optimal`` writes under ``bound`` in summary.json."""
        converged = sum(e.converged for e in self.evidence)
        reached = sum(e.reached for e in self.evidence)
        return {
            "definition": "sum_n T_n max g over the n-th slice (tube, constraint, limits) "
            "cut by the reach box |theta - theta_0| <= n T v per joint",
            "objective": self.objective,
            "decoupled_objective": self.decoupled,
            "reach_knots": self.reach_knots,
            "tracks": self.tracks,
            "sampled_knots": len(self.evidence),
            "restarts_per_knot": self.evidence[0].restarts if self.evidence else 0,
            "restarts_converged": converged,
            "restarts_reached_max": reached,
            "spread_max": max((e.spread for e in self.evidence), default=0.0),
            "excess_max": max((e.excess for e in self.evidence), default=0.0),
            "raised": self.raised,
            "solves": self.solves,
            "wall_time_s": self.wall_time_s,
            "evidence": [e.as_dict() for e in self.evidence],
            **(
                {}
                if self.branched is None
                else {
                    "per_knot_objective": float(self.branched.root_objective),
                    "branched": self.branched.summary(),
                }
            ),
        }


def relaxed_task(task: HorizonTask) -> HorizonTask:
    """``task`` with the tube and the speed bound widened to the acceptance checks'
    tolerances (a bound on this one holds for every accepted trajectory)."""
    return dataclasses.replace(
        task, delta=task.delta * (1.0 + TUBE_TOLERANCE), speed=task.speed * (1.0 + SPEED_TOLERANCE)
    )


def reach_box(task: HorizonTask, knot: int) -> tuple[np.ndarray, np.ndarray]:
    """R_knot cap the joint limits: (lower, upper) [rad]."""
    arm = task.problem.arm
    radius = knot * task.period * task.speed
    return (np.maximum(arm.q_lower, task.q0 - radius), np.minimum(arm.q_upper, task.q0 + radius))


class SliceSolver:
    """max g over the slice of one knot (tube, constraint, limits; optionally cut by
    R_n), from a given guess, on a relaxed task (:func:`relaxed_task`)."""

    def __init__(
        self,
        task: HorizonTask,
        *,
        reach: bool = True,
        solver: str = "snopt",
        boxes: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        if not task.problem.constraint.holonomic:
            from drake_constrained.errors import ValidationError

            raise ValidationError(
                "constraint.kind",
                task.problem.constraint.kind.value,
                "a holonomic kind (plane, point, rcm) for the bound",
            )
        self.task = task
        self.relaxed = relaxed_task(task)
        self.reach = reach
        self.solver = solver
        # (N + 1, n) lower and upper [rad] replacing R_n cap limits (a part of the
        # branch and bound, studies/branch_bound.py); they already hold the limits.
        self.boxes = boxes
        self.solves = 0
        self._scratch = np.repeat(task.q0[None, :], task.N + 1, axis=0)

    def box(self, knot: int) -> tuple[np.ndarray, np.ndarray]:
        arm = self.task.problem.arm
        if self.boxes is not None:
            return self.boxes[0][knot], self.boxes[1][knot]
        if self.reach:
            return reach_box(self.relaxed, knot)
        return arm.q_lower.copy(), arm.q_upper.copy()

    def solve(self, knot: int, guess: np.ndarray) -> tuple[float, np.ndarray] | None:
        """(g, theta) of the local maximum reached from ``guess``, or None when the
        solver did not bring it to a point inside the (relaxed) slice and box."""
        lower, upper = self.box(knot)
        trial = self._scratch
        trial[knot] = np.clip(guess, lower, upper)
        program = WindowProgram(self.relaxed, trial, knot, knot, coupled=False)
        if self.reach or self.boxes is not None:
            program.program.AddBoundingBoxConstraint(lower, upper, program.X.reshape(-1))
            program.lower = np.maximum(program.lower, lower[None, :])
            program.upper = np.minimum(program.upper, upper[None, :])
        x, result = program.solve(self.solver)
        self.solves += 1
        q = np.asarray(x, dtype=float).reshape(-1)
        if not (result.is_success() and np.all(np.isfinite(q))):
            return None
        if np.any(q < lower - 1e-12) or np.any(q > upper + 1e-12):
            return None
        piece = restrict(self.relaxed, knot, knot)
        if not check_feasibility(piece, q[None, :]).ok:
            return None
        a_k, a_r = self.task.weights
        wk, wr = index_values(piece, q[None, :])
        return float(a_k * wk[0] + a_r * wr[0]), q


def slice_values(task: HorizonTask, theta: np.ndarray) -> np.ndarray:
    """(N + 1,) g = a_k w_k + a_r w_r at every row of ``theta`` [m^3 for the paper's
    weights]."""
    a_k, a_r = task.weights
    wk, wr = index_values(task, theta)
    return a_k * wk + a_r * wr


def follow_both_ways(
    slices: SliceSolver,
    values: np.ndarray,
    maximisers: np.ndarray,
    n: int,
    value: float,
    q: np.ndarray,
    stretch: tuple[int, int],
    refresh: int,
    on_track: np.ndarray,
) -> None:
    """A restart's find (``value`` at ``q``, above the tracks at knot ``n``) set there
    and followed both ways within the knots ``stretch`` = (first, last), in place."""
    first, last = stretch
    values[n], maximisers[n] = value, q
    on_track[n] = True
    for knots in (range(n + 1, last + 1), range(n - 1, first - 1, -1)):
        follow_tracks(
            slices, values, maximisers, knots, [q], [None], refresh, on_track, stop_on_known=True
        )


def follow_tracks(
    slices: SliceSolver,
    values: np.ndarray,
    maximisers: np.ndarray,
    knots: range,
    starts: Sequence[np.ndarray],
    guides: Sequence[np.ndarray | None],
    refresh: int,
    on_track: np.ndarray | None = None,
    stop_on_known: bool = False,
) -> None:
    """Continuation over ``knots`` (in order), one track per start (each with its
    guide, or None); every improvement of a knot's maximum goes into ``values`` /
    ``maximisers`` (in place) and is flagged in ``on_track``.

    Tracks whose starts at a knot coincide (to 1e-9 rad) share one solve: the
    continuation is deterministic, so once two tracks meet they stay together and
    cost one. ``stop_on_known``: a track stops where it lands on a maximum another
    track already produced (from there it would retrace that track)."""
    previous = [np.asarray(q, dtype=float) for q in starts]
    alive = [True] * len(previous)
    for i, n in enumerate(knots):
        solved: list[tuple[np.ndarray, tuple[float, np.ndarray] | None]] = []

        def solve(q: np.ndarray, n: int = n, solved: list = solved):
            for known, result in solved:
                if np.abs(known - q).max() <= 1e-9:
                    return result
            result = slices.solve(n, q)
            solved.append((q, result))
            return result

        for j, q in enumerate(previous):
            if not alive[j]:
                continue
            found = solve(q)
            guide = guides[j]
            if guide is not None and (found is None or i % refresh == 0):
                other = solve(guide[n])
                if other is not None and (found is None or other[0] > found[0]):
                    found = other
            if found is None:
                continue
            value, q_new = found
            if (
                stop_on_known
                and on_track is not None
                and on_track[n]
                and np.abs(maximisers[n] - q_new).max() <= 1e-7
            ):
                alive[j] = False
                continue
            previous[j] = q_new
            if value > values[n]:
                values[n], maximisers[n] = value, q_new
                if on_track is not None:
                    on_track[n] = True
        if not any(alive):
            return


def upper_bound(
    task: HorizonTask,
    guides: Sequence[np.ndarray],
    *,
    reach: bool = True,
    samples: int = 12,
    restarts: int = 12,
    seed: int = 0,
    refresh: int = 50,
    decoupled: bool = False,
    solver: str = "snopt",
    progress: Callable[[dict], None] | None = None,
) -> UpperBound:
    """J_bound of ``task`` (see the module); ``guides`` are feasible trajectories
    ((N + 1, n) [rad], e.g. the SQP run, the best found, family ridges), one
    continuation track each; ``samples`` knots (spread over the horizon, denser
    where R_n bites) get ``restarts`` random starts each. ``decoupled`` also
    computes the plain decoupled bound (tracked from the reach-limited maximisers,
    no restarts) for comparison."""
    started = time.perf_counter()
    if not guides:
        raise ValueError("upper_bound needs at least one guide trajectory")
    N, arm = task.N, task.problem.arm
    slices = SliceSolver(task, reach=reach, solver=solver)
    guides = [np.asarray(g, dtype=float) for g in guides]
    for g in guides:
        if g.shape != (N + 1, arm.n):
            raise ValueError(f"a guide of shape {g.shape}, not {(N + 1, arm.n)}")
    # A feasible guide's own g is a value of its slice: the floor of the maxima.
    values = np.full(N + 1, -math.inf)
    maximisers = np.repeat(task.q0[None, :], N + 1, axis=0)
    for g in guides:
        if not check_feasibility(slices.relaxed, g).ok:
            continue
        own = slice_values(task, g)
        better = own > values
        values[better], maximisers[better] = own[better], g[better]
    values[0], maximisers[0] = slice_values(task, task.q0[None, :])[0], task.q0
    on_track = np.zeros(N + 1, dtype=bool)
    follow_tracks(
        slices,
        values,
        maximisers,
        range(1, N + 1),
        [g[1] for g in guides],
        guides,
        refresh,
        on_track,
    )
    if progress is not None:
        progress(
            {
                "bound": "track",
                "track": len(guides),
                "tracks": len(guides),
                "objective": float(task.knot_weights() @ values),
                "wall_time_s": time.perf_counter() - started,
            }
        )
    tracks = len(guides)
    reach_active = np.array(
        [
            reach
            and bool(
                np.any(slices.box(n)[0] > arm.q_lower) or np.any(slices.box(n)[1] < arm.q_upper)
            )
            for n in range(N + 1)
        ]
    )
    sampled = _sample_knots(N, samples, reach_active)
    rng = np.random.default_rng(seed)
    evidence = []
    raised = False
    for n in sampled:
        tracked = values[n]
        lower, upper = slices.box(n)
        found = []
        for _ in range(restarts):
            guess = lower + rng.random(arm.n) * (upper - lower)
            hit = slices.solve(n, guess)
            if hit is not None:
                found.append(hit)
        excess = 0.0
        if found:
            best_value, best_q = max(found, key=lambda h: h[0])
            excess = (best_value - tracked) / abs(tracked) if tracked else 0.0
            if best_value > tracked + REACHED_TOLERANCE * abs(tracked):
                # A basin the tracks missed: follow it both ways.
                raised = True
                tracks += 1
                follow_both_ways(
                    slices, values, maximisers, n, best_value, best_q, (1, N), refresh, on_track
                )
        top = values[n]
        reached = sum(1 for v, _ in found if v >= top - REACHED_TOLERANCE * abs(top))
        spread = (
            (max(v for v, _ in found) - min(v for v, _ in found)) / abs(top)
            if found and top
            else 0.0
        )
        evidence.append(
            SliceEvidence(
                knot=int(n),
                t=float(n * task.period),
                restarts=restarts,
                converged=len(found),
                reached=reached,
                spread=float(spread),
                excess=float(excess),
                reach_active=bool(reach_active[n]),
            )
        )
        if progress is not None:
            progress(
                {
                    "bound": "restarts",
                    "knot": int(n),
                    "objective": float(task.knot_weights() @ values),
                    "wall_time_s": time.perf_counter() - started,
                }
            )
    plain = None
    if decoupled:
        free = SliceSolver(task, reach=False, solver=solver)
        plain_values = values.copy()
        plain_max = maximisers.copy()
        follow_tracks(
            free, plain_values, plain_max, range(1, N + 1), [maximisers[1]], [maximisers], refresh
        )
        plain = float(task.knot_weights() @ plain_values)
        slices.solves += free.solves
    return UpperBound(
        objective=float(task.knot_weights() @ values),
        decoupled=plain,
        per_knot=values,
        maximisers=maximisers,
        reach_knots=int(reach_active.sum()),
        tracks=tracks,
        evidence=evidence,
        raised=raised,
        solves=slices.solves,
        wall_time_s=time.perf_counter() - started,
    )


def _sample_knots(N: int, samples: int, reach_active: np.ndarray) -> np.ndarray:
    """Half the samples where R_n bites (if it does), the rest over the horizon."""
    if samples <= 0:
        return np.zeros(0, dtype=int)
    active = np.flatnonzero(reach_active[1:]) + 1
    early = samples // 2 if len(active) else 0
    picks = []
    if early:
        picks += list(np.linspace(active[0], active[-1], early).round().astype(int))
    picks += list(np.linspace(1, N, samples - early).round().astype(int))
    return np.unique(np.clip(picks, 1, N))


# --- an upper bound: every knot on its own ---------------------------------------------


@dataclass
class DecoupledBound:
    """J_bound = sum_n T_n max over the n-th slice (tube, constraint, limits; no speed
    bound) of a_k w_k + a_r w_r: above every feasible trajectory's J when each
    slice's maximum is global.

    Attributes:
        objective: J_bound (theta_0's term is its own value: it is fixed).
        per_knot: (N + 1,) the slice maxima found (continuation from knot to knot,
            each knot also started from ``reference``).
        reference_per_knot: (N + 1,) a_k w_k + a_r w_r of ``reference``.
        restart_gain: per sampled knot, the best a random restart found over the
            continuation's value (relative; <= 0 when no better basin turned up).
        sampled: the sampled knots.
    """

    objective: float
    per_knot: np.ndarray
    reference_per_knot: np.ndarray
    restart_gain: np.ndarray
    sampled: np.ndarray
    wall_time_s: float


def decoupled_bound(
    task: HorizonTask,
    reference: np.ndarray,
    *,
    samples: int = 8,
    restarts: int = 20,
    seed: int = 0,
    solver: str = "snopt",
) -> DecoupledBound:
    """Maximise every knot alone (see :class:`DecoupledBound`); ``reference`` (e.g.
    the SQP run, (N + 1, n)) is one start per knot, the previous knot's maximiser
    the other; ``samples`` knots also get ``restarts`` random starts in the limits."""
    started = time.perf_counter()
    N, arm = task.N, task.problem.arm
    reference = np.asarray(reference, dtype=float)
    a_k, a_r = task.weights
    wk, wr = index_values(task, reference)
    reference_values = a_k * wk + a_r * wr
    values = reference_values.copy()
    best_theta = reference.copy()
    rng = np.random.default_rng(seed)

    def solve_knot(n: int, guess: np.ndarray) -> tuple[float, np.ndarray] | None:
        trial = best_theta.copy()
        trial[n] = guess
        program = WindowProgram(task, trial, n, n, coupled=False)
        x, result = program.solve(solver)
        q = x.reshape(-1)
        piece = restrict(task, n, n)
        if not (result.is_success() and check_feasibility(piece, q[None, :]).ok):
            return None
        k_value, r_value = index_values(piece, q[None, :])
        return float(a_k * k_value[0] + a_r * r_value[0]), q

    for n in range(1, N + 1):
        for guess in (reference[n], best_theta[n - 1]):
            found = solve_knot(n, guess)
            if found is not None and found[0] > values[n]:
                values[n], best_theta[n] = found
    sampled = np.unique(np.linspace(1, N, min(samples, N)).round().astype(int))
    gains = np.zeros(len(sampled))
    for i, n in enumerate(sampled):
        best = -math.inf
        for _ in range(restarts):
            guess = arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower)
            found = solve_knot(int(n), guess)
            if found is not None:
                best = max(best, found[0])
        gains[i] = (best - values[n]) / abs(values[n]) if values[n] else 0.0
    return DecoupledBound(
        objective=float(task.knot_weights() @ values),
        per_knot=values,
        reference_per_knot=reference_values,
        restart_gain=gains,
        sampled=sampled,
        wall_time_s=time.perf_counter() - started,
    )


# --- into another basin: what a per-step method never does -----------------------------


def best_in_slice(
    task: HorizonTask,
    reference: np.ndarray,
    knot: int,
    *,
    restarts: int = 30,
    seed: int = 0,
    solver: str = "snopt",
) -> np.ndarray:
    """The best maximiser of a_k w_k + a_r w_r over knot ``knot``'s slice (tube,
    constraint, limits) found from ``restarts`` seeded random starts in the limits
    and from ``reference[knot]`` [rad]."""
    arm = task.problem.arm
    rng = np.random.default_rng(seed)
    piece = restrict(task, knot, knot)
    a_k, a_r = task.weights
    best, best_q = -math.inf, np.asarray(reference[knot], dtype=float)
    guesses = [best_q] + [
        arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower) for _ in range(restarts)
    ]
    for guess in guesses:
        trial = np.array(reference, dtype=float)
        trial[knot] = guess
        x, result = WindowProgram(task, trial, knot, knot, coupled=False).solve(solver)
        q = x.reshape(-1)
        if result.is_success() and check_feasibility(piece, q[None, :]).ok:
            wk, wr = index_values(piece, q[None, :])
            value = a_k * wk[0] + a_r * wr[0]
            if value > best:
                best, best_q = value, q
    return best_q
