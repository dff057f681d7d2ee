"""controller.reconfigure's planning: the search and first decision at initialisation
(:func:`plan_reconfiguration`), and the revisits spread over control steps
(:class:`SpreadRevisit`) of the Drake shell
:class:`~drake_constrained.systems.controllers.reconfigure.Reconfiguring`.

Plain arrays and functions of them: the shell holds every result and all of a
revisit's progress in the Context (docs/reconfigure.md). It is the horizon layer's
search (the families, the tasks along the previewed path) driving the laws'
heading step and rollouts, so it sits above both.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drake_constrained.horizon.families import Family, SliceLoad, find_families
from drake_constrained.horizon.starts import (
    arrival_distance,
    estimate_start,
    estimates_from,
    ridge_after,
)
from drake_constrained.horizon.task import HorizonTask
from drake_constrained.laws import reconfigure as law
from drake_constrained.laws.reconfigure import (
    ARRIVAL_DISTANCE,
    MARGIN,
    TARGET_AFTER,
    HeadingStep,
    Prediction,
    climbing_law,
    rollout,
)
from drake_constrained.laws.step_problem import StepProblem


@dataclass(frozen=True)
class ReconfigurationPlan:
    """The search's result, held in the Context (plain arrays: it is copied with
    every cloned Context). ``start`` [s]: the search's time; ``families``: as
    :func:`find_families` found them (knots counted from ``start``);
    ``predictions``: the decision at ``start`` (one per family, ``sqp`` first: the
    stay). The times [s]: the whole search's wall and CPU (this process) time, the
    wall time of its two parts, ``find_families`` and the rollouts, and the CPU
    time of ``find_families``."""

    start: float
    theta_start: np.ndarray
    horizon_steps: int
    families: tuple[Family, ...]
    predictions: tuple[Prediction, ...]
    search_wall_time_s: float
    search_cpu_time_s: float = math.nan
    families_wall_time_s: float = math.nan
    rollouts_wall_time_s: float = math.nan
    families_cpu_time_s: float = math.nan
    #: The previewed p_d of the search's task ((horizon_steps + 1, 3) [m] in W):
    #: a revisit's task is its rest (no path evaluated inside a control step).
    p_d: np.ndarray | None = None

    def as_dict(self) -> dict:
        return {
            "start": self.start,
            "families": [f.label for f in self.families],
            "predictions": [dataclasses.asdict(p) for p in self.predictions],
            "search_wall_time_s": self.search_wall_time_s,
            "search_cpu_time_s": self.search_cpu_time_s,
            "families_wall_time_s": self.families_wall_time_s,
            "rollouts_wall_time_s": self.rollouts_wall_time_s,
            "families_cpu_time_s": self.families_cpu_time_s,
        }


def gravity_load(torque) -> SliceLoad:
    """Gravity's torque within the servo's margin, as a constraint of the search's
    slices: |tau_g(q)| <= (1 - gravity_margin) limit on each limited actuator [N m],
    tau_g and its derivative as ``torque`` (a :class:`~drake_constrained.laws.
    servo_torque.ServoTorque`) computes them for its gravity rows (from Drake's
    plant), so the ridges are configurations the step's gravity rows allow."""
    return SliceLoad(torque.gravity_and_derivative, torque.gravity_bound, [None, None, None])


def horizon_task(step_problem: StepProblem, path, start: float, theta: np.ndarray, steps: int):
    """The :class:`HorizonTask` of ``path`` (p_d(t) in W [m]) over ``steps`` periods
    from ``start`` [s], its theta_0 = ``theta`` [rad]; the controller's own tube,
    speeds and weights."""
    T = step_problem.period
    p_d = np.array([path.evaluate(start + n * T)[0] for n in range(steps + 1)])
    return task_along(step_problem, p_d, theta)


def task_along(step_problem: StepProblem, p_d: np.ndarray, theta: np.ndarray):
    """The :class:`HorizonTask` along ``p_d`` ((N + 1, 3) [m] in W, one per period)
    from theta [rad]: :func:`horizon_task` with its p_d given."""
    T = step_problem.period
    problem = dataclasses.replace(step_problem.problem, q0=np.array(theta, dtype=float))
    objective = step_problem.objective
    return HorizonTask(
        problem=problem,
        period=T,
        p_d=p_d,
        alpha=float(objective.alpha),
        weights=objective.index_weights,
        delta=float(step_problem.tube.delta),
        speed=np.asarray(step_problem.box.speed_limit, dtype=float),
        kink_branch=int(objective.kink_branch),
        objective_scale=float(objective.scale),
    )


def heading_target(task: HorizonTask, family: Family) -> tuple[np.ndarray, np.ndarray]:
    """(the configuration [rad] a journey over ``task`` heads for, the joints it
    moves): ``family``'s ridge :data:`TARGET_AFTER` s in on the joints that move
    anything (``family.active``; all without it), task.q0 on the others."""
    active = family.active if family.active is not None else np.ones(task.q0.size, bool)
    knot = min(task.N, int(round(TARGET_AFTER / task.period)))
    return np.where(active, family.at(knot), task.q0), active


def shifted(family: Family, knots: int) -> Family:
    """``family`` with its knots counted ``knots`` later (a task starting then)."""
    keep = family.knots >= knots
    return dataclasses.replace(
        family,
        knots=family.knots[keep] - knots,
        ridge=family.ridge[keep],
        values=family.values[keep],
    )


def predict(
    heading: HeadingStep,
    task: HorizonTask,
    families: tuple[Family, ...],
    current: int,
    climb=None,
    reachable: Callable[[np.ndarray], bool] | None = None,
    margin: float = MARGIN,
    servo=None,
) -> tuple[Prediction, ...]:
    """Each family's prediction over ``task`` (from its q0): ``current`` (index in
    ``families``) by staying on its ridge, every other by a rollout to its ridge
    configuration :data:`TARGET_AFTER` s in and then its ridge (module docstring).
    ``reachable(configurations)``: whether the loop can follow the controller
    through those (k, n) [rad] (behind the servo: its effort limits), else
    everywhere. ``servo``: the rollouts head as behind the servo (its torque rows
    and the rate limit, :func:`~drake_constrained.laws.reconfigure.rollout`). A
    family whose ridge alone does not beat staying by ``margin`` is not rolled out
    (``ridge below``)."""
    # Each family's ridge from theta(t) on (g there once): staying's and the ceilings.
    ceilings = estimates_from(task, task.q0, families)
    stay = ceilings[current]
    out = []
    for i, (family, ceiling) in enumerate(zip(families, ceilings, strict=True)):
        if not np.isfinite(family.values).any():
            out.append(Prediction(family.label, -math.inf, math.nan, "no ridge"))
            continue
        if i == current:
            out.append(Prediction(family.label, ceiling, 0.0))
            continue
        # Its ridge from now on is the most it could pay (the journey only costs):
        # no rollout for a family that could not pay even so.
        if ceiling <= stay + margin * abs(stay):
            out.append(Prediction(family.label, -math.inf, math.nan, "ridge below"))
            continue
        target, active = heading_target(task, family)
        try:
            journey = rollout(heading, task, target, active, climb, servo)
        except law.EffortLimited as stop:
            out.append(Prediction(family.label, -math.inf, stop.time, "effort limits"))
            continue
        if journey is None:
            out.append(Prediction(family.label, -math.inf, math.nan, "no journey"))
            continue
        arrival = (len(journey) - 1) * task.period
        if arrival_distance(journey[-1], family, len(journey) - 1) > ARRIVAL_DISTANCE:
            out.append(Prediction(family.label, -math.inf, arrival, "not arrived"))
            continue
        ridge = family.ridge[np.all(np.isfinite(family.ridge), axis=1)]
        if reachable is not None and not reachable(np.vstack([journey[::EFFORT_STRIDE], ridge])):
            out.append(Prediction(family.label, -math.inf, arrival, "effort limits"))
            continue
        value = estimate_start(task, journey, family)
        out.append(Prediction(family.label, value, arrival))
    return tuple(out)


def plan_reconfiguration(
    step_problem: StepProblem,
    heading: HeadingStep,
    path,
    start: float,
    theta: np.ndarray,
    steps: int,
    reachable: Callable[[np.ndarray], bool] | None = None,
    margin: float = MARGIN,
    servo=None,
    load: SliceLoad | None = None,
) -> ReconfigurationPlan:
    """The search at ``start`` [s] from theta [rad] over ``steps`` periods of
    ``path`` and the first decision (module docstring). ``load``: a constraint of
    the search's slices (:func:`gravity_load`: behind the servo, the families the
    servo can hold only)."""
    begin, begin_cpu = time.perf_counter(), time.process_time()
    task = horizon_task(step_problem, path, start, theta, steps)
    reference = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    # find_families' cheap mode as it is (its own restarts, ridge grid and SNOPT
    # table): on cases I and II it finds the family that pays (docs/reconfigure.md).
    families = tuple(
        find_families(
            task,
            reference,
            times=[TARGET_AFTER, 0.5 * task.N * task.period],
            cheap=True,
            load=load,
        )
    )
    found, found_cpu = time.perf_counter(), time.process_time()
    climb = climbing_law(step_problem)
    predictions = predict(heading, task, families, 0, climb, reachable, margin, servo)
    end = time.perf_counter()
    return ReconfigurationPlan(
        start=float(start),
        theta_start=np.array(theta, dtype=float),
        horizon_steps=int(steps),
        families=families,
        predictions=predictions,
        search_wall_time_s=end - begin,
        search_cpu_time_s=time.process_time() - begin_cpu,
        families_wall_time_s=found - begin,
        rollouts_wall_time_s=end - found,
        families_cpu_time_s=found_cpu - begin_cpu,
        p_d=task.p_d,
    )


#: Why a family's prediction does not count (the revisit's reason codes; 0: it counts).
REASONS = (
    "",
    "no ridge",
    "ridge below",
    "effort limits",
    "no journey",
    "not arrived",
    "ridge below a prediction",
    "cannot pay",
)
#: A family still to be rolled out.
PENDING = -1.0
#: The families a revisit's vector has room for (the search keeps at most 7).
MAX_FAMILIES = 8
#: The revisit vector: [in progress, its start time [s], the family being rolled
#: out (-1: none left)], theta at its start (n) [rad], per family (value, arrival
#: [s], reason code), then the journey's progress (laws/reconfigure.JourneyStepper).
R_ACTIVE, R_START, R_FAMILY = range(3)
R_FIXED = 3
#: Rollout steps (heading or climbing) a revisit does per control step, in the
#: ideal loop's rollouts and in those behind the servo with its torque rows (each
#: costlier: the servo's rows, the rate-limited box, the look-ahead tube). Measured
#: (docs/reconfigure.md, load ~20 on 2 cores): 16 ideal steps keep a revisit's
#: step at p99 ~5 ms CPU, under the 10 ms period, and decide ~0.5 s after the
#: revisit's start (J within 1e-3 of the whole revisit's on panda_case1, where a
#: revisit heads). Behind the servo 4 (2 while the torque-row heading step ran
#: its numpy loop): a revisit's step costs what 2 did before (~0.5 ms CPU at load
#: 4), decided in ~1.7-2.8 s instead of 3.4-5.6 s, and half as many control steps
#: carry one (~670 of 4000 on case I over 40 s, the median then a staying step's).
REVISIT_BUDGET = 16
REVISIT_BUDGET_BEHIND_SERVO = 4


def revisit_size(n: int) -> int:
    """The revisit vector's length for an arm of n joints."""
    return R_FIXED + n + 3 * MAX_FAMILIES + law.JOURNEY_FIXED + 2 * n


class SpreadRevisit:
    """The decision revisited at t_r from theta(t_r), over the rest of the preview
    with the search's families (shifted to t_r: they are ridges along the previewed
    path, not of theta), its rollouts spread over control steps. All its progress
    is the revisit vector (:func:`revisit_size`), which the caller holds in the
    Context: :meth:`begin` makes it at t_r (the stay and every ridge's ceiling:
    cheap), :meth:`advance` does at most ``budget`` rollout steps, and once
    :meth:`done`, :meth:`predictions` are those of the whole revisit at t_r (each
    journey's J summed as it goes, the same terms as ``estimate_start``'s), but
    for the families it did not need to finish (rolled out best ceiling first; a
    ceiling below a prediction made, or a journey that cannot pay, is dropped:
    the decision, the best prediction, is the whole revisit's).
    The object keeps only what is a function of the vector (the task of t_r,
    rebuilt when it is not the one cached)."""

    def __init__(self, step_problem, heading, path, reachable=None, margin=MARGIN, servo=None):
        self.step_problem, self.heading, self.path = step_problem, heading, path
        self.reachable, self.margin, self.servo = reachable, margin, servo
        self.climb = climbing_law(step_problem)
        self.n = step_problem.problem.arm.n
        self._cached = None

    def _values(self, r: np.ndarray) -> np.ndarray:
        return r[R_FIXED + self.n : R_FIXED + self.n + 3 * MAX_FAMILIES].reshape(MAX_FAMILIES, 3)

    def _journey(self, r: np.ndarray) -> np.ndarray:
        return r[R_FIXED + self.n + 3 * MAX_FAMILIES :]

    def _task(self, plan: ReconfigurationPlan, r: np.ndarray):
        """(the task from t_r, the families shifted to it); None past the preview."""
        t, theta = float(r[R_START]), r[R_FIXED : R_FIXED + self.n]
        key = (id(plan), plan.start, t, theta.tobytes())
        if self._cached is None or self._cached[0] != key:
            offset = int(round((t - plan.start) / self.step_problem.period))
            steps = plan.horizon_steps - offset
            made = None
            if steps >= 1 and plan.p_d is not None:
                task = task_along(self.step_problem, plan.p_d[offset:], theta)
            elif steps >= 1:
                task = horizon_task(self.step_problem, self.path, t, theta, steps)
            if steps >= 1:
                made = task, tuple(shifted(f, offset) for f in plan.families)
            self._cached = key, made, {}
        return self._cached[1]

    def begin(self, plan: ReconfigurationPlan, t: float, theta: np.ndarray) -> np.ndarray:
        """The revisit vector at t [s] from theta [rad]: the predictions that need
        no rollout made, the first journey started."""
        r = np.zeros(revisit_size(self.n))
        r[R_ACTIVE], r[R_START], r[R_FAMILY] = 1.0, t, -1.0
        r[R_FIXED : R_FIXED + self.n] = theta
        values = self._values(r)
        values[:] = -math.inf, math.nan, 0.0
        made = self._task(plan, r)
        if made is None:
            return r
        task, families = made
        # Staying and every ceiling: each ridge from theta(t_r), g there once.
        ceilings = estimates_from(task, task.q0, families)
        stay = ceilings[0]
        for i, (family, ceiling) in enumerate(zip(families, ceilings, strict=True)):
            if not np.isfinite(family.values).any():
                values[i] = -math.inf, math.nan, REASONS.index("no ridge")
            elif i == 0:
                values[i] = stay, 0.0, 0.0
            elif ceiling <= stay + self.margin * abs(stay):
                values[i] = -math.inf, math.nan, REASONS.index("ridge below")
            else:
                # Pending: its ceiling held in the value's place until it is rolled out.
                values[i] = ceiling, math.nan, PENDING
        return self._next_journey(plan, r)

    def _stepper(self, plan, r: np.ndarray, i: int) -> law.JourneyStepper:
        made = self._task(plan, r)
        # One stepper per family of the cached task (it holds no progress).
        steppers = self._cached[2]
        if i not in steppers:
            steppers[i] = self._make_stepper(made, i)
        return steppers[i]

    def _make_stepper(self, made, i: int) -> law.JourneyStepper:
        task, families = made
        family = families[i]
        target, active = heading_target(task, family)
        # g per knot as index_values has it (to round-off), compiled.
        score = law.IndexScore(task.problem, task.weights, task.kink_branch)

        check = None
        if self.reachable is not None:
            check = lambda q: self.reachable(q[None, :])  # noqa: E731
        return law.JourneyStepper(
            self.heading,
            task,
            target,
            active,
            self.climb,
            self.servo,
            score,
            check,
            EFFORT_STRIDE,
        )

    def _next_journey(self, plan, r: np.ndarray) -> np.ndarray:
        """Start the pending family of the highest ceiling, after dropping those
        whose ceiling does not beat a prediction already made (their journey could
        only pay less: the decision, the best prediction, is the whole revisit's
        without them)."""
        values = self._values(r)
        pending = values[:, 2] == PENDING
        made = values[~pending, 0]
        best = made.max() if made.size else -math.inf
        below = pending & (values[:, 0] <= best)
        values[below] = -math.inf, math.nan, REASONS.index("ridge below a prediction")
        pending &= ~below
        r[R_FAMILY] = -1.0
        if pending.any():
            i = int(np.argmax(np.where(pending, values[:, 0], -math.inf)))
            r[R_FAMILY] = i
            self._journey(r)[:] = self._stepper(plan, r, i).start()
        return r

    @staticmethod
    def done(r: np.ndarray) -> bool:
        return r[R_FAMILY] < 0

    def advance(self, plan: ReconfigurationPlan, r: np.ndarray, budget: float) -> np.ndarray:
        """The revisit vector after at most ``budget`` rollout steps (a copy)."""
        r = r.copy()
        while not self.done(r) and budget > 0:
            i = int(r[R_FAMILY])
            stepper = self._stepper(plan, r, i)
            progress, used = stepper.advance(self._journey(r), budget)
            budget -= used
            self._journey(r)[:] = progress
            if progress[law.PHASE] in (law.HEADING_PHASE, law.CLIMBING_PHASE):
                if not (self.bound_journeys and self._cannot_pay(plan, r, stepper, progress, i)):
                    break
                self._values(r)[i] = -math.inf, math.nan, REASONS.index("cannot pay")
            else:
                self._values(r)[i] = self._ended(plan, r, stepper, progress, i)
            r = self._next_journey(plan, r)
        return r

    #: Whether a journey under way is dropped once it cannot pay
    #: (:meth:`_cannot_pay`); an experiment may turn it off to compare.
    bound_journeys = True

    def _cannot_pay(self, plan, r, stepper, progress, i) -> bool:
        """Whether family i's journey so far, plus its ridge from here on (the most
        the rest could pay: the bound the ceiling is at the start), is no more
        than what the decision needs of it: beating staying by the margin and
        every prediction already made."""
        task, families = self._task(plan, r)
        values = self._values(r)
        stay = values[0, 0]
        made = values[(values[:, 2] != PENDING) & (np.arange(MAX_FAMILIES) != i), 0]
        bar = max(stay + self.margin * abs(stay), made.max())
        M = int(progress[law.KNOTS])
        bound = stepper.head_value(progress)
        if M < task.N:
            bound += self._ridge_tail(task, families, i, M)
        return bound <= bar

    def _ridge_tail(self, task, families, i: int, M: int) -> float:
        """:func:`~drake_constrained.horizon.starts.ridge_after` (task, M, family i)
        to round-off, from suffix sums made once per task of t_r: the bound of
        :meth:`_cannot_pay` is asked every control step of a journey, and
        ridge_after interpolates the ridge over the rest of the task each time.
        :meth:`_ended`'s value keeps ridge_after itself."""
        cache = self._cached[2]  # the task's: its steppers, and these by ("tails", i)
        tails = cache.get(("tails", i))
        if tails is None:
            family = families[i]
            known = np.isfinite(family.values)
            g = (
                np.interp(np.arange(task.N + 1), family.knots[known], family.values[known])
                if known.any()
                else np.zeros(task.N + 1)
            )
            weighted = task.knot_weights() * g
            suffix = np.cumsum(weighted[::-1])[::-1]
            # ridge_after's first knot weighs T/2 (the junction's other half).
            tails = cache["tails", i] = suffix - weighted + 0.5 * task.period * g
        return float(tails[M])

    def _ended(self, plan, r, stepper, progress, i) -> tuple[float, float, float]:
        """(value, arrival, reason) of family i's ended journey (:func:`predict`'s)."""
        task, families = self._task(plan, r)
        family = families[i]
        M = int(progress[law.KNOTS])
        arrival = M * task.period
        if progress[law.PHASE] == law.EFFORT_STOPPED:
            return -math.inf, arrival, REASONS.index("effort limits")
        if progress[law.PHASE] == law.FAILED:
            return -math.inf, math.nan, REASONS.index("no journey")
        if arrival_distance(stepper.theta(progress), family, M) > ARRIVAL_DISTANCE:
            return -math.inf, arrival, REASONS.index("not arrived")
        if self.reachable is not None:
            ridge = family.ridge[np.all(np.isfinite(family.ridge), axis=1)]
            if not (progress[law.REACHED] and self.reachable(ridge)):
                return -math.inf, arrival, REASONS.index("effort limits")
        value = stepper.head_value(progress)
        if M < task.N:
            value += ridge_after(task, M, family)
        return value, arrival, 0.0

    def predictions(self, plan: ReconfigurationPlan, r: np.ndarray) -> tuple[Prediction, ...]:
        """The finished revisit's predictions, one per family of the plan."""
        return tuple(
            Prediction(family.label, float(v), float(a), REASONS[int(code)])
            for family, (v, a, code) in zip(plan.families, self._values(r), strict=False)
        )


#: Every how many knots of a journey the effort limits are checked.
EFFORT_STRIDE = 10
