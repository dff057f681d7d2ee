"""Closed-loop kinematic control (eqs. 22-32) in the Drake Diagram, and where it
goes unstable as K_r grows."""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.kinematic import TABLE2_GAINS
from drake_constrained.laws.problem import ControlProblem, StepResult, speed_limit
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies.stability import (
    lagged_gain_limit,
    null_space_gain_limit,
    servo_lag_map,
)
from drake_constrained.systems.controllers.kinematic import KinematicController
from drake_constrained.systems.internal_loop import coriolis_torque_bound, servo_acceleration_bound


def run(arm, **overrides):
    scenario = load_scenario("case1", overrides)
    return simulate(scenario=scenario, arm=arm)


@pytest.mark.parametrize("experiment", sorted(TABLE2_GAINS))
def test_table2_gains_track_and_hold_the_plane_for_40_s(arm, experiment):
    K_k, K_r = TABLE2_GAINS[experiment]
    result = run(arm, **{"controller.K_k": K_k, "controller.K_r": K_r})
    s = result.summary
    assert s.steps == 4000
    assert s.tracking_error_max_after_1s_m < 1e-3
    assert s.constraint_violation_max < 1e-6
    assert s.solver_failures == 0
    assert s.joint_limit_violations == 0
    # The integral is of the logged samples, over the whole 40 s.
    assert result.t[-1] == pytest.approx(40.0)
    assert s.W_r == pytest.approx(np.trapezoid(result.w_r, result.t))


def test_gradient_gains_raise_the_indices(arm):
    plain = run(arm, duration=10.0).summary
    k_gain = run(arm, duration=10.0, **{"controller.K_k": 5.0}).summary
    r_gain = run(arm, duration=10.0, **{"controller.K_r": 0.5}).summary
    # The paper: "increasing K_k does not change significantly the manipulability".
    assert k_gain.W_k > 1.001 * plain.W_k
    assert r_gain.W_r > plain.W_r


def test_command_meets_the_constraint_and_the_task_exactly(arm, q0):
    scenario = load_scenario("case1")
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = KinematicController(problem, 0.01, K_k=1.0, K_r=0.3)
    rng = np.random.default_rng(3)
    theta = q0 + 0.05 * rng.standard_normal(7)
    p_d = problem.kinematics.at(theta).p_WE + [0.002, -0.001, 0.003]
    p_d_dot = np.array([0.01, 0.02, -0.01])
    qd = controller.command(theta, p_d, p_d_dot)
    cfg = problem.kinematics.at(theta)
    f = problem.constraint.residual(cfg)
    A = problem.constraint.jacobian(cfg)
    np.testing.assert_allclose(A @ qd[:4], -problem.constraint.gain * f, atol=1e-12)
    u_p = controller.K_p * (p_d - cfg.p_WE) + p_d_dot
    np.testing.assert_allclose(cfg.Jv_WE @ qd, u_p, atol=1e-12)


def test_body_kind_keeps_the_velocity_residual_zero(arm):
    result = run(arm, duration=5.0, **{"constraint.kind": "body"})
    s = result.summary
    assert s.constraint_violation_kind == "velocity A(theta_n) theta_dot_d [m/s]"
    assert s.constraint_violation_max < 1e-12
    assert s.tracking_error_max_after_1s_m < 1e-3


def test_dynamic_internal_loop_tracks_with_a_lag(arm):
    ideal = run(arm, duration=5.0).summary
    dynamic = run(arm, duration=5.0, **{"internal_loop.kind": "dynamic"}).summary
    assert dynamic.tracking_error_max_after_1s_m < 1e-3
    assert dynamic.constraint_violation_max < 1e-6
    # What the ideal loop hides: the servo's lag shows as extra tracking error.
    assert dynamic.tracking_error_rms_m > 1.5 * ideal.tracking_error_rms_m


def test_kr_stability_boundary_matches_the_linearised_prediction(arm):
    """K_r* = 2 / (T |lambda|) predicts where the ideal loop diverges (see stability.py)."""
    settled = run(arm, duration=10.0, **{"controller.K_r": 200.0})
    scenario = settled.scenario
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    K_star = null_space_gain_limit(problem, settled.theta[-1], scenario.period)
    assert 3000 < K_star < 15000  # measured here: ~7000 for T = 0.01 s
    below = run(arm, duration=10.0, **{"controller.K_r": 0.6 * K_star}).summary
    above = run(arm, duration=10.0, **{"controller.K_r": 1.3 * K_star}).summary
    assert below.tracking_error_max_after_1s_m < 1e-3
    assert above.tracking_error_max_after_1s_m > 0.1


def test_kr_stability_boundary_of_the_dynamic_loop_is_torque_saturation(arm):
    """The dynamic loop's lower boundary comes from the effort limits, not the lag:
    K_r = 3000 diverges with the servo saturated most of the run, and tracks to a
    few mm with the limits lifted (the same servo, the same lag, no saturation)."""
    loop = {"internal_loop.kind": "dynamic", "duration": 10.0, "controller.K_r": 3000.0}
    stable = run(arm, **{**loop, "controller.K_r": 300.0}).summary
    assert stable.tracking_error_max_after_1s_m < 1e-3
    limited = run(arm, **loop).summary
    assert limited.tracking_error_max_after_1s_m > 0.1
    assert limited.saturation.fraction > 0.5
    lifted = run(arm, **loop, **{"internal_loop.effort_limit_scale": 1000.0}).summary
    assert lifted.saturation.fraction == 0.0
    assert lifted.tracking_error_max_after_1s_m < 0.01


def test_servo_lag_map_matches_the_servo_stepped_by_hand():
    """The closed form of one period behind the servo against its plant steps."""
    T, K_v, dt, g = 0.01, 100.0, 0.001, -150.0
    M = servo_lag_map(g, T, K_v, dt)
    for x0, v0 in ((1.0, 0.0), (0.0, 1.0), (0.3, -2.0)):
        x, v, u = x0, v0, g * x0
        for _ in range(10):
            v = v + dt * K_v * (u - v)
            x = x + dt * v
        np.testing.assert_allclose(M @ [x0, v0], [x, v], rtol=1e-12, atol=1e-15)


def test_a_linear_model_of_the_lag_raises_the_boundary():
    """Behind the servo the mode tolerates more gain than the ideal loop's
    2 / (T |lambda|), and the returned limit is where the spectral radius crosses 1."""
    lam, T, K_v, dt = -0.0287, 0.01, 100.0, 0.001
    limit = lagged_gain_limit(lam, T, K_v, dt)
    assert limit > 2.0 / (T * abs(lam))

    def radius(K_r):
        return np.abs(np.linalg.eigvals(servo_lag_map(K_r * lam, T, K_v, dt))).max()

    assert radius(0.999 * limit) < 1.0 < radius(1.001 * limit)
    # A deadbeat servo (K_v dt = 1) at 1000 plant steps per period is the ideal loop.
    assert lagged_gain_limit(lam, T, 1000 / T, T / 1000) == pytest.approx(
        2.0 / (T * abs(lam)), rel=1e-2
    )


def test_bounded_law_stays_bounded_at_a_gain_where_the_papers_law_diverges(arm):
    """K_r = 1e5: the paper's step overshoots w_r's maximum by far and diverges; the
    bounded step holds every requirement of issue 13 (speeds, tracking, plane, W_r)."""
    gains = {"controller.K_r": 1e5, "duration": 3.0}
    paper = run(arm, **gains).summary
    assert paper.tracking_error_max_m > 0.01 or not np.isfinite(paper.W_r)
    bounded = run(arm, **gains, **{"controller.null_space": "bounded"})
    s = bounded.summary
    bound = bounded.scenario.controller.velocity_bound
    assert np.abs(bounded.theta_dot_d).max() <= bound * (1 + 1e-12)
    assert s.tracking_error_max_m < 1e-3
    assert s.constraint_violation_max < 1e-6
    assert s.W_r > run(arm, duration=3.0).summary.W_r
    # It settles: the self-motion slows to the path's pace instead of chattering.
    assert np.abs(bounded.theta_dot_d[-50:]).max() < 0.2 * bound


def test_bounded_step_stops_at_the_maximum_along_its_direction(arm):
    """Near w_r's maximum, with no tracking to do, the paper's step passes the
    maximum of w_r along the null-space direction and the bounded one does not:
    checked against w_r sampled along that line, not against the law's own secant."""
    settled = run(arm, duration=3.0, **{"controller.K_r": 1e5, "controller.null_space": "bounded"})
    theta = settled.theta[-1]
    scenario = settled.scenario
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    T = scenario.period
    p_e = problem.kinematics.at(theta).p_WE
    still = np.zeros(3)
    paper = KinematicController(problem, T, K_r=1e5).command(theta, p_e, still)
    bounded = KinematicController(problem, T, K_r=1e5, null_space="bounded").command(
        theta, p_e, still
    )
    direction = paper / np.linalg.norm(paper)
    # The bounded step is along the paper's direction (plus a tiny correction).
    assert abs(direction @ bounded) > 0.999 * np.linalg.norm(bounded)

    def w_r_at(s):
        cfg = problem.kinematics.at(theta + s * direction)
        return evaluate_indices(cfg, problem.constraint).w_r

    lengths = np.linspace(0.0, 1.5 * T * np.linalg.norm(paper), 3001)
    s_max = lengths[np.argmax([w_r_at(s) for s in lengths])]
    assert T * np.linalg.norm(paper) > 2 * s_max  # the paper's step overshoots
    step = T * (direction @ bounded)
    assert 0 < step <= s_max + 2 * (lengths[1] - lengths[0])
    assert w_r_at(step) > w_r_at(0.0)


@pytest.mark.parametrize("joint, side", [(1, "upper"), (2, "lower"), (3, "lower")])
def test_bounded_step_stops_at_a_joint_limit(arm, q0, joint, side):
    """A joint 0.1 mrad inside a limit the paper's step would cross by metres:
    the bounded step reaches the limit, no further (up to its 2nd-order correction)."""
    theta = q0.copy()
    theta[joint] = arm.q_upper[joint] - 1e-4 if side == "upper" else arm.q_lower[joint] + 1e-4
    problem = ControlProblem.create(arm, load_scenario("case1").constraint, theta)
    T = 0.01
    p_e = problem.kinematics.at(theta).p_WE
    paper = KinematicController(problem, T, K_r=1e5).command(theta, p_e, np.zeros(3))
    bounded = KinematicController(problem, T, K_r=1e5, null_space="bounded").command(
        theta, p_e, np.zeros(3)
    )
    room = (
        arm.q_upper[joint] - theta[joint] if side == "upper" else theta[joint] - arm.q_lower[joint]
    )
    outward = 1.0 if side == "upper" else -1.0
    assert outward * T * paper[joint] > 100 * room
    assert outward * T * bounded[joint] == pytest.approx(room, abs=1e-3 * room)


def test_bounded_law_meets_the_requirements_in_the_dynamic_loop(arm):
    """K_r = 1e5 behind the torque-limited servo: the bounded step used to jump to
    the speed bound at once (s1 asked 1.35x its limit, the arm at 0.71 rad/s, the
    plane left by 5.1e-6 m). Rate-limited to what the effort limits
    leave after gravity, with the servo's velocity error fed forward, it meets every
    requirement; without the feed-forward the plane alone is lost (servo lag and
    Coriolis terms in the constraint direction)."""
    dynamic = {"internal_loop.kind": "dynamic", "duration": 3.0}
    gains = {"controller.K_r": 1e5, "controller.null_space": "bounded", **dynamic}
    result = run(arm, **gains)
    s = result.summary
    assert s.saturation.fraction == 0.0
    assert max(s.saturation.max_over_limit) < 1.0
    bound = result.scenario.controller.velocity_bound
    assert s.joint_speed_max <= bound * (1 + 1e-3)  # the arm's, not the command's
    assert s.tracking_error_max_m < 1e-3
    assert s.constraint_violation_max < 1e-6
    assert s.W_r > run(arm, **dynamic).summary.W_r
    without = run(arm, **gains, **{"controller.servo_feedforward": False}).summary
    assert without.constraint_violation_max > 1e-6
    assert without.saturation.fraction == 0.0


@pytest.mark.parametrize("scale, saturates", [(1.0, False), (1.3, True)])
def test_servo_acceleration_bound_is_what_the_effort_limits_allow(arm, scale, saturates):
    """A command ramped at a_max per joint, with the signs that load s1 against
    gravity the most, asks s1 for about its limit through the dynamic loop's servo
    (its lag, its 1 kHz steps): within it at a_max, beyond it at 1.3 a_max."""
    scenario = load_scenario("case1", {"internal_loop.kind": "dynamic", "duration": 0.12})
    loop = scenario.internal_loop
    a_max = servo_acceleration_bound(
        arm,
        np.asarray(scenario.q0),
        servo_gain=loop.servo_gain,
        time_step=loop.time_step,
        period=scenario.period,
        coriolis_speeds=speed_limit(arm, 0.5),
    )
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(np.asarray(scenario.q0)))
    M = plant.CalcMassMatrix(context)[np.ix_(arm.v_indices, arm.v_indices)]
    gravity_s1 = plant.CalcGravityGeneralizedForces(context)[arm.v_indices][1]
    # The servo asks M alpha - tau_g: alpha against gravity's sign loads s1 most.
    direction = -np.sign(gravity_s1) * np.sign(M[1])

    class Ramp(KinematicController):
        def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None):
            return StepResult(previous + scale * a_max * self.period * direction)

    result = simulate(
        scenario=scenario, arm=arm, controller_factory=lambda problem, T: Ramp(problem, T)
    )
    s1 = result.summary.saturation.max_over_limit[1]
    assert (s1 > 1.0) == saturates
    assert s1 > 0.9  # the bound is not loose either


def test_summary_reports_the_acceleration_bound_the_law_ran_with():
    """Unset in the scenario (null), derived from the effort limits in the dynamic
    loop: the summary says which value was used; none in the ideal loop; a value set
    in the scenario is reported as set."""
    from drake_constrained.maths.robot import load_arm

    base = {"controller.null_space": "bounded", "duration": 0.05}
    dynamic = load_scenario("case1", {**base, "internal_loop.kind": "dynamic"})
    loop = dynamic.internal_loop
    arm = load_arm(dynamic.robot)
    # The Drake servo asks for the Coriolis terms too: less headroom at the speed
    # bound than the Python servo's, which leaves them.
    expected = servo_acceleration_bound(
        arm,
        np.asarray(dynamic.q0),
        servo_gain=loop.servo_gain,
        time_step=loop.time_step,
        period=dynamic.period,
        coriolis_speeds=speed_limit(arm, dynamic.controller.velocity_bound),
    )
    assert simulate(scenario=dynamic).summary.acceleration_bound.used == expected > 0
    python = load_scenario("case1", {**base, "internal_loop.kind": "dynamic-python"})
    before = servo_acceleration_bound(
        arm,
        np.asarray(python.q0),
        servo_gain=loop.servo_gain,
        time_step=loop.time_step,
        period=python.period,
    )
    assert simulate(scenario=python).summary.acceleration_bound.used == before > expected
    ideal = simulate(scenario=load_scenario("case1", base)).summary
    assert ideal.acceleration_bound.used is None  # the key there, null: unbounded
    chosen = load_scenario("case1", {**base, "controller.acceleration_bound": 0.7})
    assert simulate(scenario=chosen).summary.acceleration_bound.used == 0.7


def test_coriolis_torque_bound_covers_every_speed_within_the_box(arm):
    """max |C(q, v) v| over |v_j| <= 0.5 rad/s: above Drake's bias term at every
    corner of the box and at random speeds inside it, and close to the largest of
    them on s1 (the joint whose headroom binds)."""
    import itertools

    q0 = np.asarray(load_scenario("case1").q0)
    speeds = np.full(arm.n, 0.5)
    bound = coriolis_torque_bound(arm, q0, speeds)
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q0)
    seen = np.zeros(arm.n)
    rng = np.random.default_rng(0)
    corners = [speeds * np.array(signs) for signs in itertools.product((-1, 1), repeat=7)]
    for v in [*corners, *rng.uniform(-speeds, speeds, (200, arm.n))]:
        plant.SetVelocities(context, v)
        seen = np.maximum(seen, np.abs(plant.CalcBiasTerm(context)))
    assert np.all(bound >= seen - 1e-12)
    assert seen[1] > 0.9 * bound[1]
