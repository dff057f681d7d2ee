"""The desired paths of section 7 against closed forms and finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drake_constrained.maths.path import PaperPath, PathShape

P0 = (0.9, -0.4, 0.6)


@pytest.mark.parametrize("shape", list(PathShape))
def test_path_starts_at_p0_and_closes_after_one_period(shape):
    path = PaperPath(P0, shape)
    np.testing.assert_allclose(path.evaluate(0.0)[0], P0, atol=1e-15)
    np.testing.assert_allclose(path.evaluate(40.0)[0], P0, atol=1e-12)


def test_case1_is_equation_47():
    path = PaperPath(P0, PathShape.SMOOTH)
    t = 7.3
    w = 2 * math.pi / 40
    expected = np.array(P0) + 1e-3 * np.array(
        [15 * math.sin(w * t), 66 * math.cos(2 * w * t) - 66, 30 * math.sin(2 * w * t)]
    )
    np.testing.assert_allclose(path.evaluate(t)[0], expected, atol=1e-15)


@pytest.mark.parametrize("shape", list(PathShape))
def test_velocity_is_the_derivative_of_position(shape):
    path = PaperPath(P0, shape)
    h = 1e-6
    times = np.linspace(0.3, 39.7, 57)
    # Case II's corners are at multiples of 5 s; a central difference straddles them.
    times = times[np.abs(times / 5.0 - np.round(times / 5.0)) > 1e-3]
    for t in times:
        numeric = (path.evaluate(t + h)[0] - path.evaluate(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(path.evaluate(t)[1], numeric, atol=1e-7)


def test_case2_is_piecewise_linear_with_corners_and_right_derivatives():
    path = PaperPath(P0, PathShape.TRIANGLE)
    # x is a triangle wave of period 40 s: peak 15 mm at t = 10 s, linear in between.
    np.testing.assert_allclose(path.evaluate(10.0)[0][0] - P0[0], 0.015, atol=1e-15)
    np.testing.assert_allclose(path.evaluate(5.0)[0][0] - P0[0], 0.0075, atol=1e-12)
    # At the corner t = 10 s the x velocity jumps from + to -; we take the right one.
    slope = 0.015 / 10.0
    assert path.evaluate(10.0)[1][0] == pytest.approx(-slope)
    assert path.evaluate(10.0 - 1e-3)[1][0] == pytest.approx(slope)
    # z = 30 tri_sin(2 w t) mm has its corner at t = 5 s.
    assert path.evaluate(5.0)[1][2] == pytest.approx(-0.030 / 5.0)


def _probe_diagram(path, T):
    """The source wired to a probe with the controllers' periodic update (T, 0) that
    records its time and the three ports, and to a logger publishing every T."""
    from pydrake.systems.framework import DiagramBuilder, LeafSystem
    from pydrake.systems.primitives import LogVectorOutput

    from drake_constrained.systems.trajectory import TrajectorySource

    class Probe(LeafSystem):
        def __init__(self):
            super().__init__()
            self.ports = [self.DeclareVectorInputPort(name, 3) for name in NAMES]
            self.seen = []
            self.DeclareDiscreteState(1)
            self.DeclarePeriodicDiscreteUpdateEvent(T, 0.0, self._update)

        def _update(self, context, discrete_state):
            values = [port.Eval(context).copy() for port in self.ports]
            self.seen.append((context.get_time(), values))

    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(path, T))
    probe = builder.AddSystem(Probe())
    for name, port in zip(NAMES, probe.ports, strict=True):
        builder.Connect(source.GetOutputPort(name), port)
    logger = LogVectorOutput(source.GetOutputPort("p_d"), builder, T)
    return builder.Build(), probe, logger


NAMES = ("p_d", "p_d_dot", "p_d_next")


def _expected(path, t, T):
    return path.evaluate(t)[0], path.evaluate(t)[1], path.evaluate(t + T)[0]


@pytest.mark.parametrize("T", [0.01, 0.003])
def test_the_source_gives_each_sample_the_path_at_that_very_time(T):
    # The ports are state (read without a Python call): at every periodic update of
    # a controller, and at every logger sample, they hold the path at the event's
    # own time bit for bit, as ports that evaluate p_d(t) at each read did. Two
    # Simulators advanced interleaved, started at a sample, between samples, just
    # past one (0.1 + 0.2), and one re-initialised at another time.
    from pydrake.systems.analysis import Simulator

    path = PaperPath(p0=P0, shape=PathShape.TRIANGLE)
    diagram, probe, logger = _probe_diagram(path, T)
    for starts in ((0.0, 0.5), (0.0123, 0.1 + 0.2), (7.0, 3.7)):
        sims = []
        for t0 in starts:
            sim = Simulator(diagram)
            sim.get_mutable_context().SetTime(t0)
            sim.Initialize()
            sims.append(sim)
        seen = {id(sim): [] for sim in sims}
        for step in range(1, 40):
            for t0, sim in zip(starts, sims, strict=True):
                probe.seen.clear()
                sim.AdvanceTo(t0 + step * T / 3.0)
                seen[id(sim)] += probe.seen
        for t0, sim in zip(starts, sims, strict=True):
            times = [t for t, _ in seen[id(sim)]]
            assert len(times) >= 10 and times[0] >= t0
            for t, values in seen[id(sim)]:
                for name, value, expected in zip(NAMES, values, _expected(path, t, T), strict=True):
                    assert np.array_equal(value, expected), (name, t0, t)
            log = logger.FindLog(sim.get_context())
            for k, t in enumerate(log.sample_times()):
                assert np.array_equal(log.data()[:, k], path.evaluate(t)[0]), (t0, t)


def test_next_sample_time_is_drakes_event_time():
    # The times a periodic event fires at, from a Simulator, against
    # next_sample_time from the previous one (the source's prediction).
    from pydrake.systems.analysis import Simulator

    from drake_constrained.systems.trajectory import next_sample_time

    path = PaperPath(p0=P0, shape=PathShape.SMOOTH)
    for T in (0.01, 0.003, 0.007):
        diagram, probe, _ = _probe_diagram(path, T)
        sim = Simulator(diagram)
        sim.Initialize()
        sim.AdvanceTo(2000 * T)
        times = [t for t, _ in probe.seen]
        assert len(times) == 2000  # 0 .. 1999 T: AdvanceTo stops before the updates at its end
        assert all(next_sample_time(T, a) == b for a, b in zip(times, times[1:], strict=False))
        # At least one sample where t + T is not the next sample (why the source
        # evaluates p_d(t + T) and p_d(t_next) separately).
        assert any(a + T != b for a, b in zip(times, times[1:], strict=False))


def test_a_context_moved_without_initialising_is_refused():
    from pydrake.systems.analysis import Simulator

    path = PaperPath(p0=P0, shape=PathShape.TRIANGLE)
    diagram, _, _ = _probe_diagram(path, 0.01)
    sim = Simulator(diagram)
    sim.Initialize()
    sim.AdvanceTo(0.05)
    sim.get_mutable_context().SetTime(1.0)
    with pytest.raises(RuntimeError, match="[Ii]nitiali[sz]e"):
        sim.AdvanceTo(1.05)
