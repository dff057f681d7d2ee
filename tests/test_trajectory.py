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
