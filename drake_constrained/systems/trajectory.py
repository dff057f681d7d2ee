"""The Drake source of the desired end-effector path (maths/path.py): p_d(t), its
rate and the one-step preview as output ports, in the base frame W [m], [m/s].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer

from drake_constrained.maths.path import PaperPath

__all__ = ["PathPorts", "TrajectorySource", "add_trajectory"]

#: The path's parts, in the order of the source's ``path`` port.
NAMES = ("p_d", "p_d_dot", "p_d_next")


class TrajectorySource(LeafSystem):
    """Outputs p_d(t), p_d_dot(t) and the one-step preview p_d(t + T), all in W.

    Output ports: ``p_d`` [m], ``p_d_dot`` [m/s], ``p_d_next`` [m] (for the per-step
    optimisers, which aim at where the path will be after one control period T),
    and the three in one, ``path`` (9) = [p_d, p_d_dot, p_d_next]: one Python
    call a step for a controller that reads all three (:func:`add_trajectory`
    splits it in C++). Every port is the same pure function of the Context's time.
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
        self.DeclareVectorOutputPort("path", 9, self._calc_path)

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

    def _calc_path(self, context, output: BasicVector):
        t = context.get_time()
        p_d, p_d_dot = self._evaluate(t)
        output.SetFromVector(np.concatenate((p_d, p_d_dot, self._evaluate(t + self._T)[0])))


class PathPorts(NamedTuple):
    """What :func:`add_trajectory` added: the source, and p_d [m], p_d_dot [m/s] and
    p_d(t + T) [m] as the output ports of the C++ split of its ``path`` port."""

    source: TrajectorySource
    p_d: object
    p_d_dot: object
    p_d_next: object


def add_trajectory(builder: DiagramBuilder, path: PaperPath, period: float) -> PathPorts:
    """The source of ``path`` with the control period T = ``period`` [s], and a
    ``Demultiplexer`` that splits its ``path`` port into the three ports a
    controller reads: one Python call a step (the source's, cached by Drake for
    every reader at that time) where the three ports took three, the same
    numbers."""
    source = builder.AddSystem(TrajectorySource(path, period))
    split = builder.AddNamedSystem("trajectory_split", Demultiplexer(9, 3))
    builder.Connect(source.GetOutputPort("path"), split.get_input_port())
    return PathPorts(source, *(split.get_output_port(i) for i in range(3)))
