"""The Drake source of the desired end-effector path (maths/path.py): p_d(t), its
rate and the one-step preview as output ports, in the base frame W [m], [m/s].
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_constrained.maths.path import PaperPath

__all__ = ["TrajectorySource"]


class TrajectorySource(LeafSystem):
    """Outputs p_d(t), p_d_dot(t) and the one-step preview p_d(t + T), all in W.

    Output ports: ``p_d`` [m], ``p_d_dot`` [m/s], ``p_d_next`` [m] (for the per-step
    optimisers, which aim at where the path will be after one control period T).
    """

    def __init__(self, path: PaperPath, period: float):
        super().__init__()
        self.set_name("trajectory")
        self._path = path
        self._T = float(period)
        # The last two evaluations, keyed by the exact time: one control step reads
        # p_d and p_d_dot at t (one evaluation) and p_d(t + T), which the next step
        # reads again as p_d. A memo of a pure function of t: any Context gets the
        # same numbers.
        self._memo: tuple = ((None, None), (None, None))
        self.DeclareVectorOutputPort("p_d", 3, self._calc_p_d)
        self.DeclareVectorOutputPort("p_d_dot", 3, self._calc_p_d_dot)
        self.DeclareVectorOutputPort("p_d_next", 3, self._calc_p_d_next)

    @property
    def path(self) -> PaperPath:
        return self._path

    def _evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        newer, older = self._memo
        if newer[0] == t:
            return newer[1]
        if older[0] == t:
            return older[1]
        value = self._path.evaluate(t)
        self._memo = ((t, value), newer)
        return value

    def _calc_p_d(self, context, output: BasicVector):
        output.SetFromVector(self._evaluate(context.get_time())[0])

    def _calc_p_d_dot(self, context, output: BasicVector):
        output.SetFromVector(self._evaluate(context.get_time())[1])

    def _calc_p_d_next(self, context, output: BasicVector):
        output.SetFromVector(self._evaluate(context.get_time() + self._T)[0])
