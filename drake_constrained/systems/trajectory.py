"""The Drake source of the desired end-effector path (maths/path.py): p_d(t), its
rate and the one-step preview as output ports, in the base frame W [m], [m/s].

The ports are state output ports (evaluated in C++, no Python call when read): a
discrete state holds the path at the next sample time t_n of the source's periodic
event (period T, offset 0, the controllers' own), set by one Python update per
control step. Drake's Simulator dispatches the publishes at t_n (the loggers, the
divergence watch) at the end of the step that reaches t_n, and the discrete updates
at t_n (the controller's) read the state from before any update at t_n: both read
what the update at t_(n-1) (or the initialisation) wrote, the path at t_n. The next
sample time is computed as Drake computes it (``LeafSystem``'s
``GetNextSampleTime``; at initialisation from just before the Context's time, as
the Simulator does), so the path is evaluated at the very times the controller's
update sees: the numbers are those of the ports that evaluated p_d(t) at every read.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_constrained.maths.path import PaperPath

__all__ = ["TrajectorySource", "next_sample_time"]


def next_sample_time(period: float, time: float) -> float:
    """The first sample k T (offset 0) strictly after ``time`` [s], in Drake's own
    floating-point operations (its ``GetNextSampleTime``), so equal bit for bit to
    the time the Simulator gives a periodic event of ``period`` [s]."""
    if time < 0.0:
        return 0.0
    k = math.ceil(time / period)
    t = k * period
    if t <= time:
        t = (k + 1) * period
    return t


class TrajectorySource(LeafSystem):
    """Outputs p_d(t), p_d_dot(t) and the one-step preview p_d(t + T), all in W.

    Output ports: ``p_d`` [m], ``p_d_dot`` [m/s], ``p_d_next`` [m] (for the per-step
    optimisers, which aim at where the path will be after one control period T).
    Read at the samples t_n = n T (module docstring): between two samples they hold
    the values of the next one. A Context whose time was set by hand reads the path
    there once its initialisation events ran (``Simulator.Initialize``, or
    ``ExecuteInitializationEvents``), at that time's first sample.
    """

    def __init__(self, path: PaperPath, period: float):
        super().__init__()
        self.set_name("trajectory")
        self._path = path
        self._T = float(period)
        p_d, p_d_dot, p_d_next = self._values(0.0)
        self._p_d = self.DeclareDiscreteState(p_d)
        self._p_d_dot = self.DeclareDiscreteState(p_d_dot)
        self._p_d_next = self.DeclareDiscreteState(p_d_next)
        # The sample time [s] the state holds the path at: each update checks that
        # it is the update's own time (a Context whose time was moved without
        # initialising would otherwise read another time's path silently).
        self._sample = self.DeclareDiscreteState(np.zeros(1))
        self.DeclareStateOutputPort("p_d", self._p_d)
        self.DeclareStateOutputPort("p_d_dot", self._p_d_dot)
        self.DeclareStateOutputPort("p_d_next", self._p_d_next)
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        self.DeclarePeriodicDiscreteUpdateEvent(self._T, 0.0, self._advance)

    @property
    def path(self) -> PaperPath:
        return self._path

    def _values(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p_d, p_d_dot = self._path.evaluate(t)
        return p_d, p_d_dot, self._path.evaluate(t + self._T)[0]

    def _write(self, discrete_state, t: float) -> None:
        p_d, p_d_dot, p_d_next = self._values(t)
        discrete_state.get_mutable_vector(self._p_d).SetFromVector(p_d)
        discrete_state.get_mutable_vector(self._p_d_dot).SetFromVector(p_d_dot)
        discrete_state.get_mutable_vector(self._p_d_next).SetFromVector(p_d_next)
        discrete_state.get_mutable_vector(self._sample).SetAtIndex(0, t)

    def _start(self, context, discrete_state):
        # The Simulator triggers a periodic event at t0 itself when t0 is a sample:
        # it looks for the next one from just before t0.
        t0 = context.get_time()
        self._write(discrete_state, next_sample_time(self._T, math.nextafter(t0, -math.inf)))

    def _advance(self, context, discrete_state):
        t = context.get_time()
        held = context.get_discrete_state(self._sample).GetAtIndex(0)
        if held != t:
            raise RuntimeError(
                f"the trajectory source holds the path at t = {held!r} s but is sampled at"
                f" {t!r} s: initialise the Simulator (or the Context's events) after"
                " setting its time"
            )
        self._write(discrete_state, next_sample_time(self._T, t))
