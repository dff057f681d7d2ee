"""The SQP controller: the Drake shell of :mod:`drake_constrained.laws.sqp`.

The law (eqs. 33-42 each step by SNOPT, IPOPT or our SQP on daqp; its program,
retries and fallbacks) is :class:`~drake_constrained.laws.sqp.SqpLaw`; this system
holds its ports, its tunable ``alpha``, the servo it predicts behind the dynamic
loop (:meth:`~.base.ControllerSystem.predicted_step`) and, for ``sqp-daqp``, the
law's BFGS matrix as a discrete state of the Context
(:meth:`~.base.ControllerSystem.declare_law_state`).
"""

from __future__ import annotations

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws.kinematic import PAPER_KP
from drake_constrained.laws.problem import (
    ControlProblem,
    StepResult,
    check_gains,
)
from drake_constrained.laws.sqp import SqpLaw
from drake_constrained.solvers import STEP_SOLVERS
from drake_constrained.systems.controllers.base import (
    BuiltFromSettings,
    OptimiserSystem,
    law_attribute,
)
from drake_constrained.systems.controllers.reconfigure import Reconfiguring, take_reconfigure


class SqpController(Reconfiguring, BuiltFromSettings, OptimiserSystem):
    """Eqs. 33-42 solved every ``period`` T [s]; see :mod:`drake_constrained.laws.sqp`.

    For ``body`` the constraint is A(theta~) x = 0 at theta~ = theta + T x (eq. 40):
    ``body_constraint_at = "predicted"``.

    Args (the per-step problem's, alpha to acceleration_bound, as
    :meth:`~.base.OptimiserSystem.make_step_problem` takes them):
        problem: the arm, its kinematics and the constraint anchored at theta(0).
        period: T [s].
        alpha: weight of w_k against w_r, in [0, 1].
        delta: tube half-width per axis [m].
        velocity_bound: |theta_dot_i| bound [rad/s].
        solver: ``snopt`` or ``ipopt``.
        kink_branch: subgradient of an index at its zero (+1, -1, 0; see
            :mod:`~drake_constrained.maths.indices`).
        objective_scale: s, a positive constant factor on the index terms.
        normalize_indices: divide each index by its scale (a different problem).
        regularization: rho >= 0, weight of |x|^2 [scaled objective / (rad/s)^2].
        K_p: the fallback's Cartesian gains [1/s].
        fast_path: with ``sqp-daqp``, run the SQP's loop compiled
            (:func:`~drake_constrained.maths.step_sqp.solve`, ``compiled=True``, daqp's C
            interface; where :data:`~drake_constrained.maths.daqp_native.AVAILABLE`).
            ``False`` keeps the Python loop (:func:`~drake_constrained.maths.
            step_sqp.solve`, ``daqp.solve`` per QP): the reference it equals bit
            for bit.
    """

    body_constraint_at = "predicted"
    settings_kind = "sqp"

    def __init__(
        self,
        problem: ControlProblem,
        period: float,
        *,
        solver: str = "snopt",
        K_p=PAPER_KP,
        fast_path: bool = True,
        name: str = "sqp_controller",
        **step,
    ):
        super().__init__(problem, period, name)
        # reconfigure, reconfigure_period, preview: the mixin's (reconfigure.py).
        reconfigure = take_reconfigure(step)
        if solver not in STEP_SOLVERS:
            raise ValidationError("solver", solver, f"one of {list(STEP_SOLVERS)}")
        self.solver_name = solver
        self.K_p = check_gains(K_p)
        # alpha, delta, velocity_bound, ...: the per-step problem's (their defaults
        # in make_step_problem, one place for the SQP, the QP and the MPC).
        step_problem = self.make_step_problem(**step)
        self.law = SqpLaw(step_problem, solver=solver, K_p=self.K_p, fast_path=fast_path)
        if self.law.state_size:
            self.declare_law_state(self.law.state_size)
        self.alpha_input = self.declare_gain_input("alpha")
        # controller.reconfigure (systems/controllers/reconfigure.py): off declares nothing.
        self.enable_reconfigure(**reconfigure)

    compiled_loop = law_attribute(
        "compiled_loop", "Whether the law runs the SQP's loop compiled (``fast_path``)."
    )
    program = law_attribute(
        "program", "The law's per-step program (built once; its bounds change every step)."
    )

    @property
    def problem_label(self) -> str:
        """``paper`` (eq. 38 as printed) or ``normalized`` (each index / scale)."""
        return "normalized" if self.normalize_indices else "paper"

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None, state=None) -> StepResult:
        """One step of the law (:meth:`~drake_constrained.laws.sqp.SqpLaw.step`) where
        the servo takes the arm (the ideal loop: from theta); ``previous`` [rad/s] is
        the warm start, ``state`` the law's (``sqp-daqp``: its BFGS matrix)."""
        theta = np.array(theta, dtype=float)
        if self._heading is not None:
            heading = self.reconfigured_step(t, theta, p_d_next, p_d_dot, previous)
            if heading is not None:
                return heading._replace(state=state)
        if self.servo_lag is None:
            # The ideal loop: theta~ = theta + T x, no look-ahead (predicted_step's
            # (theta, T) and previewed_target's None, without their calls).
            return self.law.step(theta, theta, self.period, p_d, p_d_dot, p_d_next, previous, state)
        # theta~ = theta_0 + T' x where the servo takes the arm.
        theta_0, T = self.predicted_step(theta, previous)
        return self.law.step(
            theta, theta_0, T, p_d, p_d_dot, p_d_next, previous, state, self.previewed_target(t)
        )
