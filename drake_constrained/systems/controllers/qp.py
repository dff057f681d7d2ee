"""The QP controller: the Drake shell of :mod:`drake_constrained.laws.qp`.

The law (eqs. 38-42 linearised at theta(t), one QP a step; its solvers, paths and
fallback) is :class:`~drake_constrained.laws.qp.QpLaw`; this system holds its
ports, its tunable ``alpha`` and, behind the dynamic loop, the servo it predicts
(:meth:`~.base.ControllerSystem.predicted_step`), and calls the law once a period.
See ``docs/qp_and_diffik.md``.
"""

from __future__ import annotations

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws.kinematic import PAPER_KP
from drake_constrained.laws.problem import (
    ControlProblem,
    IndexScales,
    StepResult,
    check_alpha,
    check_gains,
    check_positive,
    index_scales,
    lookahead_time,
    speed_limit,
)

# The law's names, re-exported for the tests and scripts that import them from here.
from drake_constrained.laws.qp import (  # noqa: F401
    DAQP_INFEASIBLE,
    EMPTY_BOX_CODE,
    MAX_RELINEARISATIONS,
    OSQP_NOT_CONVERGED,
    OSQP_SOLVED,
    SECOND_ORDER_TOLERANCE,
    QpLaw,
)
from drake_constrained.laws.settings import ConstraintLevel, Tracking, settings_for
from drake_constrained.laws.step_problem import StepObjective, StepProblem
from drake_constrained.solvers import QP_SOLVERS
from drake_constrained.systems.controllers.base import OptimiserSystem


class QpController(OptimiserSystem):
    """The linearised per-step problem, one QP every ``period`` T [s].

    Args (besides the base class's):
        alpha: weight of w_k against w_r, in [0, 1].
        delta: tube half-width per axis [m].
        velocity_bound: |theta_dot_i| bound [rad/s] (also capped by the arm's v_max).
        K_p: Cartesian gains [1/s], used by ``tracking="feedback"`` and the fallback.
        kink_branch: subgradient choice at a zero of an index (:mod:`.indices`).
        objective_scale: s, the constant factor on the objective.
        normalize_indices: weigh w_k / s_k and w_r / s_r (:func:`index_scales`).
        regularization: rho, the weight of |theta_dot|^2 (:mod:`drake_constrained.laws.qp`).
        qp_solver: ``daqp`` (default, a direct dense call), ``osqp`` or ``clarabel``.
        tracking: ``tube`` (default) or ``feedback`` (:mod:`drake_constrained.laws.qp`).
        constraint_level: ``position`` (default) or ``velocity`` (:mod:`drake_constrained.laws.qp`).
        fast_path: take the compiled path where it applies (``plane`` and ``point``
            on daqp; :mod:`drake_constrained.laws.qp`, "Solvers"); ``False`` keeps the
            MathematicalProgram path, the fast path's reference in tests and in
            ``benchmarks/qp_fast_path.py``.
        compiled: on the fast path with the tube and the position-level row, run
            the whole step compiled (:func:`~drake_constrained.maths.step_qp.
            tube_step`, daqp's C interface; where
            :data:`~drake_constrained.maths.daqp_native.AVAILABLE`). ``False``
            keeps the fast path's Python loop (``daqp.solve`` per solve), the
            reference it equals bit for bit.
    """

    def __init__(self, problem: ControlProblem, period: float, *,
                 alpha: float = 0.5, delta: float = 0.001,
                 velocity_bound: float = 0.5, K_p=PAPER_KP, kink_branch: int = 1,
                 objective_scale: float = 1000.0, normalize_indices: bool = False,
                 regularization: float = 1e-4, qp_solver: str = "daqp",
                 tracking: str = "tube", constraint_level: str = "position",
                 fast_path: bool = True, compiled: bool = True,
                 acceleration_bound: float = np.inf,
                 name: str = "qp_controller"):
        super().__init__(problem, period, name)
        check_alpha(alpha)
        if qp_solver not in QP_SOLVERS:
            raise ValidationError("qp_solver", qp_solver, "'osqp', 'clarabel' or 'daqp'")
        if not (np.isfinite(regularization) and regularization >= 0):
            raise ValidationError("regularization", regularization, "a weight >= 0")
        try:
            self.tracking = Tracking(tracking)
        except ValueError as error:
            raise ValidationError("tracking", tracking, "'tube' or 'feedback'"
                                  ) from error
        try:
            self.constraint_level = ConstraintLevel(constraint_level)
        except ValueError as error:
            raise ValidationError("constraint_level", constraint_level,
                                  "'position' or 'velocity'") from error
        arm = problem.arm
        self.normalize_indices = bool(normalize_indices)
        self.qp_solver = qp_solver
        self.K_p = check_gains(K_p)
        if not (acceleration_bound > 0):  # also NaN
            raise ValidationError("acceleration_bound", acceleration_bound,
                                  "a bound > 0 [rad/s^2] (inf: none)")
        #: Eqs. 33-42 as this controller states them (:mod:`~drake_constrained.laws.
        #: step_problem`), linearised below: the box (a finite a_max rate-limits it),
        #: the tube (its look-ahead set by :meth:`predict_servo`), the weights.
        step_problem = StepProblem.create(
            problem, self.period, speed_limit(arm, velocity_bound),
            check_positive("delta", delta),
            StepObjective(float(alpha),
                          index_scales(problem) if normalize_indices
                          else IndexScales(1.0, 1.0),
                          check_positive("objective_scale", objective_scale),
                          float(regularization), kink_branch),
            float(acceleration_bound))
        self.law = QpLaw(step_problem, K_p=self.K_p, qp_solver=qp_solver,
                         tracking=self.tracking, constraint_level=self.constraint_level,
                         fast_path=fast_path, compiled=compiled)
        self.alpha_input = self.declare_gain_input("alpha")

    @property
    def step_problem(self) -> StepProblem:
        """Eqs. 33-42 as the law states them (:mod:`~drake_constrained.laws.
        step_problem`)."""
        return self.law.step_problem

    @property
    def compiled_step(self) -> bool:
        """Whether the law runs the step compiled (``compiled``)."""
        return self.law.compiled_step

    @property
    def fast_path(self) -> bool:
        """Whether the law takes the compiled path (``plane`` and ``point`` on daqp)
        rather than the MathematicalProgram's."""
        return self.law.fast_path

    def set_gain(self, name: str, value: float) -> None:
        """``alpha`` (the only tunable gain) in [0, 1], from the next step on."""
        if name != "alpha":
            super().set_gain(name, value)
        self.law.set_alpha(check_alpha(value))

    def predict_servo(self, servo_gain: float, time_step: float) -> None:
        """Solve each step where the dynamic loop's servo takes the arm
        (:meth:`~.base.ControllerSystem.predict_servo`), with the look-ahead tube
        of :func:`~.problem.lookahead_time` when the rate limit is finite (``tube``
        tracking)."""
        super().predict_servo(servo_gain, time_step)
        lookahead = (lookahead_time(self.problem, self.period, self.delta,
                                    self.acceleration_bound, self.servo_lag)
                     if self.tracking is Tracking.TUBE else 0.0)
        self.law.behind_servo(self.servo_lag.lead, lookahead)

    @property
    def objective_label(self) -> str:
        """Which problem the objective is: the paper's, or the normalised variant."""
        if self.normalize_indices:
            return (f"normalised indices w_k/{self.index_scales.w_k:.3g}, "
                    f"w_r/{self.index_scales.w_r:.3g} (not the paper's problem)")
        return "paper: alpha w_k + (1 - alpha) w_r"

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        """One step of the law (:meth:`~drake_constrained.laws.qp.QpLaw.step`) from
        theta [rad], linearised where the servo takes the arm (the ideal loop: at
        theta); ``previous`` [rad/s] is the held command (``None``: a cold start)."""
        if self.servo_lag is None:
            return self.law.step(theta, theta, self.period, p_d, p_d_dot, p_d_next,
                                 previous)
        theta_0, T = self.predicted_step(theta, previous)
        return self.law.step(theta, theta_0, T, p_d, p_d_dot, p_d_next, previous)

    @classmethod
    def from_settings(cls, problem: ControlProblem, period: float, settings, *,
                      fast_path: bool = True, compiled: bool = True) -> QpController:
        """Built from a scenario's ``controller:`` section
        (:class:`~drake_constrained.laws.settings.QpSettings`)."""
        settings = settings_for("qp", settings)
        return cls(problem, period, alpha=settings.alpha, delta=settings.delta,
                   velocity_bound=settings.velocity_bound, K_p=settings.K_p,
                   kink_branch=settings.kink_branch,
                   objective_scale=settings.objective_scale,
                   normalize_indices=settings.normalize_indices,
                   regularization=settings.regularization,
                   qp_solver=settings.qp_solver, tracking=settings.qp_tracking,
                   constraint_level=settings.qp_constraint, fast_path=fast_path,
                   acceleration_bound=(np.inf if settings.acceleration_bound is None
                                       else settings.acceleration_bound),
                   compiled=compiled)
