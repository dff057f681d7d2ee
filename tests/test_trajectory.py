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


def _paper_path_as_written(path, t):
    # Eq. 47 and case II as the path computed them before their constants were
    # computed once (700a7f2's PaperPath.evaluate): the numbers to keep.
    w = 2.0 * math.pi / path.period
    ax, ay, az = path.amplitude
    if PathShape(path.shape) is PathShape.SMOOTH:
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        p = (ax * s1, ay * (c2 - 1.0), az * s2)
        v = (ax * w * c1, -2 * ay * w * s2, 2 * az * w * c2)
    else:
        tri = [
            (2.0 / math.pi) * math.asin(max(-1.0, min(1.0, math.sin(x))))
            for x in (w * t, 2 * w * t, 2 * w * t + math.pi / 2)
        ]
        slope = []
        for x in (w * t, 2 * w * t, 2 * w * t + math.pi / 2):
            c = math.cos(x)
            if abs(c) < 1e-12:
                c = -math.sin(x)
            slope.append(math.copysign(2.0 / math.pi, c))
        p = (ax * tri[0], ay * (tri[2] - 1.0), az * tri[1])
        v = (ax * w * slope[0], 2 * ay * w * slope[2], 2 * az * w * slope[1])
    return np.asarray(path.p0) + np.array(p), np.array(v)


@pytest.mark.parametrize("shape", list(PathShape))
def test_the_path_gives_the_numbers_of_its_formula_bit_for_bit(shape):
    # evaluate() reads omega, p0 and the shape computed once: the same operations
    # in the same order as the formula evaluated whole, so the same bits, at the
    # control samples, a step after them (an ulp apart), corners and odd times.
    rng = np.random.default_rng(7)
    for period, p0 in ((40.0, P0), (7.3, (0, 1, -2)), (40.0, tuple(np.array(P0) * 1.1))):
        path = PaperPath(p0, shape, period=period)
        samples = [n * 0.01 for n in range(0, 4001, 37)] + [n * 0.01 + 0.01 for n in range(200)]
        samples += [5.0, 10.0, 20.0, -3.0, 1e4] + list(rng.uniform(-50.0, 100.0, 200))
        for t in samples:
            mine, expected = path.evaluate(t), _paper_path_as_written(path, t)
            for a, b in zip(mine, expected, strict=True):
                assert a.dtype == b.dtype and a.shape == b.shape == (3,)
                assert a.tobytes() == b.tobytes(), (shape, period, t)


def test_the_source_gives_each_context_the_path_at_its_own_time():
    # The source keeps its last evaluations (one step reads p_d, p_d_dot and
    # p_d(t + T)): two Contexts at different times, read in turns, each get the
    # path's own numbers bit for bit.
    from drake_constrained.systems.trajectory import TrajectorySource

    path = PaperPath(p0=P0, shape=PathShape.TRIANGLE)
    T = 0.01
    source = TrajectorySource(path, T)
    contexts = [source.CreateDefaultContext() for _ in range(2)]
    for t in (0.0, 3.7, 0.01, 3.71, 9.995, 0.0, 3.7, 10.005):
        for i, context in enumerate(contexts):
            time = t + 5.0 * i
            context.SetTime(time)
            for name, expected in (
                ("p_d", path.evaluate(time)[0]),
                ("p_d_dot", path.evaluate(time)[1]),
                ("p_d_next", path.evaluate(time + T)[0]),
            ):
                value = source.GetOutputPort(name).Eval(context)
                assert np.array_equal(value, expected), (name, time)
            # The three in one port (what the closed loop's controller reads).
            joined = source.GetOutputPort("path").Eval(context)
            expected = np.concatenate((*path.evaluate(time), path.evaluate(time + T)[0]))
            assert joined.tobytes() == expected.tobytes(), time


def test_the_split_path_ports_give_the_source_s_numbers():
    # add_trajectory: the controller's three inputs from the C++ split of the
    # source's path port, the same bits as the three Python ports at any time.
    from pydrake.systems.framework import DiagramBuilder

    from drake_constrained.systems.trajectory import NAMES, add_trajectory

    builder = DiagramBuilder()
    path = PaperPath(p0=P0, shape=PathShape.SMOOTH)
    ports = add_trajectory(builder, path, 0.01)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    for time in (0.0, 0.01, 0.03, 0.1 + 0.2, 39.99, 12.345):
        context.SetTime(time)
        source_context = ports.source.GetMyContextFromRoot(context)
        for name in NAMES:
            port = getattr(ports, name)
            split = port.Eval(port.get_system().GetMyContextFromRoot(context))
            own = ports.source.GetOutputPort(name).Eval(source_context)
            assert split.tobytes() == own.tobytes(), (name, time)


@pytest.mark.parametrize(
    "overrides",
    [
        {"controller.kind": "sqp", "controller.solver": "sqp-daqp", "duration": 0.5},
        {"controller.kind": "qp", "internal_loop.kind": "dynamic", "duration": 0.2},
        # The watch stops this one early (tests/test_divergence.py): run twice,
        # screened then watched, its logs end at the failing sample.
        {"controller.K_r": 7500.0, "duration": 3.0},
    ],
    ids=["ideal", "dynamic", "stopped"],
)
def test_a_run_logs_the_path_at_its_sample_times_bit_for_bit(overrides):
    # The closed loop reads the path through the source's one port and its C++
    # split (add_trajectory); the p_d log is the path at the logged times.
    from drake_constrained.maths.robot import load_arm
    from drake_constrained.scenario import load_scenario
    from drake_constrained.simulation import make_path, simulate
    from drake_constrained.systems.controllers import ControlProblem

    scenario = load_scenario("case1", overrides)
    result = simulate(scenario=scenario)
    assert result.summary.stopped == ("controller.K_r" in overrides)
    assert len(result.t) == len(result.status) + 1
    problem = ControlProblem.create(load_arm(scenario.robot), scenario.constraint, scenario.q0)
    path = make_path(scenario, problem)
    expected = np.array([path.evaluate(t)[0] for t in result.t])
    assert result.p_d.tobytes() == expected.tobytes()
