"""Baselines on Drake's differential IK: the Drake shells of
:mod:`drake_constrained.laws.diffik` (:class:`DiffIkController`, what a Drake user
writes first, which knows nothing of the constraint; :class:`ConstrainedDiffIkController`,
the constraint rows stacked under the task). A step whose status is not
``kSolutionFound`` returns ``StepStatus.FALLBACK`` with that code and zero joint
velocity.
"""

from __future__ import annotations

from drake_constrained.laws.diffik import (
    ConstrainedDiffIkLaw,
    DiffIkLaw,
)
from drake_constrained.laws.kinematic import PAPER_KP
from drake_constrained.laws.problem import (
    ControlProblem,
    StepResult,
    check_gains,
    speed_limit,
)
from drake_constrained.systems.controllers.base import BuiltFromSettings, ControllerSystem


class _DiffIkBase(BuiltFromSettings, ControllerSystem):
    """What both variants share: u_p's gains, the speed limit, the law it runs."""

    LAW: type = DiffIkLaw
    settings_kind = "diffik"
    #: The system's name unless ``name`` says otherwise.
    DEFAULT_NAME = "diffik_controller"

    def __init__(
        self,
        problem: ControlProblem,
        period: float,
        *,
        K_p=PAPER_KP,
        velocity_bound: float = 0.5,
        name: str | None = None,
    ):
        super().__init__(problem, period, self.DEFAULT_NAME if name is None else name)
        self.K_p = check_gains(K_p)
        self.speed_limit = speed_limit(problem.arm, velocity_bound)
        self.law = self.LAW(problem, self.period, self.K_p, self.speed_limit)

    @property
    def _params(self):
        """Drake's parameters the law calls with (benchmarks read them)."""
        return self.law.params

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        return self.law.step(theta, p_d, p_d_dot)


class DiffIkController(_DiffIkBase):
    """Drake's frame-E differential IK on the end-effector position only."""


class ConstrainedDiffIkController(_DiffIkBase):
    """Drake's differential IK with the constraint rows stacked under the task."""

    LAW = ConstrainedDiffIkLaw
    DEFAULT_NAME = "constrained_diffik_controller"
