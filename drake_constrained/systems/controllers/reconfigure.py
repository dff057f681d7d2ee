"""The Drake shell of ``controller.reconfigure: auto`` (:mod:`~drake_constrained.laws.reconfigure`).

:class:`Reconfiguring` is mixed into the SQP's, the QP's and the kinematic shells
(the search and the revisits, :mod:`~drake_constrained.systems.controllers.
reconfigure_plan`, are the horizon layer's, above the laws). With
``reconfigure: off`` (the default) it declares nothing and every step is the
controller's own, bit for bit. With ``auto`` it declares, in the Context:

- an abstract state holding the search's :class:`~.reconfigure_plan.ReconfigurationPlan` (plain
  arrays), written by a Drake initialisation event (an unrestricted update: it
  reads theta(t0) from the input port and searches the previewed path);
- a discrete state, the decision: [mode (staying, heading, arrived), the family
  headed for, the closest distance to its target [rad], steps since it shrank,
  the next revisit time [s], the target's knot (counted from the search)];
- a discrete state, the revisit in progress (:class:`~drake_constrained.systems.
  controllers.reconfigure_plan.SpreadRevisit`: its start, the predictions made so
  far, the journey being rolled out), advanced a bounded slice per control step.

So a cloned, interleaved or re-initialised Context carries its own search and
decision; the Python attributes hold only the step in progress (set by
``_update`` and cleared after it, as the base class does for the servo's
velocity).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import EventStatus

from drake_constrained.errors import ValidationError
from drake_constrained.laws import reconfigure as law
from drake_constrained.laws.problem import StepResult, StepStatus
from drake_constrained.laws.step_problem import StepProblem
from drake_constrained.systems.controllers.reconfigure_plan import (
    R_ACTIVE,
    R_START,
    REVISIT_BUDGET,
    REVISIT_BUDGET_BEHIND_SERVO,
    ReconfigurationPlan,
    SpreadRevisit,
    gravity_load,
    plan_reconfiguration,
    revisit_size,
)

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


#: The shells' keywords of the three settings (``controller.reconfigure``,
#: ``controller.reconfigure_period``, ``controller.preview``), read by
#: :meth:`Reconfiguring.enable_reconfigure`.
RECONFIGURE_KEYWORDS = ("reconfigure", "reconfigure_period", "preview")


def take_reconfigure(keywords: dict) -> dict:
    """The reconfigure settings among a shell's ``keywords``, removed from it (the
    rest are the per-step problem's): what :meth:`Reconfiguring.enable_reconfigure`
    takes as keywords."""
    return {key: keywords.pop(key) for key in RECONFIGURE_KEYWORDS if key in keywords}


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

    def enable_reconfigure(
        self,
        reconfigure: str = "off",
        reconfigure_period: float = 10.0,
        preview: float | None = None,
    ) -> None:
        """The three settings (``controller.reconfigure`` [off|auto],
        ``reconfigure_period`` [s], ``preview`` [s] or ``None``), checked; ``auto``
        declares the Context's states (module docstring)."""
        mode, period = reconfigure, reconfigure_period
        check_reconfigure(mode, period, preview)
        self.reconfigure = mode
        self.reconfigure_period = float(period)
        self.preview = None if preview is None else float(preview)
        if mode == "off":
            return
        self._heading = law.HeadingStep(self.reconfigure_problem)
        self._plan_state = self.DeclareAbstractState(Value[object](None))
        self._decision_state = self.DeclareDiscreteState(DECISION_SIZE)
        self._revisit_state = self.DeclareDiscreteState(revisit_size(self.problem.arm.n))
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

    #: Behind the servo with its torque rows: search only the families whose
    #: ridges gravity leaves within the rows' margin (:func:`~.reconfigure_plan.
    #: gravity_load`). A test or experiment may turn it off to compare.
    reconfigure_gravity_search = True

    def _search_load(self):
        torque = self._servo_torque()
        if torque is None or not self.reconfigure_gravity_search:
            return None
        return gravity_load(torque)

    def _servo_model(self):
        """The rollouts' model of the servo (``None``: not behind it with torque
        rows): (its :class:`~drake_constrained.laws.servo_torque.ServoTorque` with
        the request within :data:`~drake_constrained.laws.reconfigure.
        ROLLOUT_TORQUE_MARGIN`, the rate limit a_max [rad/s^2], the look-ahead
        tube). The controller's own heading steps keep the law's rows."""
        torque = self._servo_torque()
        if torque is None:
            return None
        if self._rollout_torque is None or self._rollout_torque[0] is not torque:
            self._rollout_torque = torque, torque.with_margin(law.ROLLOUT_TORQUE_MARGIN)
        problem = self.reconfigure_problem
        return self._rollout_torque[1], float(problem.box.acceleration_bound), problem.tube

    _rollout_torque = None

    def search_plan(self, t: float, theta: np.ndarray, steps: int) -> ReconfigurationPlan:
        """The search the initialisation event runs, from ``theta`` [rad] at ``t`` [s]
        over ``steps`` control steps of the previewed path: this controller's families,
        rollouts and predictions (behind the servo, within its torque rows and
        gravity's margin). Public for the experiments that study the search."""
        return plan_reconfiguration(
            self.reconfigure_problem,
            self._heading,
            self.path_preview,
            t,
            theta,
            steps,
            self._reachability(),
            self.reconfigure_margin,
            self._servo_model(),
            self._search_load(),
        )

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
        plan = self.search_plan(t, theta, steps)
        choice = law.decide(plan.predictions, 0, self.reconfigure_margin)
        labels = [f.label for f in plan.families]
        if self.reconfigure_forced in labels:
            choice = labels.index(self.reconfigure_forced)
        decision = self._fresh_decision(t, 0)
        if choice != 0:
            decision[:2] = law.HEADING, choice
        state.get_mutable_abstract_state(self._plan_state).set_value(plan)
        discrete = state.get_mutable_discrete_state()
        discrete.get_mutable_vector(self._decision_state).SetFromVector(decision)
        # No revisit under way (a re-initialised Context may hold one).
        discrete.get_mutable_vector(self._revisit_state).SetZero()
        self._report({**plan.as_dict(), "choice": plan.families[choice].label})
        return EventStatus.Succeeded()

    def _fresh_decision(self, t: float, offset: int) -> np.ndarray:
        target_knot = offset + int(round(law.TARGET_AFTER / self.period))
        return np.array([law.STAYING, 0.0, math.inf, 0.0, t + self.reconfigure_period, target_knot])

    def _update(self, context, discrete_state):
        if self._heading is None:
            return super()._update(context, discrete_state)
        # The decision and revisit vectors as views into the Context (read only),
        # copied, the plan read and both written back only by a step that goes
        # past the staying test (:meth:`_touch`): Drake's discrete update starts
        # ``discrete_state`` at the Context's values, so a step that changes
        # neither leaves them as they are (a staying step: ~6 us of pybind calls
        # and copies fewer).
        values = context.get_discrete_state()
        self._step_context = context
        self._step_decision = values.get_value(self._decision_state)
        self._step_revisit = values.get_value(self._revisit_state)
        self._step_touched = False
        super()._update(context, discrete_state)
        if self._step_touched:
            discrete_state.set_value(self._decision_state, self._step_decision)
            discrete_state.set_value(self._revisit_state, self._step_revisit)
        self._step_context = self._step_plan = None
        self._step_decision = self._step_revisit = None

    _step_context = None
    _step_touched = False

    def _touch(self) -> np.ndarray:
        """This step's own copies of the decision and revisit vectors (written back
        after it) and the plan; returns the decision."""
        self._step_decision = self._step_decision.copy()
        self._step_revisit = self._step_revisit.copy()
        self._step_plan = self._step_context.get_abstract_state(self._plan_state).get_value()
        self._step_touched = True
        return self._step_decision

    #: Rollout steps a revisit does per control step; ``None``:
    #: :data:`~.reconfigure_plan.REVISIT_BUDGET`, or behind the servo with its
    #: torque rows :data:`~.reconfigure_plan.REVISIT_BUDGET_BEHIND_SERVO`. A test
    #: or experiment may set it (``math.inf``: the whole revisit in its first step).
    revisit_budget: float | None = None

    def _revisit_budget(self) -> float:
        if self.revisit_budget is not None:
            return self.revisit_budget
        return REVISIT_BUDGET if self._servo_model() is None else REVISIT_BUDGET_BEHIND_SERVO

    _step_revisit = None
    _spread = None

    def _spread_revisit(self) -> SpreadRevisit:
        if self._spread is None:
            self._spread = SpreadRevisit(
                self.reconfigure_problem,
                self._heading,
                self.path_preview,
                self._reachability(),
                self.reconfigure_margin,
                self._servo_model(),
            )
        return self._spread

    def _revisit_slice(self, plan, d: np.ndarray, t: float, theta: np.ndarray) -> None:
        """One control step's share of a revisit (while staying): it starts when
        due (from this step's theta), does :attr:`revisit_budget` rollout steps,
        and once its last journey has ended decides (``d`` updated in place)."""
        r = self._step_revisit
        spread = self._spread_revisit()
        if not r[R_ACTIVE]:
            if t < d[4] - 1e-9:
                return
            r = spread.begin(plan, t, theta)
        r = spread.advance(plan, r, self._revisit_budget())
        if not spread.done(r):
            self._step_revisit[:] = r
            return
        predictions = spread.predictions(plan, r)
        start = float(r[R_START])
        self._step_revisit[:] = 0.0
        # Decided now, from the predictions of t_r: the heading starts from this
        # step's theta for the ridge TARGET_AFTER s ahead of now.
        offset = int(round((t - plan.start) / self.period))
        choice = law.decide(predictions, 0, self.reconfigure_margin)
        d[:] = self._fresh_decision(t, offset)
        d[4] = start + self.reconfigure_period
        if choice != 0:
            d[:2] = law.HEADING, choice
        self._report(
            {
                "revisit": start,
                "decided_at": t,
                "choice": plan.families[choice].label,
                "predictions": [p.value for p in predictions],
                "reasons": [p.reason for p in predictions],
            }
        )

    def reconfigured_step(self, t, theta, p_d_next, p_d_dot, previous) -> StepResult | None:
        """The heading step when the decision says so, else ``None`` (the
        controller's own step); revisits the decision when it is due."""
        d = self._step_decision
        if d is None:
            return None
        mode = float(d[0])
        if mode == law.STAYING:
            # Most staying steps: no revisit under way nor due (the slice's own test).
            if not self._step_revisit[R_ACTIVE] and t < float(d[4]) - 1e-9:
                return None
            d = self._touch()
            self._revisit_slice(self._step_plan, d, t, theta)
            mode = float(d[0])
            if mode != law.HEADING:
                return None
        elif mode != law.HEADING:
            return None  # arrived: the choice is final, nothing changes
        else:
            d = self._touch()
        plan = self._step_plan
        ridge, active, where = self._heading_target(plan, int(d[1]), int(d[5]))
        problem = self.reconfigure_problem
        if self._plain_heading(problem):
            # The ideal loop's heading by one compiled call (the same step as below).
            x, distance = self._heading.plain_step(
                theta, problem.box, ridge, active, p_d_next, problem.tube.delta, previous
            )
            if not self._heading_on(d, distance):
                return None
            return None if x is None else StepResult(x, StepStatus.OK, 0)
        # The target: the ridge on the joints that move anything, theta elsewhere.
        target = theta.copy()
        target[where] = ridge[where]
        gap = theta[where] - ridge[where]
        if not self._heading_on(d, math.sqrt(float(gap @ gap))):
            return None
        theta_0, T = self.predicted_step(theta, previous)
        box = self._heading_box(problem.box, theta_0, T, previous)
        tube = problem.tube
        # The plain tube needs no p_e(theta_0) (its look-ahead does).
        p_e0 = self.problem.kinematics.at(theta_0).p_WE if tube.lookahead > 0.0 else None
        tube_bounds = tube.position_bounds(p_e0, p_d_next, p_d_dot, T)
        torque = self._servo_torque()
        if torque is None:
            x = self._heading.step(theta_0, T, target, active, tube_bounds, box, guess=previous)
        else:
            # The servo's v_1: predicted_step moved theta by lead v_1.
            rows = torque.rows_for(theta, (theta_0 - theta) / problem.box.lead, theta_0, T)
            # Gravity's rows are kept: a heading that only the relaxed rows allow
            # goes where gravity takes the limits; the controller's own step then.
            x = self._heading.step(
                theta_0, T, target, active, tube_bounds, box, rows, guess=previous
            )
        if x is None:
            return None
        return StepResult(x, StepStatus.OK, 0)

    @staticmethod
    def _heading_on(d: np.ndarray, distance: float) -> bool:
        """The decision ``d`` after a heading step's ``distance`` [rad] to its target
        (in place): whether the heading goes on (else it has arrived: stalled for
        :data:`~drake_constrained.laws.reconfigure.STALL_STEPS` steps)."""
        if distance < d[2] - 1e-4:
            d[2], d[3] = distance, 0.0
        else:
            d[3] += 1.0
        if d[3] >= law.STALL_STEPS:
            d[0] = law.ARRIVED
            return False
        return True

    def _plain_heading(self, problem) -> bool:
        """Whether this step's heading is the ideal loop's plain one (no servo lag,
        no rate limit, no look-ahead, no torque rows), compiled end to end."""
        return (
            self._heading.compiled
            and self.servo_lag is None
            and problem.tube.lookahead == 0.0
            and math.isinf(problem.box.acceleration_bound)
            and self._servo_torque() is None
        )

    _targets = None

    def _heading_target(self, plan, family: int, knot: int):
        """(the ridge configuration [rad] headed for, the active mask, its indices)
        of ``family`` at ``knot`` of ``plan``: a function of the Context's plan and
        decision, kept for the plan object it was made from (held, so never
        confused with a later one)."""
        cached = self._targets
        if cached is None or cached[0] is not plan or cached[1] != (family, knot):
            chosen = plan.families[family]
            n = plan.theta_start.size
            active = chosen.active if chosen.active is not None else np.ones(n, bool)
            ridge = np.asarray(chosen.at(knot), dtype=float)
            cached = self._targets = plan, (family, knot), (ridge, active, np.flatnonzero(active))
        return cached[2]

    def _heading_box(self, box, theta_0, T, previous):
        """The step box (lower, upper) [rad/s]: :meth:`StepBox.bounds`, by its one
        compiled call where it is the plain box over T (the same numbers)."""
        if not box.rate_limited and T == box.period:
            lower, upper = np.empty(theta_0.size), np.empty(theta_0.size)
            box.bounds_into(theta_0, lower, upper)
            return lower, upper
        lower, upper, _ = box.bounds(theta_0, T, previous)
        return lower, upper
