"""The compiled box and tube of a step behind the servo (maths/step_terms.py
step_box, braking_rate_limit, lookahead_tube_into, as StepBox and Tube call
them) against laws/problem.py's numpy functions, byte for byte (the dynamic loop's
numbers must not move by them)."""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.problem import (
    braking_box,
    lookahead_tube,
    rate_limited_box,
    step_box,
)
from drake_constrained.laws.step_problem import StepBox, Tube
from drake_constrained.maths.robot import load_arm


@pytest.fixture(scope="module")
def arm():
    return load_arm()


def _same(a, b) -> bool:
    return all(x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True))


def test_the_box_is_numpys_byte_for_byte(arm):
    rng = np.random.default_rng(11)
    speed = np.full(arm.n, 0.5)
    a_max, period, lead = 3.0, 0.01, 0.0009
    box = StepBox(arm, period, speed, a_max, lead)
    empties = 0
    for k in range(2000):
        theta = rng.uniform(arm.q_lower - 0.05, arm.q_upper + 0.05)
        if k % 10 == 0:
            theta = arm.q_upper.copy()  # ties at the limits
        T = period if k % 2 else rng.uniform(0.005, period)
        previous = rng.uniform(-0.6, 0.6, arm.n)
        lower, upper = step_box(arm, theta, T, speed)
        empty = bool(np.any(lower > upper))
        lower = np.minimum(lower, upper)
        got = box.bounds(theta, T)
        assert _same(got[:2], (lower, upper)) and got[2] == empty
        empties += empty
        expected = rate_limited_box(
            *braking_box(arm, theta, lower, upper, a_max, box.braking_delay),
            previous,
            a_max * period,
        )
        assert _same(box.bounds(theta, T, previous)[:2], expected)
        assert _same(box.limit(theta, lower, upper, previous), expected)
    assert empties > 0  # theta past its limits by more than v T: some boxes empty


def test_the_lookahead_tube_is_numpys_byte_for_byte():
    rng = np.random.default_rng(12)
    delta = 1e-3
    for k in range(2000):
        tau, T = rng.uniform(0.01, 0.2), rng.uniform(0.005, 0.01)
        p_e0 = rng.normal(size=3)
        p_d_next = p_e0 + rng.uniform(-2 * delta, 2 * delta, 3)
        p_d_dot = rng.normal(scale=0.05, size=3)
        ahead = None if k % 2 else p_d_next + rng.normal(scale=delta, size=3)
        expected = lookahead_tube(p_e0, p_d_next, p_d_dot, delta, T, tau, ahead)
        tube = Tube(delta, tau)
        assert _same(tube.position_bounds(p_e0, p_d_next, p_d_dot, T, ahead), expected)
        velocity = tuple((bound - p_e0) / T for bound in expected)
        assert _same(tube.velocity_rows(p_e0, p_d_next, p_d_dot, T, ahead), velocity)
