"""The kinematic controller: the Drake shell of :mod:`drake_constrained.laws.kinematic`.

The law (eqs. 22-32 through the constrained Jacobian, and the ``bounded``
null-space law, stable at any gain: ``docs/kinematic_stability.md``) is a function
of the problem, the inputs and :class:`~drake_constrained.laws.kinematic.
KinematicLaw`; this system holds its ports, its tunable gains K_k and K_r and,
behind a torque-limited velocity servo, the servo whose velocity error the
``bounded`` law feeds forward (:meth:`KinematicController.feed_forward_servo`).

Gains: K_p [1/s] (3 diagonal entries), K_k and K_r [rad/s per m^3/rad].
"""

from __future__ import annotations

import operator

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws import kinematic as law
from drake_constrained.laws.kinematic import (
    NULL_SPACE_LAWS,
    PAPER_KP,
    KinematicLaw,
)
from drake_constrained.laws.problem import ControlProblem, StepResult, check_gains
from drake_constrained.laws.problem import speed_limit as joint_speed_limit
from drake_constrained.laws.step_problem import StepObjective, StepProblem
from drake_constrained.systems.controllers.base import BuiltFromSettings, ControllerSystem
from drake_constrained.systems.controllers.reconfigure import Reconfiguring

#: The tube [m] per axis the ``bounded`` law keeps while heading for a family
#: (``controller.reconfigure: auto``; the issue's 1 mm for kinematic control).
HEADING_TUBE = 1e-3


class KinematicController(Reconfiguring, BuiltFromSettings, ControllerSystem):
    """The paper's kinematic controller, one update every ``period`` T [s]."""

    settings_kind = "kinematic"

    def __init__(
        self,
        problem: ControlProblem,
        period: float,
        *,
        K_p=PAPER_KP,
        K_k: float = 0.0,
        K_r: float = 0.0,
        kink_branch: int = 1,
        null_space: str = "gradient",
        velocity_bound: float = 0.5,
        acceleration_bound: float = np.inf,
        reconfigure: str = "off",
        reconfigure_period: float = 10.0,
        preview: float | None = None,
        name: str = "kinematic_controller",
    ):
        super().__init__(problem, period, name)
        K_p = check_gains(K_p)
        for field, value in (("K_k", K_k), ("K_r", K_r)):
            if not (np.isfinite(value) and value >= 0):
                raise ValidationError(field, value, "a gain >= 0")
        self.K_p = K_p
        self.K_k = float(K_k)
        self.K_r = float(K_r)
        self.kink_branch = kink_branch
        if null_space not in NULL_SPACE_LAWS:
            raise ValidationError("null_space", null_space, f"one of {list(NULL_SPACE_LAWS)}")
        self.null_space = null_space
        #: |theta_dot_i| bound of the ``bounded`` law [rad/s], per joint.
        self._speed_limit = joint_speed_limit(problem.arm, velocity_bound)
        if not (acceleration_bound > 0):  # also NaN
            raise ValidationError(
                "acceleration_bound", acceleration_bound, "a bound > 0 [rad/s^2] (inf: none)"
            )
        #: Per-joint bound on the change of the ``bounded`` law's null-space motion
        #: per step, divided by T [rad/s^2] (inf: none).
        self.acceleration_bound = float(acceleration_bound)
        #: (K_v [1/s], dt [s]) of the velocity servo whose error the ``bounded`` law
        #: feeds forward (:meth:`feed_forward_servo`), or ``None`` (no error: the
        #: ideal loop).
        self.servo: tuple[float, float] | None = None
        #: Whether that servo compensates C(q, v) v itself (no Coriolis error).
        self.servo_compensates_coriolis = True
        self._scratch = law.BiasScratch()  # a plant Context for the servo's bias terms
        #: Run the law's step as one compiled call where it applies (``plane``,
        #: ``point``; not behind the ``dynamic-python`` servo:
        #: :func:`~drake_constrained.laws.kinematic.compiled_applies`); ``False``:
        #: the numpy path, the reference.
        self.compiled = True
        self.K_k_input = self.declare_gain_input("K_k")
        self.K_r_input = self.declare_gain_input("K_r")
        self._reconfigure_problem = None
        if reconfigure != "off":
            self._reconfigure_problem = self._heading_problem(reconfigure)
        # controller.reconfigure (systems/controllers/reconfigure.py): off declares nothing.
        self.enable_reconfigure(reconfigure, reconfigure_period, preview)

    def _heading_problem(self, mode: str) -> StepProblem:
        """What ``reconfigure: auto`` keeps while heading and searches with: the
        bounded law's speed box and rate limit, a tube of :data:`HEADING_TUBE` (the
        law tracks by feedback, the tube the issue allows it), and the weights the
        null-space ascent climbs, (K_k, K_r) normalised (the gains as built: a gain
        changed from its port later does not move the search)."""
        if self.null_space != "bounded":
            raise ValidationError(
                "controller.reconfigure", mode, "off unless controller.null_space is 'bounded'"
            )
        if self.K_k + self.K_r <= 0:
            raise ValidationError(
                "controller.reconfigure", mode, "off with K_k = K_r = 0 (no index is climbed)"
            )
        return StepProblem.create(
            self.problem,
            self.period,
            self._speed_limit,
            HEADING_TUBE,
            StepObjective(self.K_k / (self.K_k + self.K_r), kink_branch=int(self.kink_branch)),
            self.acceleration_bound,
        )

    @property
    def reconfigure_problem(self) -> StepProblem:
        return self._reconfigure_problem

    def set_gain(self, name: str, value: float) -> None:
        """``K_k`` or ``K_r`` (>= 0), from the next step on."""
        if name not in ("K_k", "K_r"):
            super().set_gain(name, value)
        if not (np.isfinite(value) and value >= 0):
            raise ValidationError(name, value, "a gain >= 0")
        setattr(self, name, float(value))

    def feed_forward_servo(
        self, servo_gain: float, time_step: float, *, compensates_coriolis: bool = True
    ) -> None:
        """Let the ``bounded`` law feed forward the velocity error of the dynamic
        loop's servo of gain K_v = ``servo_gain`` [1/s] stepped every
        dt = ``time_step`` [s] (set before a run: a setting, not state).

        ``compensates_coriolis``: the servo asks for C(q, v) v too (the ``dynamic``
        loop's Drake servo), so its error is the lag alone; ``False`` for
        :class:`~drake_constrained.systems.internal_loop.VelocityServo`
        (``dynamic-python``), which leaves M^-1 C v / K_v to feed forward as well.
        """
        K_v, dt = float(servo_gain), float(time_step)
        if not (np.isfinite(K_v) and K_v > 0 and 0 < dt < 1.0 / K_v):
            raise ValidationError("servo", (K_v, dt), "K_v > 0 [1/s] and 0 < dt < 1/K_v [s]")
        self.servo = (K_v, dt)
        self.servo_compensates_coriolis = bool(compensates_coriolis)

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        if self._heading is not None:
            heading = self.reconfigured_step(t, theta, p_d_next, p_d_dot, previous)
            if heading is not None:
                return heading
        return StepResult(self.command(theta, p_d, p_d_dot, previous))

    @property
    def law(self) -> KinematicLaw:
        """The law's constants as they stand (the gains may change between steps:
        :meth:`set_gain`): built again only when one of them is not the very object
        the last law was built from (a cache keyed by its exact inputs, compared by
        identity: a gain set again, even to an equal value, builds a new law; ~1 us
        where a build is ~6)."""
        constants = (
            self.period,
            self.K_p,
            self._speed_limit,
            self.K_k,
            self.K_r,
            self.kink_branch,
            self.null_space,
            self.acceleration_bound,
            self.servo,
            self.servo_compensates_coriolis,
            self.compiled,
        )
        memo = self._law_memo
        if memo is not None and all(map(operator.is_, memo[0], constants)):
            return memo[1]
        built = self._build_law()
        self._law_memo = constants, built
        return built

    #: (the constants, the law) of the last :attr:`law` built; the tuple holds the
    #: objects it compares by identity.
    _law_memo: tuple | None = None

    def _build_law(self) -> KinematicLaw:
        return KinematicLaw(
            period=self.period,
            K_p=self.K_p,
            speed_limit=self._speed_limit,
            K_k=self.K_k,
            K_r=self.K_r,
            kink_branch=self.kink_branch,
            null_space=self.null_space,
            acceleration_bound=self.acceleration_bound,
            servo=self.servo,
            servo_compensates_coriolis=self.servo_compensates_coriolis,
            compiled=self.compiled,
        )

    def command(
        self,
        theta: np.ndarray,
        p_d: np.ndarray,
        p_d_dot: np.ndarray,
        previous: np.ndarray | None = None,
    ) -> np.ndarray:
        """theta_dot_d [rad/s] at theta [rad] for the desired p_d [m], p_d_dot [m/s] (W):
        :func:`~drake_constrained.laws.kinematic.command` (``previous``, the command
        held over the last step [rad/s], is read by the ``bounded`` law alone)."""
        return law.command(self.problem, self.law, theta, p_d, p_d_dot, previous, self._scratch)
