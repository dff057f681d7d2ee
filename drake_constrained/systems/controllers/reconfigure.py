"""The Drake shell of ``controller.reconfigure: auto`` (:mod:`~drake_constrained.laws.reconfigure`).

:class:`Reconfiguring` is mixed into the SQP's and the QP's shells. With
``reconfigure: off`` (the default) it declares nothing and every step is the
controller's own, bit for bit. With ``auto`` it declares, in the Context:

- an abstract state holding the search's
  :class:`~drake_constrained.laws.reconfigure.ReconfigurationPlan` (plain arrays),
  written by a Drake initialisation event (an unrestricted update: it reads
  theta(t0) from the input port and searches the previewed path);
- a discrete state, the decision: [mode (staying, heading, arrived), the family
  headed for, the closest distance to its target [rad], steps since it shrank,
  the next revisit time [s], the target's knot (counted from the search)].

So a cloned, interleaved or re-initialised Context carries its own search and
decision; the Python attributes hold only the step in progress (set by
``_update`` and cleared after it, as the base class does for the servo's
velocity).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import EventStatus

from drake_constrained.errors import ValidationError
from drake_constrained.laws import reconfigure as law
from drake_constrained.laws.problem import StepResult, StepStatus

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
    _heading = None
    _step_plan = None
    _step_decision = None

    def enable_reconfigure(self, mode: str, period: float, preview: float | None) -> None:
        check_reconfigure(mode, period, preview)
        self.reconfigure = mode
        self.reconfigure_period = float(period)
        self.preview = None if preview is None else float(preview)
        if mode == "off":
            return
        self._heading = law.HeadingStep(self.step_problem)
        self._plan_state = self.DeclareAbstractState(Value[object](None))
        self._decision_state = self.DeclareDiscreteState(DECISION_SIZE)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._search)
        #: Each search's plan, in call order (a side channel for reports, like
        #: ``solve_times``: nothing reads it back).
        self.reconfigure_log: list[dict] = []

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
        plan = law.plan_reconfiguration(
            self.step_problem, self._heading, self.path_preview, t, theta, steps
        )
        choice = law.decide(plan.predictions, 0)
        decision = self._fresh_decision(t, 0)
        if choice != 0:
            decision[:2] = law.HEADING, choice
        state.get_mutable_abstract_state(self._plan_state).set_value(plan)
        state.get_mutable_discrete_state().get_mutable_vector(self._decision_state).SetFromVector(
            decision
        )
        self.reconfigure_log.append({**plan.as_dict(), "choice": plan.families[choice].label})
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
            predictions = law.revisit(
                plan, self.step_problem, self._heading, self.path_preview, t, theta
            )
            offset = int(round((t - plan.start) / self.period))
            choice = law.decide(predictions, 0)
            d[:] = self._fresh_decision(t, offset)
            if choice != 0:
                d[:2] = law.HEADING, choice
            self.reconfigure_log.append(
                {
                    "revisit": t,
                    "choice": plan.families[choice].label,
                    "predictions": [p.value for p in predictions],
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
        lower, upper, _ = self.step_problem.box.bounds(theta_0, T, previous)
        p_e0 = self.problem.kinematics.at(theta_0).p_WE
        tube = self.step_problem.tube.position_bounds(p_e0, p_d_next, p_d_dot, T)
        x = self._heading.step(theta_0, T, target, active, tube, (lower, upper))
        if x is None:
            return None
        return StepResult(x, StepStatus.OK, 0)
