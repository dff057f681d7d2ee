"""The starts into a configuration family (:mod:`~drake_constrained.horizon.families`):
feasible trajectories the horizon optimiser polishes.

- :func:`reconfiguring_start`: the reference run up to a departure knot, then
  each step moves towards the family (a fixed target: its ridge at the plan's
  target time; or the ridge itself, knot by knot) as fast as the tube, the
  constraint, the speed bound and the limits let it, and once that distance stops
  shrinking climbs the indices greedily (:func:`reconfigured_start`, generalised).
- :func:`plans`: the arrival plans tried per family; :func:`estimate_start`: a
  start's J once it sits on the family's ridge (a ranking figure), and
  :func:`screening_estimate`: that figure and whether the start arrived (within
  0.15 rad of the ridge, the controller's threshold; if not, the figure is
  optimistic).
- :func:`reconfigured_start`: the `reconfigured` start of ``optimal --start``.

No file I/O here: a caller evaluates the starts where it likes (the command: on
the process pool or a Dask cluster) and polishes the promising ones with
:func:`~drake_constrained.horizon.optimiser.optimise`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.families import Family
from drake_constrained.horizon.program import START_TUBE_MARGIN, WindowProgram
from drake_constrained.horizon.task import HorizonTask, check_feasibility, index_values, restrict
from drake_constrained.horizon.torque import knot_rows
from drake_constrained.laws.reconfigure import ARRIVAL_DISTANCE
from drake_constrained.solvers import solver_code


@dataclass(frozen=True)
class Braking:
    """A start's pull that can brake (behind the servo: ``--torque servo``).

    The plain pull minimises |theta_n - target|^2, so from rest it heads at the
    speed bound, and two steps later the servo's request rows leave no step (case
    I: s1 at 0.5 rad/s, its request at the bound after one step). With braking,
    each step is pulled to theta_n-1 + T u_n instead, per joint

        u_goal = sign(d) min(speed bound, sqrt(2 a |d|)),  d = target - theta_n-1,
        u_n = u_n-1 + clip(u_goal - u_n-1, -a T, a T)

    (u_n-1 the last command, 0 from rest): a trapezoidal approach at most ``a``
    [rad/s^2] that slows down in time to stop at the target. ``a`` per joint:
    ``acceleration`` if given, else :meth:`~drake_constrained.horizon.torque.
    TorqueRows.acceleration_caps` at theta_n-1 with ``fraction`` of what gravity
    leaves of the request bound (the task's torque rows), never below ``floor``.
    The step keeps every row as the plain one; a step the pull cannot get is
    retried pulled to theta_n-1 + T u_n-1 (the command held); a step with no
    feasible point at all backs up ``backtrack`` knots and brakes harder
    (:func:`reconfiguring_start`), ``retries`` times in all."""

    fraction: float = 0.5
    floor: float = 0.02
    acceleration: float | None = None
    backtrack: int = 20
    retries: int = 8
    #: (n,) the pull's metric's diagonal (default 1: joint distance), a tuple.
    weights: tuple | None = None
    #: The torque rows' bounds of the pulled steps are pulled in by this fraction
    #: (room to brake when a row's boundary turns); the held command's last try
    #: has the full rows. 0 (default): the full rows throughout.
    margin: float = 0.0
    #: The pull's approach to gravity's bound: the rate of each gravity ratio rho
    #: (|g| / bound) the pulled command asks for is cut to (1 - |rho|) / this [s],
    #: so it slows down before the bound (whose turns the request rows could not
    #: follow at speed); None: no cut.
    gravity_time: float | None = None

    def label(self) -> str:
        if self.acceleration is not None:
            return f"braking {self.acceleration:g} rad/s^2"
        return f"braking {self.fraction:g} of the margin"

    def caps(self, task: HorizonTask, q: np.ndarray) -> np.ndarray:
        """(n,) the acceleration caps a [rad/s^2] at ``q`` [rad]."""
        n = task.problem.arm.n
        if self.acceleration is not None:
            return np.full(n, float(self.acceleration))
        if task.torque is None:
            raise ValidationError("start", self.label(), "a task with torque rows (--torque)")
        rows = knot_rows(task.problem.arm, task.torque, task.period)
        return np.maximum(rows.acceleration_caps(q, self.fraction), self.floor)

    def pull(
        self, task: HorizonTask, theta: np.ndarray, n: int, target: np.ndarray, scale: float = 1.0
    ):
        """(the point [rad] the step to knot ``n`` is pulled to, the held
        command's point) from the knots ``theta`` [: n] and ``target``, the caps
        times ``scale``."""
        T = task.period
        q = theta[n - 1]
        u_prev = (q - theta[n - 2]) / T if n >= 2 else np.zeros_like(q)
        a = scale * self.caps(task, q)
        d = np.asarray(target, dtype=float) - q
        goal = np.sign(d) * np.minimum(task.box.speed_limit, np.sqrt(2.0 * a * np.abs(d)))
        u = u_prev + np.clip(goal - u_prev, -a * T, a * T)
        if self.gravity_time is not None and task.torque is not None:
            u = self._gravity_cut(task, q, u)
        return q + T * u, q + T * u_prev

    def _gravity_cut(self, task: HorizonTask, q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``u`` [rad/s] less, per gravity row in turn, what makes its ratio rho
        approach its bound faster than (1 - |rho|) / gravity_time (along the
        row's gradient G: d|rho|/dt = sign(rho) G u)."""
        rho, G = knot_rows(task.problem.arm, task.torque, task.period).gravity(q)
        for i in np.argsort(-np.abs(rho)):
            towards = np.sign(rho[i]) * G[i]
            rate, allowed = float(towards @ u), (1.0 - abs(rho[i])) / self.gravity_time
            norm = float(towards @ towards)
            if rate > allowed and norm > 0:
                u = u - (rate - max(allowed, 0.0)) * towards / norm
        return u


@dataclass(frozen=True)
class Plan:
    """How a start heads for a family: it follows the reference run up to
    ``depart`` [s], then moves towards the family's ridge at ``target`` [s] (a
    fixed configuration) or, with ``target`` None, towards the ridge knot by knot;
    with ``braking`` (:class:`Braking`) its approach brakes in time."""

    depart: float = 0.0
    target: float | None = 1.0
    braking: Braking | None = None

    @property
    def label(self) -> str:
        aim = "ridge" if self.target is None else f"target {self.target:g} s"
        tail = "" if self.braking is None else f", {self.braking.label()}"
        return f"depart {self.depart:g} s, {aim}{tail}"


def plans(duration: float, *, cheap: bool = False, braking: bool = False) -> list[Plan]:
    """The arrival plans tried per family over a task of ``duration`` [s];
    ``braking`` (behind the servo: the task's request rows) adds each plan with
    the default :class:`Braking`."""
    if cheap:
        found = [Plan(0.0, min(1.0, duration))]
    else:
        targets = [t for t in (1.0, 3.0) if t <= duration] or [duration]
        found = [Plan(0.0, t) for t in targets]
    if braking:
        found += [dataclasses.replace(p, braking=Braking()) for p in found]
    return found


def _approach(q, target, closest: float, since: int) -> tuple[float, float, int]:
    """(|q - target| [rad], the closest so far, the steps since it last shrank by
    0.1 mrad) after the step to q: how both starts tell a stalled approach."""
    distance = float(np.linalg.norm(q - target))
    if distance < closest - 1e-4:
        return distance, distance, 0
    return distance, closest, since + 1


def reconfiguring_start(
    task: HorizonTask,
    reference: np.ndarray,
    family: Family,
    plan: Plan,
    *,
    stall_steps: int = 50,
    solver: str = "snopt",
    until_arrival: bool = False,
    braking: Braking | None = None,
    progress: Callable[[dict], None] | None = None,
) -> np.ndarray:
    """A feasible trajectory (N + 1, n) [rad] into ``family`` by ``plan`` (see
    :class:`Plan`): ``reference`` up to the departure knot, then each step
    minimises |theta_n - target_n|^2 in the tube (pulled in by
    :data:`~drake_constrained.studies.optimal.START_TUBE_MARGIN`), on the
    constraint, within the speeds and limits; once the distance has not shrunk for
    ``stall_steps`` steps, each step maximises g (the greedy step). Raises
    :class:`ValidationError` when a step cannot be solved feasibly.
    ``until_arrival``: stop there, returning the knots 0 .. arrival only (for
    :func:`estimate_start`). ``braking`` (:class:`Braking`; default the plan's):
    the approach's pull brakes in time, for the servo's request rows."""
    braking = braking if braking is not None else plan.braking
    N = task.N
    reference = np.asarray(reference, dtype=float)
    depart = min(N, max(0, int(round(plan.depart / task.period))))
    theta = np.empty((N + 1, task.problem.arm.n))
    theta[: depart + 1] = reference[: depart + 1]
    theta[0] = task.q0
    fixed = None if plan.target is None else family.at(int(round(plan.target / task.period)))
    closest, since = math.inf, 0
    reaching = True
    first = depart + 1
    if braking is not None and depart < N:
        last = _braking_approach(task, theta, depart, family, fixed, braking, stall_steps, solver)
        if until_arrival:
            return theta[: last + 1]
        first, reaching = last + 1, False
    for n in range(first, N + 1):
        theta[n] = theta[n - 1]
        target = _target(family, fixed, theta, n)
        program = WindowProgram(
            restrict(task, 0, n),
            theta[: n + 1],
            n,
            n,
            pull_to=target if reaching else None,
            tube_margin=START_TUBE_MARGIN,
        )
        q = _feasible_step(task, program, theta, n, solver, "reconfiguring")
        theta[n] = q
        if reaching:
            distance, closest, since = _approach(q, target, closest, since)
            # A moving target (the ridge) is reached when the step sits on it.
            reaching = since < stall_steps and not (fixed is None and distance < 1e-3)
            if not reaching and until_arrival:
                return theta[: n + 1]
        if progress is not None and n % 500 == 0:
            progress({"start": family.label, "plan": plan.label, "knot": n})
    return theta


def _target(family: Family, fixed, theta: np.ndarray, n: int) -> np.ndarray:
    """The step to knot ``n``'s target: ``fixed`` or the ridge at n, a joint that
    moves nothing held at theta_n-1 (it is not pulled, nor counted in the
    distance: its target is arbitrary and would only delay the greedy climb)."""
    target = fixed if fixed is not None else family.at(n)
    if family.active is not None:
        target = np.where(family.active, target, theta[n - 1])
    return target


def _braking_approach(
    task: HorizonTask,
    theta: np.ndarray,
    depart: int,
    family: Family,
    fixed,
    braking: Braking,
    stall_steps: int,
    solver: str,
) -> int:
    """The approach of :func:`reconfiguring_start` with ``braking``: fills
    ``theta`` [depart + 1 .. last] and returns last, the knot where the approach
    ended (stalled, or on a moving target's ridge). A step with no feasible
    point backs up ``braking.backtrack`` knots and takes them again with half the
    caps (the stretch up to that many knots past it), ``braking.retries`` times
    in all before the start fails (:class:`ValidationError`)."""
    N = task.N
    scale = np.ones(N + 1)
    states = {depart: (math.inf, 0)}  # (closest, since) after each knot
    retries, n = 0, depart + 1
    while n <= N:
        theta[n] = theta[n - 1]  # the step's guess
        target = _target(family, fixed, theta, n)
        try:
            pulls = braking.pull(task, theta, n, target, scale[n])
            q = _braking_step(task, theta, n, pulls, solver, braking)
        except ValidationError:
            retries += 1
            if retries > braking.retries:
                raise
            back = max(depart + 1, n - braking.backtrack)
            scale[back : n + braking.backtrack] *= 0.5
            n = back
            continue
        theta[n] = q
        closest, since = states[n - 1]
        distance, closest, since = _approach(q, target, closest, since)
        states[n] = (closest, since)
        if since >= stall_steps or (fixed is None and distance < 1e-3):
            return n
        n += 1
    return N


def estimate_start(task: HorizonTask, prefix: np.ndarray, family: Family) -> float:
    """J of a start that arrived in ``family`` at knot len(prefix) - 1 (the knots
    of ``prefix`` (M + 1, n)) and then sits on the family's ridge: the prefix's own
    trapezoid plus the ridge's values (interpolated over its grid; a lost stretch
    counts as nothing) on the rest. A ranking figure, cheaper than the whole start.
    """
    M = len(prefix) - 1
    weights = task.knot_weights()
    a_k, a_r = task.weights
    wk, wr = index_values(task, prefix)
    head = weights[: M + 1].copy()
    if M < task.N:
        head[M] = task.period * 0.5  # the junction's other half goes to the tail
    value = float(head @ (a_k * wk + a_r * wr))
    if M >= task.N:
        return value
    return value + ridge_after(task, M, family)


def estimates_from(task: HorizonTask, theta: np.ndarray, families) -> list[float]:
    """:func:`estimate_start` of the one-knot prefix ``theta`` (n,) [rad] for each
    of ``families`` (a family's ridge from theta on: staying's prediction and
    every ceiling), g(theta) computed once: the same numbers, the head T/2 g(theta)
    then each ridge's :func:`ridge_after`."""
    wk, wr = index_values(task, np.asarray(theta, dtype=float)[None, :])
    a_k, a_r = task.weights
    value = float(np.array([task.period * 0.5]) @ (a_k * wk + a_r * wr))
    if task.N == 0:
        return [value for _ in families]
    return [value + ridge_after(task, 0, family) for family in families]


def arrival_distance(theta: np.ndarray, family: Family, knot: int) -> float:
    """How far ``theta`` (n,) [rad], a start's or a journey's knot ``knot``, is
    from ``family``'s ridge there: the largest joint distance [rad] over the
    joints that move anything (``family.active``; all without it). It has arrived
    within :data:`~drake_constrained.laws.reconfigure.ARRIVAL_DISTANCE` (0.15
    rad), the controller's threshold."""
    active = family.active if family.active is not None else np.ones(theta.size, bool)
    return float(np.abs(theta - family.at(knot))[active].max())


def screening_estimate(
    task: HorizonTask, prefix: np.ndarray, family: Family, limit: float = ARRIVAL_DISTANCE
) -> tuple[float, float, bool]:
    """(the :func:`estimate_start` of a start screened up to its arrival, the
    :func:`arrival_distance` [rad] of its last knot, whether it arrived: within
    ``limit`` [rad] of the ridge, or ran to the end of the task, M = N, where the
    figure is its own J). For a start that stalled away from the ridge (the tube,
    the limits or the torque rows in the way) the figure credits a ridge it did not
    reach: an optimistic rank, which only the whole start can confirm."""
    distance = arrival_distance(prefix[-1], family, len(prefix) - 1)
    arrived = len(prefix) - 1 >= task.N or distance <= limit
    return estimate_start(task, prefix, family), distance, arrived


def ridge_after(task: HorizonTask, M: int, family: Family) -> float:
    """The ridge's part of :func:`estimate_start`: sum over knots M..N of T_n g on
    the family's ridge (its first knot's weight T/2: the junction's other half)."""
    weights = task.knot_weights()
    known = np.isfinite(family.values)
    ridge = (
        np.interp(np.arange(M, task.N + 1), family.knots[known], family.values[known])
        if known.any()
        else np.zeros(task.N + 1 - M)
    )
    tail = weights[M:].copy()
    tail[0] = task.period * 0.5
    return float(tail @ ridge)


def _solved_step(
    task: HorizonTask, program: WindowProgram, theta: np.ndarray, lo: int, n: int, solver: str
):
    """(knot ``n`` [rad] from ``program``, the last solver result): by ``solver``,
    then the other once, kept only when the knots ``theta`` [lo:n] with it are
    feasible; ``None`` for the knot when neither solution is. Whatever a solver
    says: SNOPT's "cannot be improved" often stops at a fine point, and a "success"
    can sit a tolerance outside the tube."""
    for name in (solver, "ipopt" if solver == "snopt" else "snopt"):
        x, result = program.solve(name)
        q = np.asarray(x, dtype=float).reshape(-1)
        if check_feasibility(restrict(task, lo, n), np.vstack([theta[lo:n], q])).ok:
            return q, result
    return None, result


def _unsolved(start: str, task: HorizonTask, n: int, solver: str, result) -> ValidationError:
    return ValidationError(
        "start",
        start,
        f"a start whose step {n} (t = {n * task.period:g} s) solves "
        f"({solver} code {solver_code(result)})",
    )


def _feasible_step(
    task: HorizonTask, program: WindowProgram, theta: np.ndarray, n: int, solver: str, start: str
) -> np.ndarray:
    """The step to knot ``n`` after ``theta`` [n - 1] (:func:`_solved_step`); raises
    :class:`ValidationError` (``start``: the start's name) when it has none."""
    q, result = _solved_step(task, program, theta, n - 1, n, solver)
    if q is None:
        raise _unsolved(start, task, n, solver, result)
    return q


def _braking_step(
    task: HorizonTask, theta: np.ndarray, n: int, pulls, solver: str, braking: Braking
) -> np.ndarray:
    """The step to knot ``n`` pulled to each of ``pulls`` in turn (the braking
    pull, then the held command's point; the torque rows pulled in by
    ``braking.margin``, then the held point's with the full rows), kept only
    when its rows hold, the request of the command that reaches it included
    (knots n - 2 .. n); raises :class:`ValidationError` when none does."""
    pull, held = pulls
    tries = [(pull, braking.margin), (held, braking.margin), (held, 0.0)]
    for point, margin in tries[:2] if braking.margin == 0 else tries:
        program = WindowProgram(
            restrict(task, 0, n),
            theta[: n + 1],
            n,
            n,
            pull_to=point,
            tube_margin=START_TUBE_MARGIN,
            pull_weights=braking.weights,
            torque_margin=margin,
        )
        q, result = _solved_step(task, program, theta, max(0, n - 2), n, solver)
        if q is not None:
            return q
    raise _unsolved("braking", task, n, solver, result)


def reconfigured_start(
    task: HorizonTask,
    target: np.ndarray,
    *,
    stall_steps: int = 50,
    solver: str = "snopt",
    progress: Callable[[dict], None] | None = None,
) -> np.ndarray:
    """A feasible trajectory that first moves towards ``target`` (n,) [rad] as fast as
    the tube, the constraint, the speed bound and the limits let it (each step
    minimises |theta_n - target|^2), and once that distance has not shrunk for
    ``stall_steps`` steps climbs the indices greedily (each step maximises
    a_k w_k + a_r w_r: the SQP's step without its regulariser).

    The greedy step never goes down a valley of w to reach a better basin; this one
    does, which is what the horizon optimum can do and the per-step methods cannot.
    Returns (N + 1, n) [rad].
    """
    N = task.N
    theta = np.empty((N + 1, task.problem.arm.n))
    theta[0] = task.q0
    target = np.asarray(target, dtype=float)
    closest, since = math.inf, 0
    reaching = True
    for n in range(1, N + 1):
        theta[n] = theta[n - 1]
        piece = restrict(task, 0, n)
        program = WindowProgram(
            piece,
            theta[: n + 1],
            n,
            n,
            pull_to=target if reaching else None,
            tube_margin=START_TUBE_MARGIN,
        )
        q = _feasible_step(task, program, theta, n, solver, "reconfigured")
        theta[n] = q
        if reaching:
            _, closest, since = _approach(q, target, closest, since)
            reaching = since < stall_steps
        if progress is not None and n % 200 == 0:
            progress(
                {"start": "reconfigured", "knot": n, "reaching": reaching, "wall_time_s": None}
            )
    return theta
