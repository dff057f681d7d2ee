"""The QP controller: the Drake shell of :mod:`drake_constrained.laws.qp`.

The law (eqs. 38-42 linearised at theta(t), one QP a step; its solvers, paths and
fallback) is :class:`~drake_constrained.laws.qp.QpLaw`; this system holds its
ports, its tunable ``alpha`` and, behind the dynamic loop, the servo it predicts
(:meth:`~.base.ControllerSystem.predicted_step`), and calls the law once a period.
See ``docs/qp_and_diffik.md``.
"""

from __future__ import annotations

from drake_constrained.errors import ValidationError
from drake_constrained.laws.kinematic import PAPER_KP
from drake_constrained.laws.problem import (
    ControlProblem,
    StepResult,
    check_gains,
)
from drake_constrained.laws.qp import (
    QpLaw,
)
from drake_constrained.laws.settings import ConstraintLevel, Tracking
from drake_constrained.solvers import QP_SOLVERS
from drake_constrained.systems.controllers.base import (
    BuiltFromSettings,
    OptimiserSystem,
    law_attribute,
)
from drake_constrained.systems.controllers.reconfigure import Reconfiguring, take_reconfigure


class QpController(Reconfiguring, BuiltFromSettings, OptimiserSystem):
    """The linearised per-step problem, one QP every ``period`` T [s].

    Args (besides the base class's; alpha to regularization and
    acceleration_bound are the per-step problem's, as
    :meth:`~.base.OptimiserSystem.make_step_problem` takes them):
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

    settings_kind = "qp"
    renamed_settings = {"tracking": "qp_tracking", "constraint_level": "qp_constraint"}

    def __init__(
        self,
        problem: ControlProblem,
        period: float,
        *,
        K_p=PAPER_KP,
        qp_solver: str = "daqp",
        tracking: str = "tube",
        constraint_level: str = "position",
        fast_path: bool = True,
        compiled: bool = True,
        name: str = "qp_controller",
        **step,
    ):
        super().__init__(problem, period, name)
        # reconfigure, reconfigure_period, preview: the mixin's (reconfigure.py).
        reconfigure = take_reconfigure(step)
        if qp_solver not in QP_SOLVERS:
            raise ValidationError("qp_solver", qp_solver, "'osqp', 'clarabel' or 'daqp'")
        self.qp_solver = qp_solver
        try:
            self.tracking = Tracking(tracking)
        except ValueError as error:
            raise ValidationError("tracking", tracking, "'tube' or 'feedback'") from error
        try:
            self.constraint_level = ConstraintLevel(constraint_level)
        except ValueError as error:
            raise ValidationError(
                "constraint_level", constraint_level, "'position' or 'velocity'"
            ) from error
        self.K_p = check_gains(K_p)
        # The law linearises it (laws/qp.py); alpha, delta, ...: the per-step
        # problem's settings (their defaults in make_step_problem).
        step_problem = self.make_step_problem(**step)
        self.law = QpLaw(
            step_problem,
            K_p=self.K_p,
            qp_solver=qp_solver,
            tracking=self.tracking,
            constraint_level=self.constraint_level,
            fast_path=fast_path,
            compiled=compiled,
        )
        self.alpha_input = self.declare_gain_input("alpha")
        # controller.reconfigure (systems/controllers/reconfigure.py): off declares nothing.
        self.enable_reconfigure(**reconfigure)

    compiled_step = law_attribute(
        "compiled_step", "Whether the law runs the step compiled (``compiled``)."
    )
    fast_path = law_attribute(
        "fast_path",
        "Whether the law takes the compiled path "
        "(``plane`` and ``point`` on daqp) rather than the "
        "MathematicalProgram's.",
    )

    @property
    def has_tube(self) -> bool:
        """The look-ahead applies to the tube only (not to ``feedback`` tracking)."""
        return self.tracking is Tracking.TUBE

    @property
    def objective_label(self) -> str:
        """Which problem the objective is: the paper's, or the normalised variant."""
        if self.normalize_indices:
            return (
                f"normalised indices w_k/{self.index_scales.w_k:.3g}, "
                f"w_r/{self.index_scales.w_r:.3g} (not the paper's problem)"
            )
        return "paper: alpha w_k + (1 - alpha) w_r"

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        """One step of the law (:meth:`~drake_constrained.laws.qp.QpLaw.step`) from
        theta [rad], linearised where the servo takes the arm (the ideal loop: at
        theta); ``previous`` [rad/s] is the held command (``None``: a cold start)."""
        if self._heading is not None:
            heading = self.reconfigured_step(t, theta, p_d_next, p_d_dot, previous)
            if heading is not None:
                return heading
        if self.servo_lag is None:
            return self.law.step(theta, theta, self.period, p_d, p_d_dot, p_d_next, previous)
        theta_0, T = self.predicted_step(theta, previous)
        return self.law.step(
            theta, theta_0, T, p_d, p_d_dot, p_d_next, previous, self.previewed_target(t)
        )
