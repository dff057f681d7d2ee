"""The receding-horizon law: the horizon program over the next H steps, each step.

At t_k, from theta(t_k) (fixed), the horizon program over the knots t_k+1 ..
t_k+H (each knot the per-step problem of :mod:`~drake_constrained.laws.
step_problem` without its regulariser: the tube, the constraint, the speed bound
and the limits; J = sum_j T_j (a_k w_k + a_r w_r), the trapezoid's half weight on
the last knot) is solved and its first step applied: theta_dot_d = (theta_1 -
theta(t_k)) / T. H = 1 is the per-step SQP's problem without rho |x|^2.

The path is previewed from what every controller's ports carry: p_d(t + T) exactly
(``p_d_next``), p_d(t) + j T p_d_dot(t) for j >= 2 (a linear preview, off by
(j T)^2 |p_d''| / 2: 0.13 mm at j T = 0.2 s on case I, an eighth of the tube).
The warm start is theta(t) + j T times the held command (``previous``). A step
whose solution is not feasible on its first knot is solved again by the other
solver (:attr:`StepStatus.RETRIED`), then falls back to
:func:`~drake_constrained.laws.fallback.fallback_command` (:attr:`StepStatus.
FALLBACK`).

The program itself lives above the laws, in :mod:`drake_constrained.horizon`
(which reads this module's :class:`~drake_constrained.laws.step_problem.
StepProblem`); the Drake shell (:mod:`drake_constrained.systems.controllers.mpc`)
hands it in as ``first_step``, so this module imports nothing above the laws.
Units: rad, rad/s, m (base frame W), s. No state of its own, no I/O.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws.fallback import fallback_command
from drake_constrained.laws.problem import StepResult, StepStatus
from drake_constrained.laws.step_problem import StepProblem, StepProblemView
from drake_constrained.solvers import HORIZON_SOLVERS

#: (step problem, p_d (H + 1, 3) [m], theta [rad], guess (H + 1, n) [rad], solver)
#: -> (theta_1 [rad] or None when infeasible, the solver's code, whether the program
#: could be built): the horizon program's solve
#: (:func:`drake_constrained.horizon.program.receding_first_step` on
#: :meth:`~drake_constrained.horizon.task.HorizonTask.from_step_problem`).
FirstStep = Callable[
    [StepProblem, np.ndarray, np.ndarray, np.ndarray, str], tuple[np.ndarray | None, int, bool]
]


def check_settings(horizon: int, solver: str) -> None:
    """Field-named ValidationErrors for the MPC's own settings."""
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValidationError("controller.horizon", horizon, "an integer >= 1 (steps)")
    if solver not in HORIZON_SOLVERS:
        raise ValidationError("solver", solver, f"one of {list(HORIZON_SOLVERS)}")


def preview(p_d, p_d_dot, p_d_next, period: float, horizon: int) -> np.ndarray:
    """(H + 1, 3) [m]: p_d(t), p_d(t + T), then p_d(t) + j T p_d_dot(t), j = 2..H."""
    rows = [np.asarray(p_d), np.asarray(p_d_next)]
    rows += [np.asarray(p_d) + j * period * np.asarray(p_d_dot) for j in range(2, horizon + 1)]
    return np.array(rows)


class MpcLaw(StepProblemView):
    """The receding-horizon law (module docstring) over H = ``horizon`` steps.

    Args:
        step_problem: each knot's per-step problem (regulariser 0).
        horizon: H >= 1 steps; solver: ``snopt`` or ``ipopt`` (the other one is
            the retry).
        K_p: (3,) Cartesian gains [1/s] of the fallback.
        first_step: the horizon program's solve (:data:`FirstStep`).
    """

    def __init__(
        self,
        step_problem: StepProblem,
        *,
        horizon: int,
        solver: str,
        K_p: np.ndarray,
        first_step: FirstStep,
    ):
        check_settings(horizon, solver)
        self.step_problem = step_problem
        self.problem = step_problem.problem
        self.period = step_problem.period
        self.horizon = horizon
        self.solver_name = solver
        self.K_p = np.asarray(K_p, dtype=float)
        self._first_step = first_step

    @property
    def weights(self) -> tuple[float, float]:
        """(a_k, a_r): the weights of w_k and w_r in J."""
        return self.step_problem.objective.index_weights

    def set_alpha(self, alpha: float) -> None:
        """alpha in [0, 1] (checked by the caller), from the next step on."""
        self.step_problem = self.step_problem.with_alpha(alpha)

    def behind_servo(self, lead: float, lookahead: float) -> None:
        """The per-step problem behind the dynamic loop's servo (its lead G [s], the
        tube's look-ahead tau [s]); a setting made before a run. The horizon program
        reads the plain box and tube: only the fallback's box sees it."""
        self.step_problem = self.step_problem.behind_servo(lead, lookahead)

    def step(self, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        """One step from theta [rad]; ``previous`` [rad/s] is the held command
        (``None``: a cold start, the warm start at rest)."""
        theta = np.array(theta, dtype=float)
        T, H = self.period, self.horizon
        path = preview(p_d, p_d_dot, p_d_next, T, H)
        arm = self.problem.arm
        rate = np.zeros(theta.size) if previous is None else np.asarray(previous)
        guess = np.clip(theta + np.outer(np.arange(H + 1) * T, rate), arm.q_lower, arm.q_upper)
        guess[0] = theta
        lower, upper, _ = self.step_problem.box.bounds(theta)
        other = "ipopt" if self.solver_name == "snopt" else "snopt"
        code = 0
        for status, solver in ((StepStatus.OK, self.solver_name), (StepStatus.RETRIED, other)):
            # SNOPT's "accuracy not achieved" (3) and "cannot be improved" (41) stop
            # a feasibility tolerance outside the tube now and then: the other
            # solver gets the same program once.
            q1, code, built = self._first_step(self.step_problem, path, theta, guess, solver)
            if not built:
                break
            if q1 is not None:
                return StepResult((q1 - theta) / T, status, code)
        command = fallback_command(
            self.problem, self.K_p, theta, p_d, p_d_dot, self.speed_limit, lower, upper
        )
        return StepResult(command, StepStatus.FALLBACK, code)
