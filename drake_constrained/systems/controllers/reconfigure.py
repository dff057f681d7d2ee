"""The Drake shell of ``controller.reconfigure: auto`` (:mod:`~drake_constrained.laws.reconfigure`).

:class:`Reconfiguring` is mixed into the SQP's, the QP's and the kinematic shells
(the search, :func:`plan_reconfiguration`, is here: it is the horizon layer's,
above the laws). With ``reconfigure: off`` (the default) it declares nothing and
every step is the controller's own, bit for bit. With ``auto`` it declares, in the
Context:

- an abstract state holding the search's :class:`ReconfigurationPlan` (plain
  arrays), written by a Drake initialisation event (an unrestricted update: it
  reads theta(t0) from the input port and searches the previewed path);
- a discrete state, the decision: [mode (staying, heading, arrived), the family
  headed for, the closest distance to its target [rad], steps since it shrank,
  the next revisit time [s], the target's knot (counted from the search)].

So a cloned, interleaved or re-initialised Context carries its own search and
decision; the Python attributes hold only the step in progress (set by
``_update`` and cleared after it, as the base class does for the servo's
velocity).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import EventStatus

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.families import Family, find_families
from drake_constrained.horizon.starts import estimate_start
from drake_constrained.horizon.task import HorizonTask
from drake_constrained.laws import reconfigure as law
from drake_constrained.laws.problem import StepResult, StepStatus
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
    stay). The times [s]: the whole search's wall and CPU (this process) time, and
    the wall time of its two parts, ``find_families`` and the rollouts."""

    start: float
    theta_start: np.ndarray
    horizon_steps: int
    families: tuple[Family, ...]
    predictions: tuple[Prediction, ...]
    search_wall_time_s: float
    search_cpu_time_s: float = math.nan
    families_wall_time_s: float = math.nan
    rollouts_wall_time_s: float = math.nan

    def as_dict(self) -> dict:
        return {
            "start": self.start,
            "families": [f.label for f in self.families],
            "predictions": [dataclasses.asdict(p) for p in self.predictions],
            "search_wall_time_s": self.search_wall_time_s,
            "search_cpu_time_s": self.search_cpu_time_s,
            "families_wall_time_s": self.families_wall_time_s,
            "rollouts_wall_time_s": self.rollouts_wall_time_s,
        }


def horizon_task(step_problem: StepProblem, path, start: float, theta: np.ndarray, steps: int):
    """The :class:`HorizonTask` of ``path`` (p_d(t) in W [m]) over ``steps`` periods
    from ``start`` [s], its theta_0 = ``theta`` [rad]; the controller's own tube,
    speeds and weights."""
    T = step_problem.period
    problem = dataclasses.replace(step_problem.problem, q0=np.array(theta, dtype=float))
    p_d = np.array([path.evaluate(start + n * T)[0] for n in range(steps + 1)])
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


def target_of(family: Family, knot: int) -> np.ndarray:
    """The configuration [rad] a journey heads for: the ridge at ``knot``."""
    return family.at(knot)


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
    target_knot = min(task.N, int(round(TARGET_AFTER / task.period)))
    stay = estimate_start(task, task.q0[None, :], families[current])
    out = []
    for i, family in enumerate(families):
        if not np.isfinite(family.values).any():
            out.append(Prediction(family.label, -math.inf, math.nan, "no ridge"))
            continue
        if i == current:
            value = estimate_start(task, task.q0[None, :], family)
            out.append(Prediction(family.label, value, 0.0))
            continue
        # Its ridge from now on is the most it could pay (the journey only costs):
        # no rollout for a family that could not pay even so.
        ceiling = estimate_start(task, task.q0[None, :], family)
        if ceiling <= stay + margin * abs(stay):
            out.append(Prediction(family.label, -math.inf, math.nan, "ridge below"))
            continue
        active = family.active if family.active is not None else np.ones(task.q0.size, bool)
        target = np.where(active, target_of(family, target_knot), task.q0)
        try:
            journey = rollout(heading, task, target, active, climb, servo)
        except law.EffortLimited as stop:
            out.append(Prediction(family.label, -math.inf, stop.time, "effort limits"))
            continue
        if journey is None:
            out.append(Prediction(family.label, -math.inf, math.nan, "no journey"))
            continue
        arrival = (len(journey) - 1) * task.period
        if np.abs(journey[-1] - family.at(len(journey) - 1))[active].max() > ARRIVAL_DISTANCE:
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
) -> ReconfigurationPlan:
    """The search at ``start`` [s] from theta [rad] over ``steps`` periods of
    ``path`` and the first decision (module docstring)."""
    begin, begin_cpu = time.perf_counter(), time.process_time()
    task = horizon_task(step_problem, path, start, theta, steps)
    reference = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    # find_families' cheap mode as it is (its own restarts, ridge grid and SNOPT
    # table): on cases I and II it finds the family that pays (docs/reconfigure.md).
    families = tuple(
        find_families(task, reference, times=[TARGET_AFTER, 0.5 * task.N * task.period], cheap=True)
    )
    found = time.perf_counter()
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
    )


def revisit(
    plan: ReconfigurationPlan,
    step_problem: StepProblem,
    heading: HeadingStep,
    path,
    t: float,
    theta: np.ndarray,
    reachable: Callable[[np.ndarray], bool] | None = None,
    margin: float = MARGIN,
    servo=None,
) -> tuple[Prediction, ...]:
    """The decision again at ``t`` [s] from theta [rad] over the rest of the
    preview, with the families the search found (the ``sqp`` one the current)."""
    T = step_problem.period
    offset = int(round((t - plan.start) / T))
    steps = plan.horizon_steps - offset
    if steps < 1:
        return tuple(Prediction(f.label, -math.inf, math.nan) for f in plan.families)
    task = horizon_task(step_problem, path, t, theta, steps)
    families = tuple(shifted(f, offset) for f in plan.families)
    climb = climbing_law(step_problem)
    return predict(heading, task, families, 0, climb, reachable, margin, servo)


#: Every how many knots of a journey the effort limits are checked.
EFFORT_STRIDE = 10

#: The decision vector's size (module docstring).
DECISION_SIZE = 6
MODES = ("off", "auto")


def check_reconfigure(mode: str, period: float, preview: float | None) -> None:
    """Field-named ValidationErrors for the three settings."""
    if mode not in MODES:
        raise ValidationError("controller.reconfigure", mode, "'off' or 'auto'")
    if not (isinstance(period, float | int) and period > 0 and math.isfinite(period)):
        raise ValidationError("controller.reconfigure_period", period, "a period > 0 [s]")
    if preview is not None and not (preview > 0 and math.isfinite(preview)):
        raise ValidationError(
            "controller.preview", preview, "a horizon > 0 [s] or null (the whole task)"
        )


class Reconfiguring:
    """Mixin of a :class:`~.base.OptimiserSystem` (before it in the bases): the
    module docstring. The shell calls :meth:`enable_reconfigure` at the end of its
    constructor, and its ``compute`` calls :meth:`reconfigured_step` first."""

    reconfigure = "off"
    #: The relative gain a family must show (:func:`~drake_constrained.laws.
    #: reconfigure.decide`); a test may lower it to force a heading.
    reconfigure_margin = law.MARGIN
    #: A family's label to head for at the search whatever the decision says
    #: (experiments/reconfigure_behind_servo.py: what a family pays when headed
    #: for anyway); ``None``: the decision's.
    reconfigure_forced: str | None = None
    _heading = None
    _step_plan = None
    _step_decision = None

    @property
    def reconfigure_problem(self) -> StepProblem:
        """The per-step problem the heading keeps (box, tube) and whose weights the
        search uses: the optimiser's own (the kinematic shell states one)."""
        return self.step_problem

    def enable_reconfigure(self, mode: str, period: float, preview: float | None) -> None:
        check_reconfigure(mode, period, preview)
        self.reconfigure = mode
        self.reconfigure_period = float(period)
        self.preview = None if preview is None else float(preview)
        if mode == "off":
            return
        self._heading = law.HeadingStep(self.reconfigure_problem)
        self._plan_state = self.DeclareAbstractState(Value[object](None))
        self._decision_state = self.DeclareDiscreteState(DECISION_SIZE)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._search)

    @property
    def reconfigure_log(self) -> list[dict]:
        """Each search's plan and each revisit, in call order, of the runs outside
        :meth:`timed_into` (a report, like ``solve_times``: nothing reads it back;
        :func:`~drake_constrained.simulation.simulate` gets its run's in the
        summary)."""
        return self._own_times.reports

    _effort_bound = None

    def limit_efforts(self, bound: Callable[[np.ndarray], float]) -> None:
        """Behind the dynamic loop's servo: ``bound(q)`` [rad/s^2] is the rate limit
        its effort limits allow at q (:func:`~drake_constrained.systems.
        internal_loop.servo_acceleration_bound`). A family is headed for only if
        that stays >= the controller's own rate limit on the journey and the
        family's ridge (the limit was derived at theta(0) only). A setting made
        before the diagram is built."""
        self._effort_bound = bound

    def _reachable(self, configurations: np.ndarray) -> bool:
        a_max = self.reconfigure_problem.box.acceleration_bound
        return all(self._effort_bound(q) >= a_max for q in configurations)

    def _reachability(self):
        # With the servo's torque rows the rollouts model the effort limits
        # themselves (_servo_model): no refusal by the rate limit at theta(0).
        if self._effort_bound is None or self._servo_model() is not None:
            return None
        return self._reachable

    #: Behind the servo with its torque rows: head within them and decide by
    #: rollouts that model them (else the ``effort limits`` refusal). A test or
    #: experiment may turn it off to compare.
    reconfigure_torque_rows = True

    def _servo_torque(self):
        """The law's :class:`~drake_constrained.laws.servo_torque.ServoTorque`
        (behind Drake's servo with ``limit_torque``), or ``None``."""
        if not self.reconfigure_torque_rows:
            return None
        return getattr(getattr(self, "law", None), "servo_torque", None)

    def _servo_model(self):
        torque = self._servo_torque()
        if torque is None:
            return None
        problem = self.reconfigure_problem
        return torque, float(problem.box.acceleration_bound), problem.tube

    def _search(self, context, state):
        if self.path_preview is None:
            raise ValidationError(
                "controller.reconfigure", "auto", "off outside a diagram with a path preview"
            )
        t = context.get_time()
        theta = np.array(self.theta_input.Eval(context), dtype=float)
        remaining = self.task_duration - t
        horizon = remaining if self.preview is None else min(self.preview, remaining)
        steps = max(1, int(round(horizon / self.period)))
        plan = plan_reconfiguration(
            self.reconfigure_problem,
            self._heading,
            self.path_preview,
            t,
            theta,
            steps,
            self._reachability(),
            self.reconfigure_margin,
            self._servo_model(),
        )
        choice = law.decide(plan.predictions, 0, self.reconfigure_margin)
        labels = [f.label for f in plan.families]
        if self.reconfigure_forced in labels:
            choice = labels.index(self.reconfigure_forced)
        decision = self._fresh_decision(t, 0)
        if choice != 0:
            decision[:2] = law.HEADING, choice
        state.get_mutable_abstract_state(self._plan_state).set_value(plan)
        state.get_mutable_discrete_state().get_mutable_vector(self._decision_state).SetFromVector(
            decision
        )
        self._report({**plan.as_dict(), "choice": plan.families[choice].label})
        return EventStatus.Succeeded()

    def _fresh_decision(self, t: float, offset: int) -> np.ndarray:
        target_knot = offset + int(round(law.TARGET_AFTER / self.period))
        return np.array([law.STAYING, 0.0, math.inf, 0.0, t + self.reconfigure_period, target_knot])

    def _update(self, context, discrete_state):
        if self._heading is None:
            return super()._update(context, discrete_state)
        self._step_plan = context.get_abstract_state(self._plan_state).get_value()
        self._step_decision = context.get_discrete_state(self._decision_state).value().copy()
        super()._update(context, discrete_state)
        discrete_state.get_mutable_vector(self._decision_state).SetFromVector(self._step_decision)
        self._step_plan = self._step_decision = None

    def reconfigured_step(self, t, theta, p_d_next, p_d_dot, previous) -> StepResult | None:
        """The heading step when the decision says so, else ``None`` (the
        controller's own step); revisits the decision when it is due."""
        plan, d = self._step_plan, self._step_decision
        if plan is None:
            return None
        if d[0] == law.STAYING and t >= d[4] - 1e-9:
            begin = time.process_time()
            predictions = revisit(
                plan,
                self.reconfigure_problem,
                self._heading,
                self.path_preview,
                t,
                theta,
                self._reachability(),
                self.reconfigure_margin,
                self._servo_model(),
            )
            offset = int(round((t - plan.start) / self.period))
            choice = law.decide(predictions, 0, self.reconfigure_margin)
            d[:] = self._fresh_decision(t, offset)
            if choice != 0:
                d[:2] = law.HEADING, choice
            self._report(
                {
                    "revisit": t,
                    "choice": plan.families[choice].label,
                    "predictions": [p.value for p in predictions],
                    # Inside this one control step: the real-time spike it costs.
                    "revisit_cpu_time_s": time.process_time() - begin,
                }
            )
        if d[0] != law.HEADING:
            return None
        family = plan.families[int(d[1])]
        active = family.active if family.active is not None else np.ones(theta.size, bool)
        target = np.where(active, family.at(int(d[5])), theta)
        distance = float(np.linalg.norm((theta - target)[active]))
        if distance < d[2] - 1e-4:
            d[2], d[3] = distance, 0.0
        else:
            d[3] += 1.0
        if d[3] >= law.STALL_STEPS:
            d[0] = law.ARRIVED
            return None
        theta_0, T = self.predicted_step(theta, previous)
        lower, upper, _ = self.reconfigure_problem.box.bounds(theta_0, T, previous)
        p_e0 = self.problem.kinematics.at(theta_0).p_WE
        tube = self.reconfigure_problem.tube.position_bounds(p_e0, p_d_next, p_d_dot, T)
        box = (lower, upper)
        torque = self._servo_torque()
        if torque is None:
            x = self._heading.step(theta_0, T, target, active, tube, box)
        else:
            # The servo's v_1: predicted_step moved theta by lead v_1.
            lead = self.reconfigure_problem.box.lead
            rows = torque.rows_for(theta, (theta_0 - theta) / lead, theta_0, T)
            # Gravity's rows are kept: a heading that only the relaxed rows allow
            # goes where gravity takes the limits; the controller's own step then.
            x = self._heading.step(theta_0, T, target, active, tube, box, rows)
        if x is None:
            return None
        return StepResult(x, StepStatus.OK, 0)
