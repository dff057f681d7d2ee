"""The receding-horizon controller: the Drake shell of :mod:`drake_constrained.laws.mpc`.

The law (the horizon program over the next H steps, its first step applied; the
linear preview, the warm start, the retry and the fallback) is
:class:`~drake_constrained.laws.mpc.MpcLaw`, with the program of
:mod:`drake_constrained.horizon` handed in; this system holds its ports and calls
the law once a period.
"""

from __future__ import annotations

from drake_constrained.horizon.program import receding_first_step
from drake_constrained.laws.kinematic import PAPER_KP
from drake_constrained.laws.mpc import MpcLaw, check_settings
from drake_constrained.laws.problem import ControlProblem, StepResult
from drake_constrained.systems.controllers.base import (
    BuiltFromSettings,
    OptimiserSystem,
    law_attribute,
)


class MpcController(BuiltFromSettings, OptimiserSystem):
    """The H-step horizon program every ``period`` T [s] (:mod:`drake_constrained.
    laws.mpc`).

    Args (as :class:`~drake_constrained.systems.controllers.sqp.SqpController`'s,
    plus): horizon: H >= 1 steps; solver: ``snopt`` (default) or ``ipopt``.
    """

    settings_kind = "mpc"

    def __init__(
        self,
        problem: ControlProblem,
        period: float,
        *,
        horizon: int = 1,
        alpha: float = 0.5,
        delta: float = 1e-3,
        velocity_bound: float = 0.5,
        solver: str = "snopt",
        kink_branch: int = 1,
        objective_scale: float = 1000.0,
        normalize_indices: bool = False,
        K_p=PAPER_KP,
        name: str = "mpc_controller",
    ):
        super().__init__(problem, period, name)
        check_settings(horizon, solver)
        # Each knot's problem is the per-step one without its regulariser.
        step_problem = self.make_step_problem(
            alpha=alpha,
            delta=delta,
            velocity_bound=velocity_bound,
            kink_branch=kink_branch,
            objective_scale=objective_scale,
            normalize_indices=normalize_indices,
            regularization=0.0,
        )
        self.law = MpcLaw(
            step_problem,
            horizon=horizon,
            solver=solver,
            K_p=K_p,
            first_step=receding_first_step,
        )

    horizon = law_attribute("horizon", "H, the steps of the receding horizon.")
    solver_name = law_attribute("solver_name", "The horizon program's solver.")
    weights = law_attribute("weights", "(a_k, a_r): the weights of w_k and w_r in J.")
    K_p = law_attribute("K_p", "The fallback's Cartesian gains [1/s].")

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        """One step of the law (:meth:`~drake_constrained.laws.mpc.MpcLaw.step`)."""
        return self.law.step(theta, p_d, p_d_dot, p_d_next, previous)
