"""What reading the path costs per control step: the trajectory source's three
Python output ports (systems/trajectory.py) against the same path as state output
ports set by one periodic Python update per step, in one process.

    .venv/bin/python benchmarks/trajectory_source.py [--seconds S] [--rounds N]

A diagram of a source and a probe with the controllers' periodic update at T that
evaluates the three ports (as the controller's shell does); CPU time
(``time.process_time``) per control step [us], best of ``--rounds``, the variants
in rotation. Issue 24's seventh session tried the state ports (one Python call per
step for the path instead of three, bit for bit at every sample: the next sample
time as Drake's ``GetNextSampleTime`` computes it) and measured them slower: a
Python discrete update costs more than three Python output ports (load 27: 19.1
against 13.9 us per step, the probe's own update included), so the source kept
its ports. Since i26s the closed loop reads the source's ``path`` port (the three
in one Python call) through a C++ ``Demultiplexer`` (``add_trajectory``): the
first variant, timed against the other two.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_constrained.maths.path import PaperPath, PathShape
from drake_constrained.systems.trajectory import TrajectorySource, add_trajectory

NAMES = ("p_d", "p_d_dot", "p_d_next")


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


class StatePortsSource(LeafSystem):
    """The source as state output ports, set by one periodic update per control
    step at the next sample time (tried in issue 24's seventh session: bit for bit
    at every sample, but slower, see the module docstring)."""

    def __init__(self, path: PaperPath, period: float):
        super().__init__()
        self._path = path
        self._T = float(period)
        p_d, p_d_dot = path.evaluate(0.0)
        ahead, ahead_dot = path.evaluate(0.0 + self._T)
        self._p_d = self.DeclareDiscreteState(p_d)
        self._p_d_dot = self.DeclareDiscreteState(p_d_dot)
        self._p_d_next = self.DeclareDiscreteState(ahead)
        # [p_d_dot(t + T), t]: the rate at t + T (the next sample is usually t + T
        # to the bit, and then its p_d and p_d_dot are already evaluated), and the
        # sample time [s] the state holds the path at: each update checks that it is
        # the update's own time (a Context whose time was moved without
        # initialising would otherwise read another time's path silently).
        self._ahead = self.DeclareDiscreteState(np.append(ahead_dot, 0.0))
        self.DeclareStateOutputPort("p_d", self._p_d)
        self.DeclareStateOutputPort("p_d_dot", self._p_d_dot)
        self.DeclareStateOutputPort("p_d_next", self._p_d_next)
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        self.DeclarePeriodicDiscreteUpdateEvent(self._T, 0.0, self._advance)

    def _write(self, discrete_state, t: float, now=None) -> None:
        """The path at sample t into the state; ``now``: (p_d, p_d_dot) at t if known."""
        p_d, p_d_dot = self._path.evaluate(t) if now is None else now
        ahead, ahead_dot = self._path.evaluate(t + self._T)
        discrete_state.set_value(self._p_d, p_d)
        discrete_state.set_value(self._p_d_dot, p_d_dot)
        discrete_state.set_value(self._p_d_next, ahead)
        discrete_state.set_value(self._ahead, np.append(ahead_dot, t))

    def _start(self, context, discrete_state):
        # The Simulator triggers a periodic event at t0 itself when t0 is a sample:
        # it looks for the next one from just before t0.
        t0 = context.get_time()
        self._write(discrete_state, next_sample_time(self._T, math.nextafter(t0, -math.inf)))

    def _advance(self, context, discrete_state):
        t = context.get_time()
        values = context.get_discrete_state()
        ahead = values.get_value(self._ahead)
        held = ahead[3]
        if held != t:
            raise RuntimeError(
                f"the trajectory source holds the path at t = {held!r} s but is sampled at"
                f" {t!r} s: initialise the Simulator (or the Context's events) after"
                " setting its time"
            )
        t_next = next_sample_time(self._T, t)
        if t_next == t + self._T:  # evaluated at the last update, as p_d_next
            now = (values.get_value(self._p_d_next).copy(), ahead[:3].copy())
            self._write(discrete_state, t_next, now)
        else:
            self._write(discrete_state, t_next)


class Probe(LeafSystem):
    def __init__(self, period: float):
        super().__init__()
        self.ports = [self.DeclareVectorInputPort(name, 3) for name in NAMES]
        self.seen = []
        self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        self.seen.append([port.Eval(context) for port in self.ports])


def per_step_us(source_class, seconds: float, period: float) -> tuple[float, list]:
    path = PaperPath(p0=(0.9, -0.4, 0.6), shape=PathShape.SMOOTH)
    builder = DiagramBuilder()
    probe = builder.AddSystem(Probe(period))
    if source_class is add_trajectory:  # the path port split in C++ (as built since i26s)
        outputs = add_trajectory(builder, path, period)[1:]
    else:
        source = builder.AddSystem(source_class(path, period))
        outputs = [source.GetOutputPort(name) for name in NAMES]
    for output, port in zip(outputs, probe.ports, strict=True):
        builder.Connect(output, port)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    start = time.process_time()
    simulator.AdvanceTo(seconds)
    return 1e6 * (time.process_time() - start) / round(seconds / period), probe.seen


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=100.0)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    print(f"load average {os.getloadavg()}", flush=True)
    variants = {
        "path port split in C++ (as built)": add_trajectory,
        "three Python output ports": TrajectorySource,
        "state output ports": StatePortsSource,
    }
    figures = {name: [] for name in variants}
    seen = {}
    for _ in range(args.rounds):
        for name, source in variants.items():
            us, seen[name] = per_step_us(source, args.seconds, 0.01)
            figures[name].append(us)
    first, *others = seen.values()
    same = all(
        len(other) == len(first)
        and all(
            np.array_equal(a, b)
            for x, y in zip(first, other, strict=True)
            for a, b in zip(x, y, strict=True)
        )
        for other in others
    )
    for name, values in figures.items():
        print(f"  {name:<34}{min(values):8.1f} us CPU per control step (best of {args.rounds})")
    print(f"  the same values at every sample: {same}")
    print(f"load average {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
