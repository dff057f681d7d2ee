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
    assert s["torque_saturation_fraction"] == 0.0
    ratios = np.array(s["torque_max_over_limit"])
    assert np.all(ratios < 1.0)
    # s1 carries the arm against gravity: its share of the limit is at least that.
    limit_s1 = arm.plant.GetJointActuatorByName("right_s1_motor").effort_limit()
    q0 = load_scenario("case1").q0
    assert ratios[1] >= abs(gravity_torque(arm, q0)[1]) / limit_s1 - 1e-9
    assert s["joint_speed_max_over_bound"] < 1.0


def test_limits_below_gravity_saturate_and_the_clip_is_applied(arm, tmp_path, capsys):
    """Half the model's limits: gravity at theta(0) alone asks s1 for more than that,
    so every plant step saturates, and the arm, held by less than its weight, sags."""
    q0 = load_scenario("case1").q0
    limit_s1 = arm.plant.GetJointActuatorByName("right_s1_motor").effort_limit()
    assert abs(gravity_torque(arm, q0)[1]) > 0.5 * limit_s1
    weak = {**DYNAMIC, "internal_loop.effort_limit_scale": 0.5}
    s = simulate(scenario=load_scenario("case1", weak), arm=arm).summary
    assert s["torque_saturation_fraction"] == pytest.approx(1.0)
    assert s["torque_max_over_limit"][1] > 1.0
    assert s["tracking_error_max_m"] > 0.01
    # The command line says so in one line on stderr.
    out = tmp_path / "weak"
    code = cli(["simulate", "--scenario", "case1", "--internal-loop", "dynamic",
                "--duration", "0.3", "--set", "internal_loop.effort_limit_scale=0.5",
                "--no-plots", "--out", str(out)])
    assert code == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning: torque")]
    assert len(warnings) == 1 and "right_s1" in warnings[0]
    written = json.loads((out / "summary.json").read_text())
    assert written["torque_saturation_fraction"] > 0


def test_the_ideal_loop_reports_speeds_not_torques(arm):
    result = simulate(scenario=load_scenario("case1", {"duration": 1.0}), arm=arm)
    s = result.summary
    assert s["torque_saturation_fraction"] is None
    assert s["joint_speed_max"] == pytest.approx(np.abs(result.theta_dot_d).max())
