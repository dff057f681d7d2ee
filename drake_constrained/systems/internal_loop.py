"""The robot's internal loop: how theta follows the commanded theta_dot_d.

``ideal``
    theta_dot = theta_dot_d exactly (the paper's Figure 2): an ``Integrator``.
    The command is held over each period T, so explicit Euler with step T is
    the exact solution.
``dynamic``
    a discrete ``MultibodyPlant`` with the model's inertias and gravity, driven by
    :class:`VelocityServo` at the plant's step (1 kHz by default):
    tau = M(q) K_v (theta_dot_d - v) - tau_g(q). It shows what the ideal loop hides:
    velocity lag after every command step, and the unmodelled Coriolis terms.

Both return the port that carries theta [rad] and the port that takes
theta_dot_d [rad/s].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Integrator, MatrixGain

from drake_constrained.maths.robot import Arm, ArmSpec, load_arm


class InternalLoop(NamedTuple):
    """Ports of an internal loop in a builder, and the arm it moves.

    Attributes:
        theta: output port of the joint angles [rad] (n).
        theta_dot_d: input port of the commanded joint velocities [rad/s] (n).
        arm: the arm whose plant is in the diagram (dynamic loop) or ``None``.
        integrator: the ``Integrator`` of the ideal loop (for its initial state).
    """

    theta: object
    theta_dot_d: object
    arm: Arm | None
    integrator: Integrator | None


def add_ideal_loop(builder: DiagramBuilder, n: int, q0: np.ndarray) -> InternalLoop:
    integrator = builder.AddNamedSystem("ideal_internal_loop", Integrator(n))
    integrator.set_default_integral_value(np.asarray(q0, dtype=float))
    return InternalLoop(integrator.get_output_port(), integrator.get_input_port(),
                        None, integrator)


class VelocityServo(LeafSystem):
    """Joint-velocity servo with gravity compensation for a MultibodyPlant.

    Inputs: ``state`` (the plant's [q; v]) and ``theta_dot_d`` (n) [rad/s].
    Output: ``actuation`` (the plant's actuators) [N m], computed from its inputs,
    so it is evaluated once per plant step.
    """

    def __init__(self, arm: Arm, gain: float):
        super().__init__()
        self.set_name("velocity_servo")
        plant = arm.plant
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self._gain = float(gain)
        self._v_indices = arm.v_indices
        B = plant.MakeActuationMatrix()  # (nv, nu): generalized force = B u
        self._B_pinv = np.linalg.pinv(B)
        self.state_input = self.DeclareVectorInputPort("state", plant.num_multibody_states())
        self.theta_dot_d_input = self.DeclareVectorInputPort("theta_dot_d", arm.n)
        self.actuation_output = self.DeclareVectorOutputPort(
            "actuation", plant.num_actuators(), self._calc)

    def _calc(self, context, output):
        x = self.state_input.Eval(context)
        command = self.theta_dot_d_input.Eval(context)
        plant, ctx = self._plant, self._context
        plant.SetPositionsAndVelocities(ctx, x)
        v = x[plant.num_positions():]
        v_error = np.zeros(plant.num_velocities())
        v_error[self._v_indices] = command - v[self._v_indices]
        tau = plant.CalcMassMatrix(ctx) @ (self._gain * v_error)
        tau -= plant.CalcGravityGeneralizedForces(ctx)
        output.SetFromVector(self._B_pinv @ tau)


def add_dynamic_loop(builder: DiagramBuilder, spec: ArmSpec, q0: np.ndarray, *,
                     time_step: float, servo_gain: float) -> InternalLoop:
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step)
    plant.set_name("plant")
    arm = load_arm(spec, plant=plant)
    q_full = arm.full_positions(q0)
    plant.SetDefaultPositions(q_full)
    servo = builder.AddSystem(VelocityServo(arm, servo_gain))
    builder.Connect(plant.get_state_output_port(), servo.state_input)
    builder.Connect(servo.actuation_output, plant.get_actuation_input_port())
    select = np.zeros((arm.n, plant.num_multibody_states()))
    select[np.arange(arm.n), arm.q_indices] = 1.0
    theta = builder.AddNamedSystem("joint_angles", MatrixGain(select))
    builder.Connect(plant.get_state_output_port(), theta.get_input_port())
    return InternalLoop(theta.get_output_port(), servo.theta_dot_d_input, arm, None)
