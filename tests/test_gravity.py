"""The compiled gravity term and its derivative (maths/gravity.py) against Drake's,
and the servo's M(q), C(q, v) v and gravity rows (laws/servo_torque.py) against
Drake's own functions."""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.servo_torque import ServoTorque
from drake_constrained.maths.gravity import CompiledGravity
from drake_constrained.maths.robot import load_arm


@pytest.fixture(scope="module")
def arm():
    return load_arm()


def _drake_gravity(arm, context, q):
    arm.plant.SetPositions(context, arm.full_positions(q))
    return arm.plant.CalcGravityGeneralizedForces(context)[arm.v_indices]


def _states(arm, count, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.uniform(arm.q_lower, arm.q_upper) for _ in range(count)]


def test_gravity_and_its_derivative_are_drakes_and_its_central_differences(arm):
    context = arm.plant.CreateDefaultContext()
    gravity = CompiledGravity(arm)
    h = 1e-5
    for q in _states(arm, 20):
        tau, dtau = gravity.at(q)
        np.testing.assert_allclose(tau, _drake_gravity(arm, context, q), rtol=0, atol=1e-12)
        central = np.column_stack(
            [
                (_drake_gravity(arm, context, q + h * e) - _drake_gravity(arm, context, q - h * e))
                / (2 * h)
                for e in np.eye(arm.n)
            ]
        )
        # Central differences' error ~ h^2 |d^3 tau| ~ 1e-9 N m/rad on ~50 N m.
        np.testing.assert_allclose(dtau, central, rtol=0, atol=1e-7)
        assert np.max(np.abs(dtau)) > 1.0  # not trivially zero


def test_the_derivative_is_the_old_forward_difference_within_its_error(arm):
    # The rows used forward differences of Drake's term with a 1e-6 rad step (error
    # ~ h |d^2 tau| / 2 ~ 1e-5 N m/rad): the exact derivative lies within that.
    context = arm.plant.CreateDefaultContext()
    torque = ServoTorque(arm, 100.0, 1e-3)
    step = 1e-6
    for q in _states(arm, 10, seed=1):
        base = -_drake_gravity(arm, context, q)[torque.rows]
        forward = np.column_stack(
            [
                (-_drake_gravity(arm, context, q + step * e)[torque.rows] - base) / step
                for e in np.eye(arm.n)
            ]
        )
        g, dg = torque.gravity_and_derivative(q)
        np.testing.assert_allclose(g, base, rtol=0, atol=1e-12)
        np.testing.assert_allclose(dg, forward, rtol=0, atol=1e-4)
        assert np.max(np.abs(dg - forward)) > 0.0  # they are different computations


def test_the_servos_mass_matrix_and_bias_are_drakes(arm):
    plant = arm.plant
    context = plant.CreateDefaultContext()
    torque = ServoTorque(arm, 100.0, 1e-3)
    rng = np.random.default_rng(2)
    for q in _states(arm, 10, seed=3):
        v = rng.uniform(-1.0, 1.0, arm.n)
        M, bias = torque._dynamics(q, v)
        plant.SetPositions(context, arm.full_positions(q))
        full_v = np.zeros(plant.num_velocities())
        full_v[arm.v_indices] = v
        plant.SetVelocities(context, full_v)
        np.testing.assert_array_equal(M, plant.CalcMassMatrix(context))
        expected = plant.CalcBiasTerm(context) - plant.CalcGravityGeneralizedForces(context)
        np.testing.assert_allclose(bias, expected, rtol=0, atol=1e-11)
