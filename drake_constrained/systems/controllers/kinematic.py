"""Kinematic control in Cartesian space through the constrained Jacobian (eqs. 22-32).

With S = blockdiag(N, I_{n-k}) and z = [u_f; theta_dot_k+1..n],

    e_p  = p_d - p_e,   u_p = K_p e_p + p_d_dot                    (W frame)
    theta_c = [-A^+ k_c f; 0]             drift correction, A theta_c = -k_c f
    mu   = S^T (K_k grad w_k + K_r grad w_r)
    z    = J_rp^+ (u_p - Jv_WE theta_c) + (I - J_rp^+ J_rp) mu
    theta_dot_d = theta_c + S z

so that Jv_WE theta_dot_d = u_p and A theta_dot_d[:k] = -k_c f exactly. The paper
puts mu_k in the null space of J_kp (eq. 30), which in general leaves the
constraint; here both gradients go through S (``docs/formulation.md``). For the
``body`` kind f does not exist and theta_c = 0.

``null_space="bounded"`` (not the paper's) keeps the direction of the last term
and bounds its length: within the speed and joint limits, never past the maximum
of K_k w_k + K_r w_r along it, with a position-level correction of the step
(:func:`~drake_constrained.laws.kinematic.bounded_command`,
``docs/kinematic_stability.md``): stable at any gain. Behind a torque-limited
velocity servo it also limits how fast the null-space motion changes
(``acceleration_bound``, braking to rest at the maximum) and feeds the servo's
velocity error forward (:meth:`KinematicController.feed_forward_servo`).

The law itself is :mod:`drake_constrained.laws.kinematic` (functions of the
problem, the inputs and :class:`~drake_constrained.laws.kinematic.KinematicLaw`);
this module is its Drake shell.

Gains: K_p [1/s] (3 diagonal entries), K_k and K_r [rad/s per m^3/rad].
"""

from __future__ import annotations

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws import kinematic as law

# The law's names, re-exported for the studies and scripts that import them from here.
from drake_constrained.laws.kinematic import (  # noqa: F401
    NULL_SPACE_LAWS,
    PAPER_KP,
    TABLE2_GAINS,
    KinematicLaw,
    LawParts,
    kinematic_command,
    law_parts,
    table2_gains,
)
from drake_constrained.laws.problem import ControlProblem, StepResult, check_gains
from drake_constrained.laws.problem import speed_limit as joint_speed_limit
from drake_constrained.laws.settings import settings_for
from drake_constrained.systems.controllers.base import ControllerSystem


class KinematicController(ControllerSystem):
    """The paper's kinematic controller, one update every ``period`` T [s]."""

    def __init__(self, problem: ControlProblem, period: float, *,
                 K_p=PAPER_KP, K_k: float = 0.0, K_r: float = 0.0,
                 kink_branch: int = 1, null_space: str = "gradient",
                 velocity_bound: float = 0.5, acceleration_bound: float = np.inf,
                 name: str = "kinematic_controller"):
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
            raise ValidationError("acceleration_bound", acceleration_bound,
                                  "a bound > 0 [rad/s^2] (inf: none)")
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
        self.K_k_input = self.declare_gain_input("K_k")
        self.K_r_input = self.declare_gain_input("K_r")

    def set_gain(self, name: str, value: float) -> None:
        """``K_k`` or ``K_r`` (>= 0), from the next step on."""
        if name not in ("K_k", "K_r"):
            super().set_gain(name, value)
        if not (np.isfinite(value) and value >= 0):
            raise ValidationError(name, value, "a gain >= 0")
        setattr(self, name, float(value))

    def feed_forward_servo(self, servo_gain: float, time_step: float, *,
                           compensates_coriolis: bool = True) -> None:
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
        return StepResult(self.command(theta, p_d, p_d_dot, previous))

    @property
    def law(self) -> KinematicLaw:
        """The law's constants as they stand (the gains may change between steps:
        :meth:`set_gain`)."""
        return KinematicLaw(
            period=self.period, K_p=self.K_p, speed_limit=self._speed_limit,
            K_k=self.K_k, K_r=self.K_r, kink_branch=self.kink_branch,
            null_space=self.null_space, acceleration_bound=self.acceleration_bound,
            servo=self.servo, servo_compensates_coriolis=self.servo_compensates_coriolis)

    def command(self, theta: np.ndarray, p_d: np.ndarray, p_d_dot: np.ndarray,
                previous: np.ndarray | None = None) -> np.ndarray:
        """theta_dot_d [rad/s] at theta [rad] for the desired p_d [m], p_d_dot [m/s] (W):
        :func:`~drake_constrained.laws.kinematic.command` (``previous``, the command
        held over the last step [rad/s], is read by the ``bounded`` law alone)."""
        return law.command(self.problem, self.law, theta, p_d, p_d_dot, previous,
                           self._scratch)

    def bounded_null_space_command(self, theta: np.ndarray, p_d: np.ndarray,
                                   p_d_dot: np.ndarray,
                                   previous: np.ndarray | None = None) -> np.ndarray:
        """The ``bounded`` law (:func:`~drake_constrained.laws.kinematic.bounded_command`)."""
        return law.bounded_command(self.problem, self.law, theta, p_d, p_d_dot, previous,
                                   self._scratch)


    @classmethod
    def from_settings(cls, problem: ControlProblem, period: float, settings
                      ) -> KinematicController:
        """Built from a scenario's ``controller:`` section
        (:class:`~drake_constrained.laws.settings.KinematicSettings`)."""
        settings = settings_for("kinematic", settings)
        return cls(problem, period, K_p=settings.K_p, K_k=settings.K_k, K_r=settings.K_r,
                   kink_branch=settings.kink_branch, null_space=settings.null_space,
                   velocity_bound=settings.velocity_bound,
                   acceleration_bound=(np.inf if settings.acceleration_bound is None
                                       else settings.acceleration_bound))
