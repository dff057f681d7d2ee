"""The QP law behind Drake's servo: the effort limits in its program and the retries
of a step they leave empty (a part of :class:`~drake_constrained.laws.qp.QpLaw`).

:meth:`QpBehindServo.limit_torque` adds the servo's request and gravity's load
(:mod:`~drake_constrained.laws.servo_torque`) as daqp rows of the compiled
``plane``/``point`` step; :meth:`QpBehindServo._behind_servo_retries` solves an
empty step again without gravity's rows, then without the rate limit, then falls
back to the closest approach (:func:`~drake_constrained.laws.fallback.
tracking_fallback`) within the rate-limited box (docs/optimisers_behind_servo.md).
Units: rad, rad/s, m, N m.
"""

from __future__ import annotations

import numpy as np

from drake_constrained.laws.fallback import tracking_fallback
from drake_constrained.laws.problem import StepStatus
from drake_constrained.laws.servo_torque import ServoTorque, TorqueRows


class QpBehindServo:
    """What :class:`~drake_constrained.laws.qp.QpLaw` does behind the servo only."""

    #: The servo's torque rows (:meth:`limit_torque`), or ``None``.
    servo_torque: ServoTorque | None = None
    _torque_rows: TorqueRows | None = None  # this step's

    def limit_torque(self, torque: ServoTorque) -> None:
        """Bound the servo's predicted request within its effort limits in every
        step's QP (:mod:`~drake_constrained.laws.servo_torque`: linear rows on x,
        daqp's general rows; the compiled ``plane``/``point`` path only); behind the
        servo only (after :meth:`behind_servo`), a setting made before a run."""
        if not self._behind_servo:
            raise ValueError("limit_torque needs behind_servo first (the servo's lead)")
        if self._terms is not None:
            self.servo_torque = torque
            self._torque_sense = np.concatenate(
                [self._dense_sense, np.zeros(torque.size, dtype=np.int32)]
            )

    def _behind_servo_retries(self, step, solve_in, theta_0, T, p_d_next, previous, kinematic):
        """A step left empty behind the servo: again without gravity's rows, then
        without the rate limit (the torque rows bound the change of command), then
        the closest approach within the torque rows and the box, or without them
        (:func:`~drake_constrained.laws.fallback.tracking_fallback`); ``solve_in(lo,
        hi)`` solves the step in that box, which it keeps in the buffers;
        ``kinematic`` = (theta, p_d, p_d_dot), the last resort's inputs."""
        n = self.problem.arm.n
        lower, upper = self._dense_lower, self._dense_upper
        box = lower[:n].copy(), upper[:n].copy()  # rate-limited: the fallback's
        if self._relax_gravity():
            step = solve_in(*box)
            if step.status is not StepStatus.FALLBACK:
                return step._replace(status=StepStatus.RETRIED)
        if self._torque_rows is not None:
            # The rate limit is a constant bound from theta(0); the torque rows are
            # the servo's limits where the arm is: without the former, once.
            step = solve_in(*self.step_problem.box.braking_bounds(theta_0, T))
            if step.status is not StepStatus.FALLBACK:
                return step._replace(status=StepStatus.RETRIED)
            lower[:n], upper[:n] = box
        # Behind the servo (laws/fallback.py): keep the constraint and the box.
        start = np.zeros(n) if previous is None else previous
        command = None
        if self._torque_rows is not None:
            command = tracking_fallback(
                self.problem, theta_0, T, p_d_next, start, *box, self._torque_rows
            )
        if command is None:
            command = tracking_fallback(self.problem, theta_0, T, p_d_next, start, *box)
        if command is not None:
            return step._replace(theta_dot=command)
        if self._torque_rows is None:
            return step  # its kinematic command, within this box
        # The kinematic command, within the rate-limited box (not the retry's).
        return self._fall_back(*kinematic, *box, step.solver_code)

    def _relax_gravity(self) -> bool:
        """This step's torque rows without gravity's (:meth:`~drake_constrained.laws.
        servo_torque.TorqueRows.without_gravity`); whether there were any to drop."""
        rows = self._torque_rows
        if rows is None or not rows.has_gravity:
            return False
        self._torque_rows = rows.without_gravity()
        return True
