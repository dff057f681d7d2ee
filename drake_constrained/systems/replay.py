"""A joint trajectory on the T grid replayed as the controller of the closed loop.

:class:`TrajectoryReplay` takes the place of a controller in
:func:`~drake_constrained.simulation.build_diagram`: at t_n it commands
theta_dot_d = (theta_n+1 - theta(t_n)) / T, which the ideal internal loop (explicit
Euler at T, exact for a held command) turns into theta(t_n+1) = theta_n+1 to
round-off, without accumulating it. So a trajectory computed offline (the
horizon optimum of :mod:`~drake_constrained.studies.optimal`) goes through the same
trajectory source, internal loop, monitor and loggers as every controller, and its
``summary.json`` comes from :func:`~drake_constrained.simulation.summarize`.
"""

from __future__ import annotations

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import ControlProblem, StepResult
from drake_constrained.systems.controllers.base import ControllerSystem


class TrajectoryReplay(ControllerSystem):
    """Commands that reproduce ``theta`` ((N + 1, n) [rad] at t_n = n T, theta[0] = q0).

    After the last knot the command is zero (the arm holds theta_N).
    """

    def __init__(
        self,
        problem: ControlProblem,
        period: float,
        theta: np.ndarray,
        name: str = "trajectory_replay",
    ):
        super().__init__(problem, period, name)
        theta = np.asarray(theta, dtype=float)
        if theta.ndim != 2 or theta.shape[1] != problem.arm.n or len(theta) < 2:
            raise ValidationError(
                "theta",
                list(theta.shape),
                f"a trajectory of shape (N + 1, {problem.arm.n}), N >= 1",
            )
        if not np.allclose(theta[0], problem.q0, rtol=0.0, atol=1e-12):
            raise ValidationError("theta[0]", theta[0].tolist(), "theta(0) = q0")
        self._theta = theta

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        n = int(round(t / self.period))
        if n + 1 >= len(self._theta):
            return StepResult(np.zeros(self.problem.arm.n))
        return StepResult((self._theta[n + 1] - np.asarray(theta)) / self.period)
