"""The per-step problem's description (laws/step_problem.py) against eqs. 39-42 written
out joint by joint, and its compiled box against its numpy one."""

import numpy as np
import pytest

from drake_constrained.laws.problem import ControlProblem, IndexScales
from drake_constrained.laws.step_problem import StepObjective, StepProblem
from drake_constrained.scenario import load_scenario


@pytest.fixture(scope="module")
def problem(arm):
    scenario = load_scenario("case1", {})
    return ControlProblem.create(arm, scenario.constraint, scenario.q0)


def _box_by_joint(arm, theta, T, v):
    lower, upper = np.empty(arm.n), np.empty(arm.n)
    for i in range(arm.n):
        lower[i] = max(-v[i], (arm.q_lower[i] - theta[i]) / T)
        upper[i] = min(v[i], (arm.q_upper[i] - theta[i]) / T)
    return lower, upper


def test_box_is_eqs_41_42_and_the_compiled_one_is_the_same(problem):
    arm = problem.arm
    speed = np.full(arm.n, 0.5)
    step = StepProblem.create(problem, 0.01, speed, 1e-3, StepObjective(0.5))
    rng = np.random.default_rng(3)
    for _ in range(20):
        # Some configurations within v T of a limit, so the limits bind.
        theta = arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower)
        j = rng.integers(arm.n)
        theta[j] = arm.q_upper[j] - 0.002 if rng.random() < 0.5 else arm.q_lower[j] + 0.002
        lower, upper, empty = step.box.bounds(theta)
        expected = _box_by_joint(arm, theta, 0.01, speed)
        assert not empty
        np.testing.assert_array_equal(lower, expected[0])
        np.testing.assert_array_equal(upper, expected[1])
        lo, hi = np.empty(arm.n), np.empty(arm.n)
        step.box.bounds_into(theta, lo, hi)
        np.testing.assert_array_equal(lo, lower)
        np.testing.assert_array_equal(hi, upper)


def test_an_empty_box_is_flagged_and_becomes_its_upper_bounds(problem):
    arm = problem.arm
    step = StepProblem.create(problem, 0.01, np.full(arm.n, 0.5), 1e-3, StepObjective(0.5))
    theta = 0.5 * (arm.q_lower + arm.q_upper)
    theta[2] = arm.q_upper[2] + 0.1  # 0.1 rad past the limit: beyond v T = 5 mrad
    lower, upper, empty = step.box.bounds(theta)
    assert empty
    assert lower[2] == upper[2] == pytest.approx(-0.1 / 0.01)
    assert np.all(lower <= upper)


def test_rate_limited_box_keeps_the_change_within_a_max_T(problem):
    arm = problem.arm
    a_max, T = 20.0, 0.01
    step = StepProblem.create(
        problem, T, np.full(arm.n, 0.5), 1e-3, StepObjective(0.5), acceleration_bound=a_max
    )
    theta = 0.5 * (arm.q_lower + arm.q_upper)
    previous = np.linspace(-0.4, 0.4, arm.n)
    lower, upper, _ = step.box.bounds(theta, previous=previous)
    assert np.all(lower >= previous - a_max * T - 1e-15)
    assert np.all(upper <= previous + a_max * T + 1e-15)
    plain_lower, plain_upper, _ = step.box.bounds(theta)
    assert np.all(lower >= plain_lower) and np.all(upper <= plain_upper)


def test_tube_as_rows_is_the_tube_as_positions_divided_by_T(problem):
    p_e0 = np.array([0.9, -0.4, 0.6])
    p_d_next = p_e0 + np.array([1e-4, -2e-4, 3e-4])
    p_d_dot = np.array([0.01, 0.0, -0.02])
    T = 0.0035
    base = StepProblem.create(problem, 0.01, np.full(problem.arm.n, 0.5), 1e-3, StepObjective(0.5))
    for step in (base, base.behind_servo(0.0065, 0.12)):
        lo, hi = step.tube.position_bounds(p_e0, p_d_next, p_d_dot, T)
        rows_lo, rows_hi = step.tube.velocity_rows(p_e0, p_d_next, p_d_dot, T)
        np.testing.assert_allclose(p_e0 + T * rows_lo, lo, rtol=0, atol=1e-15)
        np.testing.assert_allclose(p_e0 + T * rows_hi, hi, rtol=0, atol=1e-15)
    # Without the look-ahead the tube is p_d(t+T) +- delta; with it, inside that.
    lo, hi = base.tube.position_bounds(None, p_d_next, p_d_dot, T)
    np.testing.assert_allclose(hi - lo, 2e-3)
    ahead = base.behind_servo(0.0065, 0.12).tube.position_bounds(p_e0, p_d_next, p_d_dot, T)
    assert np.all(ahead[0] >= lo) and np.all(ahead[1] <= hi)


def test_objective_weights():
    objective = StepObjective(0.25, IndexScales(2e-4, 0.08), scale=1000.0)
    assert objective.index_weights == pytest.approx((0.25 / 2e-4, 0.75 / 0.08))
    assert objective.minimised_weights == pytest.approx(
        (-1000.0 * 0.25 / 2e-4, -1000.0 * 0.75 / 0.08)
    )
    assert objective.with_alpha(1.0).index_weights == pytest.approx((1.0 / 2e-4, 0.0))
