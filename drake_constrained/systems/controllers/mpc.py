"""A receding-horizon controller: the horizon program over the next H steps, each step.

At t_k, from theta(t_k) (fixed), the program of
:mod:`~drake_constrained.studies.optimal` over the knots t_k+1 .. t_k+H (the SQP's
tube, constraint, speed bound and limits, J = sum_j T_j (a_k w_k + a_r w_r), the
trapezoid's half weight on the last knot) is solved and its first step applied:
theta_dot_d = (theta_1 - theta(t_k)) / T. H = 1 is the per-step SQP's problem
without its regulariser rho |x|^2.

The path is previewed from what every controller's ports carry: p_d(t + T) exactly
(``p_d_next``), p_d(t) + j T p_d_dot(t) for j >= 2 (a linear preview, off by
(j T)^2 |p_d''| / 2: 0.13 mm at j T = 0.2 s on case I, an eighth of the tube).
The warm start is theta(t) + j T times the held command (the Context's previous
command, :mod:`.base`). A step whose solution is not feasible on its first knot is
solved again by the other solver (counted as retried), then falls back to the
SQP's fallback command (counted as failed).
"""

from __future__ import annotations

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws.fallback import fallback_command
from drake_constrained.laws.kinematic import PAPER_KP
from drake_constrained.laws.problem import (
    ControlProblem,
    StepResult,
    StepStatus,
)
from drake_constrained.solvers import HORIZON_SOLVERS, solver_code
from drake_constrained.systems.controllers.base import BuiltFromSettings, OptimiserSystem


class MpcController(BuiltFromSettings, OptimiserSystem):
    """The H-step horizon program every ``period`` T [s]; see the module docstring.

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
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValidationError("controller.horizon", horizon, "an integer >= 1 (steps)")
        if solver not in HORIZON_SOLVERS:
            raise ValidationError("solver", solver, f"one of {list(HORIZON_SOLVERS)}")
        self.horizon = horizon
        self.solver_name = solver
        # Each knot's problem is the per-step one without its regulariser.
        self._step_problem = self.make_step_problem(
            alpha, delta, velocity_bound, objective_scale, normalize_indices, 0.0, kink_branch
        )
        #: (a_k, a_r): the weights of w_k and w_r in J.
        self.weights = self.step_problem.objective.index_weights
        self.K_p = np.asarray(K_p, dtype=float)

    @property
    def step_problem(self):
        """Each knot's per-step problem (the MPC's horizon program reads its parts)."""
        return self._step_problem

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        from drake_constrained.horizon.program import WindowProgram
        from drake_constrained.horizon.task import HorizonTask, check_feasibility
        from drake_constrained.horizon.task import restrict as _piece

        theta = np.array(theta, dtype=float)
        T, H = self.period, self.horizon
        preview = [np.asarray(p_d), np.asarray(p_d_next)]
        preview += [np.asarray(p_d) + j * T * np.asarray(p_d_dot) for j in range(2, H + 1)]
        task = HorizonTask(
            self.problem,
            T,
            np.array(preview),
            self.alpha,
            self.weights,
            self.delta,
            self.speed_limit,
            self.kink_branch,
            self.objective_scale,
        )
        arm = self.problem.arm
        rate = np.zeros(theta.size) if previous is None else np.asarray(previous)
        guess = np.clip(theta + np.outer(np.arange(H + 1) * T, rate), arm.q_lower, arm.q_upper)
        guess[0] = theta
        lower, upper, _ = self.step_problem.box.bounds(theta)
        other = "ipopt" if self.solver_name == "snopt" else "snopt"
        result = None
        for status, solver in ((StepStatus.OK, self.solver_name), (StepStatus.RETRIED, other)):
            # SNOPT's "accuracy not achieved" (3) and "cannot be improved" (41) stop
            # a feasibility tolerance outside the tube now and then: the other
            # solver gets the same program once.
            try:
                x, result = WindowProgram(task, guess, 1, H).solve(solver)
            except ValidationError:  # an empty box: theta outside its limits
                break
            if (
                np.all(np.isfinite(x))
                and check_feasibility(_piece(task, 0, 1), np.vstack([theta, x[0]])).ok
            ):
                return StepResult((x[0] - theta) / T, status, solver_code(result))
        command = fallback_command(
            self.problem, self.K_p, theta, p_d, p_d_dot, self.speed_limit, lower, upper
        )
        code = solver_code(result) if result is not None else 0
        return StepResult(command, StepStatus.FALLBACK, code)
