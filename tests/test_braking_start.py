"""The braking start behind the servo (horizon/starts.py ``Braking``, issue 22).

On case I at alpha = 0.5 the plain reconfiguring start towards a family the
search could not reach (its ridge at t = 1 s: s1 0.46 rad, the SQP's -0.60)
heads at the speed bound from rest and finds no step within the servo's request
rows at its third step; the braking start keeps every row at every knot, checked
again independently: the speeds and limits by numpy on the knots, gravity and the
request through Drake's double plant (``CalcGravityGeneralizedForces``,
``CalcInverseDynamics``), the tube and the plane by the package's check.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.multibody.tree import MultibodyForces

from drake_constrained.errors import ValidationError
from drake_constrained.horizon import starts
from drake_constrained.horizon.families import Family
from drake_constrained.horizon.task import HorizonTask, check_feasibility
from drake_constrained.horizon.torque import TorqueRows
from drake_constrained.laws.servo_torque import GRAVITY_MARGIN, TORQUE_MARGIN
from drake_constrained.scenario import load_scenario

#: family-1's ridge at t = 1 s, case I, alpha = 0.5, ``optimal --cheap --torque
#: servo`` (its summary's ``ridge_first``): an input here, the planted target.
FAMILY_1 = [0.5852377, 0.4642656, 2.7633476, 1.1413555, 1.9972642, 0.8441470, -1.4234020]


@pytest.fixture(scope="module")
def task():
    scenario = load_scenario(
        "case1", {"controller.kind": "sqp", "controller.alpha": 0.5, "duration": 0.6}
    )
    return HorizonTask.from_scenario(scenario, torque="servo")


def _family(target):
    target = np.asarray(target, dtype=float)
    return Family("planted", np.array([0]), target[None, :], np.array([0.0]), 0.0, [])


def _drake(arm, q, v, vd):
    """(-B^+ tau_g, B^+ (ID(q, v, vd) - tau_g)) [N m] from Drake's double plant."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(q))
    full_v, full_vd = np.zeros(plant.num_velocities()), np.zeros(plant.num_velocities())
    full_v[arm.v_indices], full_vd[arm.v_indices] = v, vd
    plant.SetVelocities(context, full_v)
    tau_g = plant.CalcGravityGeneralizedForces(context)
    tau = plant.CalcInverseDynamics(context, full_vd, MultibodyForces(plant)) - tau_g
    B = np.linalg.pinv(plant.MakeActuationMatrix())
    return -(B @ tau_g), B @ tau


@pytest.mark.parametrize(
    "braking",
    [
        starts.Braking(),
        starts.Braking(margin=0.02, gravity_time=0.5, weights=(1.0, 3.0, 1.0, 1.0, 1.0, 1.0, 1.0)),
    ],
    ids=["default", "margin-gravity-cut-weights"],
)
def test_plain_start_fails_braking_start_keeps_every_row(task, braking):
    family, plan = _family(FAMILY_1), starts.Plan(0.0, 1.0)
    reference = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    with pytest.raises(ValidationError, match="step"):
        starts.reconfiguring_start(task, reference, family, plan)
    theta = starts.reconfiguring_start(task, reference, family, plan, braking=braking)
    assert theta.shape == (task.N + 1, task.problem.arm.n)
    # It did head for the target: the distance shrank.
    distance = np.linalg.norm(theta[:, :-1] - np.asarray(FAMILY_1)[:-1], axis=1)
    assert distance[-1] < distance[0] - 0.05
    f = check_feasibility(task, theta)
    assert f.ok and f.tube <= 1.0 and f.residual <= 1e-6
    arm, T = task.problem.arm, task.period
    speeds = np.abs(np.diff(theta, axis=0)) / T
    assert np.all(speeds <= task.box.speed_limit * (1 + 1e-6))
    assert np.all(theta >= arm.q_lower - 1e-12) and np.all(theta <= arm.q_upper + 1e-12)
    model = task.torque
    limits = TorqueRows(arm, model, T).limits
    r = model.lag_ratio(T)
    for k in range(task.N):
        u = (theta[k + 1] - theta[k]) / T
        u_prev = (theta[k] - theta[k - 1]) / T if k else np.zeros(arm.n)
        g, tau = _drake(arm, theta[k], u_prev, model.servo_gain * (u - u_prev) / (1 - r))
        assert np.all(np.abs(tau) <= (1 - TORQUE_MARGIN) * limits * (1 + 1e-6))
        g_next, _ = _drake(arm, theta[k + 1], np.zeros(arm.n), np.zeros(arm.n))
        assert np.all(np.abs(g_next) <= (1 - GRAVITY_MARGIN) * limits * (1 + 1e-6))


def test_acceleration_caps_take_the_fraction_of_gravitys_margin(task):
    """a_j's request by Drake's inverse dynamics (the acceleration term alone, the
    servo's vd = K_v a_j T / (1 - r)) is, on the actuator it loads most,
    ``fraction`` of what gravity leaves of that actuator's request bound."""
    arm, model, T = task.problem.arm, task.torque, task.period
    rows = TorqueRows(arm, model, T)
    q = task.q0 + 0.1
    fraction = 0.5
    caps = rows.acceleration_caps(q, fraction)
    g, _ = _drake(arm, q, np.zeros(arm.n), np.zeros(arm.n))
    margin = (1 - TORQUE_MARGIN) * rows.limits - np.abs(g)
    gain = model.servo_gain / (1 - model.lag_ratio(T))
    for j in range(arm.n):
        vd = np.zeros(arm.n)
        vd[j] = gain * caps[j] * T
        _, tau = _drake(arm, q, np.zeros(arm.n), vd)
        term = np.abs(tau - _drake(arm, q, np.zeros(arm.n), np.zeros(arm.n))[1])
        i = int(np.argmax(term))  # the actuator joint j's acceleration loads most
        assert term[i] == pytest.approx(fraction * margin[i], rel=1e-9)


def test_braking_plans_double_the_plans_and_name_it():
    plain = starts.plans(40.0, cheap=True)
    both = starts.plans(40.0, cheap=True, braking=True)
    assert both[: len(plain)] == plain and len(both) == 2 * len(plain)
    assert all(p.braking is not None and "braking" in p.label for p in both[len(plain) :])
