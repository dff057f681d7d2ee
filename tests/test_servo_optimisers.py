"""The per-step optimisers (SQP, QP) behind the dynamic loop's servo.

The servo's lag model against a step-by-step recurrence of the servo law; the
rate-limited box and the look-ahead tube; the step box at every step of a run
(an infeasible box falls back inside it); and the dynamic-loop figures of the
issue on a short run (the 40 s runs: experiments/optimisers_behind_servo.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.problem import ServoLag, StepStatus, lookahead_tube, rate_limited_box
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

T = 0.01


def test_servo_lag_matches_the_servo_stepped_plant_step_by_plant_step():
    rng = np.random.default_rng(3)
    K_v, dt = 100.0, 0.001
    lag = ServoLag.of(K_v, dt, T)
    v0, previous, command = rng.normal(size=(3, 7))
    # The servo law v+ = v + dt K_v (u - v), q+ = q + dt v+; the plant's step at t_n
    # still reads the previous command.
    v, q = v0.copy(), np.zeros(7)
    for j in range(10):
        u = previous if j == 0 else command
        v = v + dt * K_v * (u - v)
        q = q + dt * v
    v1 = lag.first_velocity(v0, previous)
    np.testing.assert_allclose(q, (T - lag.lead) * command + lag.lead * v1, atol=1e-15)
    np.testing.assert_allclose(v, lag.end_velocity(v1, command), atol=1e-14)


def test_servo_lag_refuses_an_unstable_servo():
    with pytest.raises(ValueError, match="servo"):
        ServoLag.of(100.0, 0.02, T)


def test_rate_limited_box_is_inside_both_and_the_step_box_wins_where_they_miss():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a, b = rng.uniform(-1, 1, size=(2, 7))
        lower, upper = np.minimum(a, b), np.maximum(a, b)
        previous = rng.uniform(-1.5, 1.5, 7)
        change = rng.uniform(0.0, 0.5)
        lo, hi = rate_limited_box(lower, upper, previous, change)
        assert np.all(lo <= hi)
        assert np.all(lower <= lo) and np.all(hi <= upper)
        meet = (previous - change <= upper) & (previous + change >= lower)
        # Where they meet: exactly the intersection.
        np.testing.assert_array_equal(lo[meet], np.maximum(lower, previous - change)[meet])
        np.testing.assert_array_equal(hi[meet], np.minimum(upper, previous + change)[meet])
        # Where not: one point of the step box, its end nearest the rate limit's.
        miss = ~meet
        np.testing.assert_array_equal(lo[miss], hi[miss])
        nearest = np.where(previous[miss] > upper[miss], upper[miss], lower[miss])
        np.testing.assert_array_equal(lo[miss], nearest)


def test_lookahead_tube_is_the_tube_without_lookahead_and_inside_it_with():
    rng = np.random.default_rng(1)
    delta = 1e-3
    for _ in range(100):
        p_d_next = rng.normal(size=3)
        p_e0 = p_d_next + rng.uniform(-2 * delta, 2 * delta, 3)
        p_d_dot = rng.normal(scale=0.02, size=3)
        lo, hi = lookahead_tube(p_e0, p_d_next, p_d_dot, delta, 0.0035, 0.0)
        np.testing.assert_allclose(lo, p_d_next - delta, atol=1e-15)
        np.testing.assert_allclose(hi, p_d_next + delta, atol=1e-15)
        lo, hi = lookahead_tube(p_e0, p_d_next, p_d_dot, delta, 0.0035, 0.12)
        assert np.all(p_d_next - delta <= lo) and np.all(lo <= hi)
        assert np.all(hi <= p_d_next + delta)
        # Where the look-ahead's interval meets the tube, an end point inside it,
        # held 0.12 s longer at its mean velocity, stays within delta of p_d there.
        share = 0.0035 / (0.0035 + 0.12)
        ahead = p_d_next + 0.12 * p_d_dot - p_e0
        meet = (p_e0 + share * (ahead - delta) <= p_d_next + delta) & (
            p_e0 + share * (ahead + delta) >= p_d_next - delta
        )
        end = 0.5 * (lo + hi)
        later = end + 0.12 * (end - p_e0) / 0.0035
        miss = np.abs(later - (p_d_next + 0.12 * p_d_dot))
        assert np.all(miss[meet] <= delta * (1 + 1e-9))


def _run(method: dict, alpha: float, duration: float, **extra):
    scenario = load_scenario(
        "case1", {**method, "controller.alpha": alpha, "duration": duration, **extra}
    )
    return scenario, simulate(scenario=scenario)


SQP_DAQP = {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}
QP = {"controller.kind": "qp"}


@pytest.mark.parametrize("method, alpha", [(SQP_DAQP, 0.5), (QP, 0.0), (QP, 0.5), (QP, 1.0)])
def test_behind_the_servo_the_optimisers_keep_tube_plane_limits_and_rate(method, alpha):
    scenario, result = _run(method, alpha, 2.0, **{"internal_loop.kind": "dynamic"})
    s = result.summary
    delta = scenario.controller.delta
    assert s.solver_failures == 0
    assert s.tracking_error_max_axis_m <= 1.1 * delta
    assert s.constraint_violation_max <= 1e-6
    assert s.saturation.fraction == 0.0
    assert s.joint_speed_max_over_bound <= 1.0 + 1e-3
    a_max = s.acceleration_bound.used
    assert a_max is not None and 0.5 < a_max < 5.0
    # Every command inside the rate-limited step box (from rest at t = 0).
    commands = np.vstack([np.zeros(7), result.theta_dot_d])
    assert np.abs(np.diff(commands, axis=0)).max() <= a_max * T * (1 + 1e-9)
    bound = scenario.controller.velocity_bound
    assert np.abs(result.theta_dot_d).max() <= bound * (1 + 1e-12)


def test_without_the_rate_limit_and_feed_forward_the_sqp_saturates_the_servo():
    # The same run as the optimisers were (no rate limit, no prediction): the
    # figures the issue started from, so the test above measures the change.
    scenario, result = _run(
        SQP_DAQP,
        0.5,
        2.0,
        **{
            "internal_loop.kind": "dynamic",
            "controller.acceleration_bound": 1e9,
            "controller.servo_feedforward": False,
        },
    )
    s = result.summary
    assert s.saturation.fraction > 0.0
    assert s.joint_speed_max_over_bound > 1.1


@pytest.mark.parametrize("method", [SQP_DAQP, QP, {"controller.kind": "sqp"}])
def test_an_explicit_rate_limit_holds_in_the_ideal_loop_infeasible_steps_inside_it(method):
    a_max = 0.05  # too slow to keep up with the path: some steps are infeasible
    scenario, result = _run(method, 0.5, 0.6, **{"controller.acceleration_bound": a_max})
    assert result.summary.acceleration_bound.used == a_max
    commands = np.vstack([np.zeros(7), result.theta_dot_d])
    assert np.abs(np.diff(commands, axis=0)).max() <= a_max * T * (1 + 1e-9)
    status = np.asarray(result.status)[:, 0]
    assert np.any(status == StepStatus.FALLBACK)


def test_braking_box_leaves_every_joint_room_to_stop_before_its_limit(arm):
    from drake_constrained.laws.problem import braking_box, step_box

    rng = np.random.default_rng(5)
    a_max, delay = 1.2, 0.0165
    limit = np.full(arm.n, 0.5)
    for _ in range(200):
        # Near a limit, at most 0.2 rad inside it.
        near = np.where(rng.random(arm.n) < 0.5, arm.q_lower, arm.q_upper)
        theta = near + np.sign(0.5 * (arm.q_lower + arm.q_upper) - near) * rng.uniform(
            0.0, 0.2, arm.n
        )
        lower, upper = step_box(arm, theta, T, limit)
        lo, hi = braking_box(arm, theta, lower, upper, a_max, delay)
        assert np.all(lower <= lo) and np.all(lo <= hi) and np.all(hi <= upper)
        for x in (lo, hi):
            # Held over the delay, then slowed by a_max T every T: the stopping
            # point, stepped, stays within the limits.
            position, v = theta + delay * x, x.copy()
            while np.any(v != 0.0):
                v = np.sign(v) * np.maximum(np.abs(v) - a_max * T, 0.0)
                position = position + T * v
            assert np.all(position <= arm.q_upper + 1e-12)
            assert np.all(position >= arm.q_lower - 1e-12)


def test_tracking_fallback_keeps_the_constraint_and_the_box_and_tracks_best(arm):
    from drake_constrained.laws.fallback import tracking_fallback
    from drake_constrained.laws.problem import ControlProblem

    scenario = load_scenario("case1", {})
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    rng = np.random.default_rng(2)
    Tp = 0.0035
    solved = 0
    for _ in range(20):
        # On the plane (f = 0 at theta(0)), from a previous command along it.
        theta = np.asarray(scenario.q0, dtype=float)
        A0 = np.zeros((1, 7))
        A0[:, : arm.k] = problem.constraint.jacobian(problem.kinematics.at(theta))
        previous = rng.normal(scale=0.1, size=7)
        previous = previous - np.linalg.pinv(A0) @ (A0 @ previous)
        lower, upper = previous - 0.0122, previous + 0.0122
        p_d_next = problem.kinematics.at(theta).p_WE + rng.normal(scale=2e-3, size=3)
        x = tracking_fallback(problem, theta, Tp, p_d_next, previous, lower, upper)
        if x is None:
            continue
        solved += 1
        cfg = problem.kinematics.at(theta)
        A = problem.constraint.jacobian(cfg)
        f = problem.constraint.residual(cfg)
        assert np.all(lower <= x) and np.all(x <= upper)
        np.testing.assert_allclose(A @ x[: arm.k], -f / Tp, atol=1e-8)
        # No point of the box on the constraint's row tracks better: random ones
        # projected on the row (least-norm) and kept if inside the box.
        best = np.linalg.norm(cfg.p_WE + Tp * cfg.Jv_WE @ x - p_d_next)
        for _ in range(200):
            y = rng.uniform(lower, upper)
            row = np.zeros((A.shape[0], 7))
            row[:, : arm.k] = A
            y = y - np.linalg.pinv(row) @ (row @ y + f / Tp)
            if np.all(lower <= y) and np.all(y <= upper):
                other = np.linalg.norm(cfg.p_WE + Tp * cfg.Jv_WE @ y - p_d_next)
                assert other >= best - 1e-9
    assert solved >= 10


def _servo_logs(scenario, command, duration):
    """Drake's servo (the dynamic loop's diagram) from rest at theta(0) under a
    constant ``command``: its logs and the plant's states at every plant step."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_constrained.systems.internal_loop import add_dynamic_loop

    loop_settings = scenario.internal_loop
    builder = DiagramBuilder()
    loop = add_dynamic_loop(
        builder,
        scenario.robot,
        np.asarray(scenario.q0, dtype=float),
        time_step=loop_settings.time_step,
        servo_gain=loop_settings.servo_gain,
    )
    source = builder.AddSystem(ConstantVectorSource(command))
    builder.Connect(source.get_output_port(), loop.theta_dot_d)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration + 1e-9)
    context = simulator.get_context()
    states = loop.servo.state.FindLog(context).data()
    return loop, loop.servo.logs(context), states


def test_servo_torque_is_drakes_servo_request_plant_step_by_plant_step():
    """The affine model of the request (laws/servo_torque.py) against what Drake's
    InverseDynamics servo logged at every plant step (an unsaturated command: the
    servo's own law then runs unclipped), and the rows' first request from v_1 of
    the lag model against the logged one."""
    from drake_constrained.laws.servo_torque import TORQUE_MARGIN, ServoTorque
    from drake_constrained.maths.robot import load_arm

    scenario = load_scenario("case1")
    dt, K_v = scenario.internal_loop.time_step, scenario.internal_loop.servo_gain
    arm = load_arm(scenario.robot)
    q0 = np.asarray(scenario.q0, dtype=float)
    command = np.array([0.3, -0.4, 0.2, 0.5, -0.3, 0.4, 0.1]) * 0.03
    _, logs, states = _servo_logs(scenario, command, T)
    torque = ServoTorque(arm, K_v, dt)
    assert torque.rows.size == 7  # every Baxter joint has an effort limit
    requested = logs["requested"][:, torque.rows]
    assert np.all(np.abs(requested) < torque.limits)  # unclipped
    n = arm.n
    for k in range(len(logs["t"])):
        q, v = states[:n, k], states[n:, k]
        np.testing.assert_allclose(torque.request(q, v, command), requested[k], atol=1e-10)
    # The rows from theta(t_n) and v_1: the plant's step at t_n followed the command
    # (here the same constant one) from rest.
    lag = ServoLag.of(K_v, dt, T)
    v1 = lag.first_velocity(np.zeros(n), command)
    theta_0, period = q0 + lag.lead * v1, T - lag.lead
    rows = torque.rows_for(q0, v1, theta_0, period)
    r = torque.rows.size
    assert rows.matrix.shape == (torque.size, n) == (2 * r, n)
    bound = (1.0 - TORQUE_MARGIN) * torque.limits
    first = rows.matrix[:r] @ command - (bound + rows.lower[:r])  # L x + b: lower = -bound - b
    np.testing.assert_allclose(first, requested[1], atol=1e-10)
    np.testing.assert_allclose(rows.upper[:r] - rows.lower[:r], 2 * bound)
    assert rows.violation(command) == 0.0
    # A command far past what the limits allow violates its rows by the excess.
    fast = command * 20.0
    excess = np.max(np.abs(rows.matrix[:r] @ fast - (bound + rows.lower[:r])) - bound)
    # (to round-off: b enters as upper = bound - b there, as bound + lower here)
    assert rows.violation(fast) >= excess - 1e-12 * np.max(bound) and excess > 0.0


def test_servo_torque_gravity_rows_are_gravity_at_the_step_end_held_the_horizon():
    """The gravity rows against Drake's gravity term at theta_0 + (T' + h) x (a
    small x: first order), and relaxed to "no further" where the load is past."""
    from drake_constrained.laws.servo_torque import GRAVITY_MARGIN, ServoTorque
    from drake_constrained.maths.robot import load_arm

    scenario = load_scenario("case1")
    arm = load_arm(scenario.robot)
    plant = arm.plant
    context = plant.CreateDefaultContext()
    q0 = np.asarray(scenario.q0, dtype=float)
    horizon, period = 0.12, 0.0035
    torque = ServoTorque(arm, 100.0, 0.001, horizon=horizon)
    r = torque.rows.size
    x = np.array([0.3, -0.4, 0.2, 0.5, -0.3, 0.4, 0.1]) * 1e-3
    rows = torque.rows_for(q0, np.zeros(7), q0, period)

    def gravity(q):
        plant.SetPositions(context, arm.full_positions(q))
        return -plant.CalcGravityGeneralizedForces(context)[arm.v_indices][torque.rows]

    change = gravity(q0 + (period + horizon) * x) - gravity(q0)
    np.testing.assert_allclose(rows.matrix[r:] @ x, change, rtol=1e-3, atol=1e-6)
    g = gravity(q0)
    limit = (1.0 - GRAVITY_MARGIN) * torque.limits
    np.testing.assert_allclose(rows.upper[r:], np.maximum(limit - g, 0.0))
    np.testing.assert_allclose(rows.lower[r:], np.minimum(-limit - g, 0.0))
    # Baxter's s1 carries 84 % of its limit in gravity at theta(0): inside the margin.
    assert 0.8 < abs(g[1]) / torque.limits[1] < 1.0 - GRAVITY_MARGIN
    # Past the margin (a scale of 0.8 on the limits): that row holds "no further".
    weak = ServoTorque(arm, 100.0, 0.001, effort_limit_scale=0.8, horizon=horizon)
    past = weak.rows_for(q0, np.zeros(7), q0, period)
    s1 = r + 1
    assert past.lower[s1] <= 0.0 <= past.upper[s1]
    assert min(-past.lower[s1], past.upper[s1]) == 0.0


def test_lookahead_tube_aimed_at_the_previewed_point_is_the_extrapolated_one_on_a_line():
    """On a straight stretch p_d(t + T + tau) = p_d(t+T) + tau p_d_dot: the same
    bounds; where the path turns, the look-ahead's interval moves with the turn."""
    rng = np.random.default_rng(5)
    delta, period, tau = 1e-3, 0.0035, 0.12
    for _ in range(50):
        p_d_next = rng.normal(size=3)
        p_e0 = p_d_next + rng.uniform(-delta, delta, 3)
        p_d_dot = rng.normal(scale=0.02, size=3)
        plain = lookahead_tube(p_e0, p_d_next, p_d_dot, delta, period, tau)
        aimed = lookahead_tube(
            p_e0, p_d_next, p_d_dot, delta, period, tau, p_d_next + tau * p_d_dot
        )
        np.testing.assert_allclose(aimed, plain, atol=1e-15)
        # A turn of the path ahead moves the look-ahead's interval by T' / (T' + tau)
        # of it, where that stays inside the tube at t + T.
        turn = rng.normal(scale=1e-4, size=3)
        share = period / (period + tau)
        ahead = p_d_next + tau * p_d_dot - p_e0
        lo_free = p_e0 + share * (ahead + turn - delta)
        hi_free = p_e0 + share * (ahead + turn + delta)
        lo, hi = lookahead_tube(
            p_e0, p_d_next, p_d_dot, delta, period, tau, p_d_next + tau * p_d_dot + turn
        )
        inside = (lo_free > p_d_next - delta) & (hi_free < p_d_next + delta)
        np.testing.assert_allclose(lo[inside], lo_free[inside], atol=1e-14)
        np.testing.assert_allclose(hi[inside], hi_free[inside], atol=1e-14)


def test_the_controllers_aim_the_lookahead_at_the_previewed_path_behind_the_servo_only():
    from drake_constrained.simulation import build_diagram

    for loop in ("ideal", "dynamic"):
        scenario = load_scenario("case2", {**QP, "internal_loop.kind": loop, "duration": 0.1})
        built = build_diagram(scenario)
        controller = built.wiring.controller
        target = controller.previewed_target(1.0)
        if loop == "ideal":
            assert controller.lookahead == 0.0 and target is None
            continue
        assert controller.path_preview is not None and controller.lookahead > 0.1
        expected, _ = controller.path_preview.evaluate(1.0 + T + controller.lookahead)
        np.testing.assert_array_equal(target, expected)


def _case2_alpha1(method, duration):
    scenario = load_scenario(
        "case2",
        {**method, "controller.alpha": 1.0, "duration": duration, "internal_loop.kind": "dynamic"},
    )
    return scenario, simulate(scenario=scenario).summary


def _assert_meets(scenario, s):
    assert s.solver_failures == 0
    assert s.tracking_error_max_axis_m <= 1.1 * scenario.controller.delta
    assert s.constraint_violation_max <= 1e-6
    assert s.saturation.fraction == 0.0
    # The rows hold the request within 0.995 of every limit (laws/servo_torque.py).
    assert max(s.saturation.max_over_limit) <= 0.995 + 1e-6
    assert s.joint_speed_max_over_bound <= 1.0 + 1e-3


def test_through_case_twos_first_corner_at_alpha_one_the_qp_keeps_every_limit():
    """Case II, alpha 1, behind Drake's servo: before the torque rows and the
    path's preview the QP's steps were empty from the first corner (t = 10 s) on,
    4 % of plant steps saturated and the plane left by 1.2e-3 m over 40 s."""
    scenario, s = _case2_alpha1(QP, 10.6)
    _assert_meets(scenario, s)


@pytest.mark.long
@pytest.mark.parametrize("method", [QP, SQP_DAQP, {"controller.kind": "sqp"}])
def test_case_two_at_alpha_one_over_the_whole_task_behind_the_servo(method):
    scenario, s = _case2_alpha1(method, 40.0)
    _assert_meets(scenario, s)


@pytest.mark.skipif(
    not __import__("drake_constrained.maths.daqp_native", fromlist=["AVAILABLE"]).AVAILABLE,
    reason="no daqp C interface",
)
def test_with_the_torque_rows_the_compiled_sqp_loop_is_the_python_loop_bit_for_bit():
    """sqp-daqp behind the servo with the torque rows (tight limits: a scale of 0.95,
    so s1 has 12 % of its limit to spare and its rows bind): the compiled loop
    (step_sqp.solve compiled, with the extra linear rows) and the interpreted loop give
    the same bits on a sequence of states, and each solved command meets its rows."""
    from drake_constrained.maths.robot import load_arm
    from drake_constrained.simulation import make_path
    from drake_constrained.systems.controllers import ControlProblem
    from drake_constrained.systems.controllers.sqp import SqpController

    scenario = load_scenario("case1")
    arm = load_arm(scenario.robot)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    laws = []
    for fast_path in (True, False):
        controller = SqpController(
            problem,
            T,
            alpha=1.0,
            solver="sqp-daqp",
            acceleration_bound=1.2,
            fast_path=fast_path,
        )
        controller.predict_servo(100.0, 0.001, effort_limit_scale=0.95)
        laws.append(controller.law)
    compiled, python = laws
    assert compiled.compiled_loop and not python.compiled_loop
    assert compiled.servo_torque is not None and compiled._fast.rows == 3 + 1 + 14
    path = make_path(scenario, problem)
    rng = np.random.default_rng(7)
    theta = problem.q0.copy()
    previous = np.zeros(7)
    lag = ServoLag.of(100.0, 0.001, T)
    states = [np.zeros(49), np.zeros(49)]
    bound_hit = False
    statuses = []
    for step in range(30):
        t = step * T
        p_d, p_d_dot = path.evaluate(t)
        p_d_next, _ = path.evaluate(t + T)
        v1 = lag.first_velocity(previous, previous)
        theta_0, period = theta + lag.lead * v1, T - lag.lead
        results = [
            law.step(theta, theta_0, period, p_d, p_d_dot, p_d_next, previous, state)
            for law, state in zip(laws, states, strict=True)
        ]
        np.testing.assert_array_equal(results[0].theta_dot, results[1].theta_dot)
        assert results[0].status == results[1].status
        np.testing.assert_array_equal(states[0], states[1])
        statuses.append(results[0].status)
        rows = compiled._torque_rows
        if results[0].status is StepStatus.FALLBACK:
            continue
        assert rows.violation(results[0].theta_dot) <= 1e-6
        r = rows.gravity_start
        value = rows.matrix[:r] @ results[0].theta_dot
        bound_hit |= bool(
            np.any(np.isclose(value, rows.upper[:r]) | np.isclose(value, rows.lower[:r]))
        )
        previous = results[0].theta_dot
        theta = theta_0 + period * previous + rng.normal(scale=1e-6, size=7)
    assert bound_hit  # the rows did bind somewhere
    # States stepped open loop (not the servo's): later steps turn infeasible, which
    # runs the retries and the fallbacks through both loops too.
    assert statuses.count(StepStatus.OK) >= 5 and StepStatus.RETRIED in statuses
