"""The starts into a configuration family (:mod:`~drake_constrained.horizon.families`):
feasible trajectories the horizon optimiser polishes.

- :func:`reconfiguring_start`: the reference run up to a departure knot, then
  each step moves towards the family (a fixed target: its ridge at the plan's
  target time; or the ridge itself, knot by knot) as fast as the tube, the
  constraint, the speed bound and the limits let it, and once that distance stops
  shrinking climbs the indices greedily (:func:`reconfigured_start`, generalised).
- :func:`plans`: the arrival plans tried per family; :func:`estimate_start`: a
  start's J once it sits on the family's ridge (a ranking figure), and
  :func:`screening_estimate`: the same only for a start that arrived (within
  0.15 rad of the ridge, the controller's threshold).
- :func:`reconfigured_start`: the `reconfigured` start of ``optimal --start``.

No file I/O here: a caller evaluates the starts where it likes (the command: on
the process pool or a Dask cluster) and polishes the promising ones with
:func:`~drake_constrained.horizon.optimiser.optimise`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.families import Family
from drake_constrained.horizon.program import START_TUBE_MARGIN, WindowProgram
from drake_constrained.horizon.task import HorizonTask, check_feasibility, index_values, restrict
from drake_constrained.laws.reconfigure import ARRIVAL_DISTANCE
from drake_constrained.solvers import solver_code


@dataclass(frozen=True)
class Plan:
    """How a start heads for a family: it follows the reference run up to
    ``depart`` [s], then moves towards the family's ridge at ``target`` [s] (a
    fixed configuration) or, with ``target`` None, towards the ridge knot by knot."""

    depart: float = 0.0
    target: float | None = 1.0

    @property
    def label(self) -> str:
        aim = "ridge" if self.target is None else f"target {self.target:g} s"
        return f"depart {self.depart:g} s, {aim}"


def plans(duration: float, *, cheap: bool = False) -> list[Plan]:
    """The arrival plans tried per family over a task of ``duration`` [s]."""
    if cheap:
        return [Plan(0.0, min(1.0, duration))]
    targets = [t for t in (1.0, 3.0) if t <= duration] or [duration]
    return [Plan(0.0, t) for t in targets]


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
    :func:`estimate_start`)."""
    N = task.N
    reference = np.asarray(reference, dtype=float)
    depart = min(N, max(0, int(round(plan.depart / task.period))))
    theta = np.empty((N + 1, task.problem.arm.n))
    theta[: depart + 1] = reference[: depart + 1]
    theta[0] = task.q0
    fixed = None if plan.target is None else family.at(int(round(plan.target / task.period)))
    closest, since = math.inf, 0
    reaching = True
    for n in range(depart + 1, N + 1):
        theta[n] = theta[n - 1]
        target = fixed if fixed is not None else family.at(n)
        if family.active is not None:
            # A joint that moves nothing is not pulled (nor counted in the distance):
            # its target is arbitrary and would only delay the greedy climb.
            target = np.where(family.active, target, theta[n - 1])
        program = WindowProgram(
            restrict(task, 0, n),
            theta[: n + 1],
            n,
            n,
            pull_to=target if reaching else None,
            tube_margin=START_TUBE_MARGIN,
        )
        q = _feasible_step(task, program, theta[n - 1], n, solver)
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
) -> tuple[float | None, float]:
    """(the :func:`estimate_start` of a start screened up to its arrival, the
    :func:`arrival_distance` [rad] of its last knot): the estimate only when the
    start arrived (within ``limit`` [rad] of the ridge), else ``None``. A start
    that stalled away from its family's ridge (the tube or the limits in the way:
    its greedy climb then goes elsewhere) is not credited with that ridge; a
    start that ran to the end of the task (M = N) is its own J whatever the
    distance."""
    distance = arrival_distance(prefix[-1], family, len(prefix) - 1)
    if len(prefix) - 1 < task.N and not distance <= limit:
        return None, distance
    return estimate_start(task, prefix, family), distance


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


def _feasible_step(
    task: HorizonTask, program: WindowProgram, previous: np.ndarray, n: int, solver: str
) -> np.ndarray:
    x, result = program.solve(solver)
    q = np.asarray(x, dtype=float).reshape(-1)
    if check_feasibility(restrict(task, n - 1, n), np.vstack([previous, q])).ok:
        return q
    # SNOPT's "cannot be improved" often stops at a fine point and a "success" can
    # sit a tolerance outside the tube: the other solver, once.
    x, result = program.solve("ipopt" if solver == "snopt" else "snopt")
    q = np.asarray(x, dtype=float).reshape(-1)
    if check_feasibility(restrict(task, n - 1, n), np.vstack([previous, q])).ok:
        return q
    raise ValidationError(
        "start",
        "reconfiguring",
        f"a start whose step {n} (t = "
        f"{n * task.period:g} s) solves ({solver} code "
        f"{solver_code(result)})",
    )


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
        x, result = program.solve(solver)
        q = x.reshape(-1)
        step = np.vstack([theta[n - 1], q])
        # Whatever the solver says, a step is kept only if it is feasible: SNOPT's
        # "cannot be improved" (41) often stops at a fine point, and a "success" can
        # sit a feasibility tolerance outside the tube; else the other solver, once.
        if not check_feasibility(restrict(task, n - 1, n), step).ok:
            x, result = program.solve("ipopt" if solver == "snopt" else "snopt")
            q = x.reshape(-1)
            step = np.vstack([theta[n - 1], q])
            if not check_feasibility(restrict(task, n - 1, n), step).ok:
                raise ValidationError(
                    "start",
                    "reconfigured",
                    f"a start whose step {n} (t = "
                    f"{n * task.period:g} s) solves ({solver} code "
                    f"{solver_code(result)})",
                )
        theta[n] = q
        if reaching:
            _, closest, since = _approach(q, target, closest, since)
            reaching = since < stall_steps
        if progress is not None and n % 200 == 0:
            progress(
                {"start": "reconfigured", "knot": n, "reaching": reaching, "wall_time_s": None}
            )
    return theta
