"""The compiled inverse dynamics on the chain (maths/dynamics.py) against Drake's own
CalcMassMatrix, CalcBiasTerm and CalcInverseDynamics, and the servo's torque rows
(laws/servo_torque.py ServoTorque.rows_for, one compiled call) against central
differences of Drake's request and gravity."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.multibody.tree import MultibodyForces

from drake_constrained.laws.servo_torque import GRAVITY_MARGIN, TORQUE_MARGIN, ServoTorque
from drake_constrained.maths.dynamics import CompiledDynamics
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario


@pytest.fixture(scope="module", params=["case1", "panda_case1"])
def arm(request):
    return load_arm(load_scenario(request.param).robot)


def _set_state(arm, context, q, v):
    plant = arm.plant
    plant.SetPositions(context, arm.full_positions(q))
    full = np.zeros(plant.num_velocities())
    full[arm.v_indices] = v
    plant.SetVelocities(context, full)


def _states(arm, count, seed):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng.uniform(arm.q_lower, arm.q_upper), rng.uniform(-2.0, 2.0, arm.n)


def test_mass_matrix_bias_and_inverse_dynamics_are_drakes(arm):
    plant = arm.plant
    context = plant.CreateDefaultContext()
    dynamics = CompiledDynamics(arm)
    index = np.ix_(arm.v_indices, arm.v_indices)
    rng = np.random.default_rng(7)
    for q, v in _states(arm, 20, seed=4):
        _set_state(arm, context, q, v)
        M, bias = dynamics.at(q, v)
        np.testing.assert_allclose(M, plant.CalcMassMatrix(context)[index], rtol=0, atol=1e-10)
        expected = plant.CalcBiasTerm(context) - plant.CalcGravityGeneralizedForces(context)
        np.testing.assert_allclose(bias, expected[arm.v_indices], rtol=0, atol=1e-10)
        # The whole inverse dynamics, gravity included (Drake's own pass).
        vd = rng.uniform(-5.0, 5.0, arm.n)
        full_vd = np.zeros(plant.num_velocities())
        full_vd[arm.v_indices] = vd
        forces = MultibodyForces(plant)
        plant.CalcForceElementsContribution(context, forces)
        tau = plant.CalcInverseDynamics(context, full_vd, forces)[arm.v_indices]
        np.testing.assert_allclose(M @ vd + bias, tau, rtol=0, atol=1e-10)
        assert np.max(np.abs(bias)) > 1e-3  # not trivially zero


def test_the_rows_are_central_differences_of_drakes_request_and_gravity(arm):
    plant = arm.plant
    context = plant.CreateDefaultContext()
    gain, dt, horizon, period = 100.0, 1e-3, 0.05, 0.0091
    torque = ServoTorque(arm, gain, dt, horizon=horizon)
    r = torque.rows.size
    h = 1e-6

    def gravity(q):  # the servo's -tau_g on the limited actuators, from Drake
        plant.SetPositions(context, arm.full_positions(q))
        return -(torque._to_actuation @ plant.CalcGravityGeneralizedForces(context))

    for theta, v1 in _states(arm, 10, seed=5):
        v1 = 0.3 * v1
        theta_0 = theta + 0.0009 * v1
        rows = torque.rows_for(theta, v1, theta_0, period)
        q1 = theta + dt * v1
        # The request's rows: L = d tau_1 / dx (affine: central differences exact
        # to round-off), b from Drake's request at x = 0.
        central = np.column_stack(
            [
                (torque.request(q1, v1, h * e) - torque.request(q1, v1, -h * e)) / (2 * h)
                for e in np.eye(arm.n)
            ]
        )
        scale = np.max(np.abs(central))
        np.testing.assert_allclose(rows.matrix[:r], central, rtol=0, atol=1e-6 * scale)
        b = torque.request(q1, v1, np.zeros(arm.n))
        bound = (1.0 - TORQUE_MARGIN) * torque.limits
        np.testing.assert_allclose(rows.upper[:r], bound - b, rtol=0, atol=1e-9)
        np.testing.assert_allclose(rows.lower[:r], -bound - b, rtol=0, atol=1e-9)
        # Gravity's rows: (T' + h) d(-tau_g)/dq at theta_0, the bounds relaxed past.
        step = 1e-5
        dg = np.column_stack(
            [
                (gravity(theta_0 + step * e) - gravity(theta_0 - step * e)) / (2 * step)
                for e in np.eye(arm.n)
            ]
        )
        np.testing.assert_allclose(rows.matrix[r:], (period + horizon) * dg, rtol=0, atol=1e-8)
        g = gravity(theta_0)
        limit = (1.0 - GRAVITY_MARGIN) * torque.limits
        np.testing.assert_allclose(rows.upper[r:], np.maximum(limit - g, 0.0), atol=1e-10)
        np.testing.assert_allclose(rows.lower[r:], np.minimum(-limit - g, 0.0), atol=1e-10)
