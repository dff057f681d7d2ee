"""The dynamic internal loop's servo: its torque clip at the effort limits, counted."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drake_constrained.cli import run as cli
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

DYNAMIC = {"internal_loop.kind": "dynamic", "duration": 1.0}


def gravity_torque(arm, q) -> np.ndarray:
    """tau_g(q) [N m] on the arm's joints, from a plant of its own."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(np.asarray(q)))
    return -plant.CalcGravityGeneralizedForces(context)[arm.v_indices]


def test_a_gentle_run_counts_no_saturation(arm):
    s = simulate(scenario=load_scenario("case1", DYNAMIC), arm=arm).summary
    assert s.saturation.fraction == 0.0
    ratios = np.array(s.saturation.max_over_limit)
    assert np.all(ratios < 1.0)
    # s1 carries the arm against gravity: its share of the limit is at least that.
    limit_s1 = arm.plant.GetJointActuatorByName("right_s1_motor").effort_limit()
    q0 = load_scenario("case1").q0
    assert ratios[1] >= abs(gravity_torque(arm, q0)[1]) / limit_s1 - 1e-9
    assert s.joint_speed_max_over_bound < 1.0


def test_limits_below_gravity_saturate_and_the_clip_is_applied(arm, tmp_path, capsys):
    """Half the model's limits: gravity at theta(0) alone asks s1 for more than that,
    so every plant step saturates, and the arm, held by less than its weight, sags."""
    q0 = load_scenario("case1").q0
    limit_s1 = arm.plant.GetJointActuatorByName("right_s1_motor").effort_limit()
    assert abs(gravity_torque(arm, q0)[1]) > 0.5 * limit_s1
    weak = {**DYNAMIC, "internal_loop.effort_limit_scale": 0.5}
    s = simulate(scenario=load_scenario("case1", weak), arm=arm).summary
    assert s.saturation.fraction == pytest.approx(1.0)
    assert s.saturation.max_over_limit[1] > 1.0
    assert s.tracking_error_max_m > 0.01
    # The command line says so in one line on stderr.
    out = tmp_path / "weak"
    code = cli(
        [
            "simulate",
            "--scenario",
            "case1",
            "--internal-loop",
            "dynamic",
            "--duration",
            "0.3",
            "--set",
            "internal_loop.effort_limit_scale=0.5",
            "--no-plots",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning: torque")]
    assert len(warnings) == 1 and "right_s1" in warnings[0]
    written = json.loads((out / "summary.json").read_text())
    assert written["torque_saturation_fraction"] > 0


def test_the_ideal_loop_reports_speeds_not_torques(arm):
    result = simulate(scenario=load_scenario("case1", {"duration": 1.0}), arm=arm)
    s = result.summary
    assert s.saturation is None
    assert s.joint_speed_max == pytest.approx(np.abs(result.theta_dot_d).max())


def run_servo(spec, q0, command, duration, **options):
    """The dynamic loop alone under a constant command [rad/s]; its servo and the
    final Context."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_constrained.systems.internal_loop import add_dynamic_loop

    builder = DiagramBuilder()
    loop = add_dynamic_loop(
        builder, spec, np.asarray(q0), time_step=0.001, servo_gain=100.0, **options
    )
    source = builder.AddSystem(ConstantVectorSource(np.asarray(command, dtype=float)))
    builder.Connect(source.get_output_port(), loop.theta_dot_d)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return loop.servo, simulator.get_context()


@pytest.mark.parametrize("speed", [0.005, 0.05])
def test_the_drake_servo_asks_for_inverse_dynamics_and_the_plant_gets_the_clip(arm, speed):
    """The logged request against M(q) K_v (c - v) + C(q, v) v - tau_g(q) from the
    arm's own (continuous) plant at each logged state; the applied torque is the
    request clipped at the limits; behind it the velocity error shrinks by exactly
    1 - K_v dt per plant step while nothing saturates (the lag the bounded law's
    feed-forward models), and not when the clip bites (0.05 rad/s from rest asks s1
    for more than 50 N m)."""
    q0 = load_scenario("case1").q0
    plant = arm.plant
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, arm.full_positions(np.asarray(q0)))
    # The signs that load s1 against gravity the most.
    direction = np.sign(gravity_torque(arm, q0)[1]) * np.sign(plant.CalcMassMatrix(ctx)[1])
    command = speed * direction
    servo, context = run_servo(arm.spec, q0, command, 0.2)
    logs = servo.logs(context)
    assert len(logs["t"]) == 200
    np.testing.assert_allclose(logs["t"], 0.001 * np.arange(200), atol=1e-12)
    x = servo.state.FindLog(context).data().T
    K_v, dt = 100.0, 0.001
    for k in (0, 1, 50, 199):
        plant.SetPositionsAndVelocities(ctx, x[k])
        v = x[k][plant.num_positions() :]
        expected = (
            plant.CalcMassMatrix(ctx) @ (K_v * (command - v))
            + plant.CalcBiasTerm(ctx)
            - plant.CalcGravityGeneralizedForces(ctx)
        )
        np.testing.assert_allclose(logs["requested"][k], expected, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(
        logs["applied"], np.clip(logs["requested"], -servo.limits, servo.limits)
    )
    saturation = servo.saturation_in(context)
    clipped = np.any(np.abs(logs["requested"]) > servo.limits, axis=1)
    error = command - logs["v"]
    predicted = (1.0 - K_v * dt) * error[:-1]
    free = ~clipped[:-1]
    if speed == 0.005:
        assert saturation.saturated_steps == 0 and saturation.first_saturated_s is None
        np.testing.assert_allclose(error[1:], predicted, atol=1e-9)
    else:
        assert saturation.first_saturated_s == 0.0
        assert saturation.saturated_steps == np.count_nonzero(clipped) > 0
        assert saturation.torque_over_limit[1] > 1.0
        # Where it clipped, the arm fell behind the lag model; where it did not, not.
        assert np.abs(error[1:][~free] - predicted[~free]).max() > 1e-4
        np.testing.assert_allclose(error[1:][free], predicted[free], atol=1e-9)


def test_the_dynamic_loops_plant_has_no_scene_graph_and_unsampled_ports(arm):
    """No geometry query at the plant's step, SAP (Drake's default solver, whose
    joint-limit constraints keep a diverging run finite); the others on request."""
    from pydrake.geometry import SceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from drake_constrained.systems.internal_loop import add_dynamic_loop

    q0 = np.asarray(load_scenario("case1").q0)
    for options, graphs in (({}, 0), ({"scene_graph": True, "discrete_approximation": "tamsi"}, 1)):
        builder = DiagramBuilder()
        loop = add_dynamic_loop(builder, arm.spec, q0, time_step=0.001, servo_gain=100.0, **options)
        found = [s for s in builder.GetSystems() if isinstance(s, SceneGraph)]
        assert len(found) == graphs
        plant = loop.arm.plant
        assert plant.get_discrete_contact_approximation().name == (
            "kTamsi" if graphs else "kLagged"
        )
        assert plant.has_sampled_output_ports() is False
        names = {s.get_name() for s in builder.GetSystems()}
        assert "velocity_servo" not in names  # no Python system at the plant's step
        assert {"servo_inverse_dynamics", "servo_saturation"} <= names


def test_the_applied_torque_is_what_the_saturation_gave_the_plant(arm):
    """The loop logs the request only; the applied torque of its logs (the request
    clipped) against a logger on the Saturation system's own output, bit for bit,
    on a run that clips (0.05 rad/s from rest)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

    from drake_constrained.systems.internal_loop import add_dynamic_loop

    q0 = np.asarray(load_scenario("case1").q0)
    builder = DiagramBuilder()
    loop = add_dynamic_loop(builder, arm.spec, q0, time_step=0.001, servo_gain=100.0)
    systems = {system.get_name(): system for system in builder.GetSystems()}
    applied = LogVectorOutput(systems["servo_saturation"].get_output_port(), builder, 0.001)
    plant = arm.plant
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, arm.full_positions(q0))
    # The signs that load s1 against gravity the most (as the test above).
    direction = np.sign(gravity_torque(arm, q0)[1]) * np.sign(plant.CalcMassMatrix(ctx)[1])
    source = builder.AddSystem(ConstantVectorSource(0.05 * direction))
    builder.Connect(source.get_output_port(), loop.theta_dot_d)
    assert sum(isinstance(s, type(applied)) for s in builder.GetSystems()) == 3
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.2)
    context = simulator.get_context()
    logs = loop.servo.logs(context)
    logged = applied.FindLog(context).data()[:, : len(logs["t"])].T
    np.testing.assert_array_equal(logs["applied"], logged)
    assert np.any(logs["applied"] != logs["requested"])  # it clipped


def test_both_dynamic_loops_agree_where_the_coriolis_terms_are_small(arm):
    """The Drake servo and the Python one differ by the Coriolis terms only (the
    former compensates them): on a slow run (0.03 rad/s) their theta agree to
    5e-5 rad (1.7e-5 measured, where the servo lag alone moves theta by ~3e-4 rad:
    the lag of 0.01 s at 0.03 rad/s), and their torque ratios to 3e-3 (1.4e-3)."""
    runs = {
        loop: simulate(
            scenario=load_scenario("case1", {**DYNAMIC, "internal_loop.kind": loop}), arm=arm
        )
        for loop in ("dynamic", "dynamic-python")
    }
    a, b = runs["dynamic"], runs["dynamic-python"]
    assert np.abs(a.theta - b.theta).max() < 5e-5
    np.testing.assert_allclose(
        a.summary.saturation.max_over_limit, b.summary.saturation.max_over_limit, atol=3e-3
    )
    assert a.saturation.steps == b.saturation.steps == 1000
