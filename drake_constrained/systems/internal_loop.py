"""The robot's internal loop: how theta follows the commanded theta_dot_d.

``ideal``
    theta_dot = theta_dot_d exactly (the paper's Figure 2): an ``Integrator``.
    The command is held over each period T, so explicit Euler with step T is
    the exact solution.
``dynamic``
    a discrete ``MultibodyPlant`` with the model's inertias and gravity, driven at
    the plant's step (1 kHz by default) by a velocity servo made of Drake's own C++
    systems (:func:`add_dynamic_loop`): Drake's ``InverseDynamics`` asked for the
    acceleration K_v (theta_dot_d - v), i.e. tau = M(q) K_v (theta_dot_d - v) +
    C(q, v) v - tau_g(q), then a ``Saturation`` at the actuators' effort limits.
    The requested torque and the plant's state are logged at every plant step
    (``LogVectorOutput``; the applied torque is the request clipped, recovered from
    it bit for bit), and the saturation figures are read from the logs
    (:class:`DrakeServo`). No Python system is evaluated at the plant's step.
    It shows what the ideal loop hides: velocity lag after every command step and
    torque saturation (Baxter's gravity takes 84 % of s1's 50 N m at theta(0)).
``dynamic-python``
    the loop before: the same plant (registered with a ``SceneGraph``, Drake's
    default discrete solver) driven by :class:`VelocityServo`, a Python
    ``LeafSystem`` evaluated at every plant step: tau = M(q) K_v (theta_dot_d - v)
    - tau_g(q), without the Coriolis and centripetal terms, clipped and counted.
    Kept to compare against (its runs are bit for bit the ``dynamic`` loop's of
    before); about 4x slower.

Both return the port that carries theta [rad] and the port that takes
theta_dot_d [rad/s].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pydrake.multibody.plant import (
    AddMultibodyPlantSceneGraph,
    DiscreteContactApproximation,
    MultibodyPlant,
)
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    Integrator,
    LogVectorOutput,
    MatrixGain,
    Multiplexer,
)
from pydrake.systems.primitives import Saturation as SaturationSystem

from drake_constrained.maths.robot import Arm, ArmSpec, load_arm


class InternalLoop(NamedTuple):
    """Ports of an internal loop in a builder, and the arm it moves.

    Attributes:
        theta: output port of the joint angles [rad] (n).
        theta_dot_d: input port of the commanded joint velocities [rad/s] (n).
        arm: the arm whose plant is in the diagram (dynamic loop) or ``None``.
        integrator: the ``Integrator`` of the ideal loop (for its initial state).
        servo: the dynamic loop's servo (:class:`DrakeServo` or
            :class:`VelocityServo`; ``saturation_in`` gives its counters), or ``None``.
    """

    theta: object
    theta_dot_d: object
    arm: Arm | None
    integrator: Integrator | None
    servo: DrakeServo | VelocityServo | None = None


def add_ideal_loop(builder: DiagramBuilder, n: int, q0: np.ndarray) -> InternalLoop:
    integrator = builder.AddNamedSystem("ideal_internal_loop", Integrator(n))
    integrator.set_default_integral_value(np.asarray(q0, dtype=float))
    return InternalLoop(integrator.get_output_port(), integrator.get_input_port(), None, integrator)


class Saturation(NamedTuple):
    """What the servo met over a run (its counters at the end).

    Attributes:
        steps: plant steps counted.
        saturated_steps: plant steps with at least one actuator's request beyond
            its limit (so applied at the limit).
        torque_over_limit: (n,) per arm joint, max over the steps of
            |requested tau| / limit (above 1: clipped).
        speed_max: (n,) per arm joint, max over the steps of |theta_dot| [rad/s].
        first_saturated_s: the time of the first saturated step [s] (``None``: none).
    """

    steps: int
    saturated_steps: int
    torque_over_limit: np.ndarray
    speed_max: np.ndarray
    first_saturated_s: float | None = None

    @property
    def fraction(self) -> float:
        """Share of plant steps with an actuator at its limit."""
        return self.saturated_steps / self.steps if self.steps else 0.0


class VelocityServo(LeafSystem):
    """Joint-velocity servo with gravity compensation for a MultibodyPlant, clipped
    to the actuators' effort limits.

    tau_req = M(q) K_v (theta_dot_d - v) - tau_g(q) (as actuation, B^+ tau), and the
    output is tau_req clipped to +-limit, limit = ``effort_limit_scale`` x the model's
    effort limits [N m]. The clip is ours, counted, never the plant's silent clamp:
    :func:`add_dynamic_loop` lifts the plant's own limits.

    Inputs: ``state`` (the plant's [q; v]) and ``theta_dot_d`` (n) [rad/s].
    Outputs: ``actuation`` (the plant's actuators, clipped) and
    ``requested_actuation`` (before the clip) [N m], computed from the inputs (no
    delay; evaluated once per plant step and cached). Discrete state: the
    counters of :class:`Saturation`, updated at every plant step from the same
    cached request the plant receives.
    """

    def __init__(self, arm: Arm, gain: float, *, time_step: float, effort_limit_scale: float = 1.0):
        super().__init__()
        self.set_name("velocity_servo")
        plant = arm.plant
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self._gain = float(gain)
        self._v_indices = arm.v_indices
        n, nu = arm.n, plant.num_actuators()
        B = plant.MakeActuationMatrix()  # (nv, nu): generalized force = B u
        self._B_pinv = np.linalg.pinv(B)
        actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
        model_limits = np.array([a.effort_limit() for a in actuators])
        # A model without a limit (0 or inf in the file) gets none.
        self.limits = np.where(model_limits > 0, float(effort_limit_scale) * model_limits, np.inf)
        # Arm joint j <- the actuator on its velocity (-1: none, reported as 0).
        start = [a.joint().velocity_start() for a in actuators]
        self._actuator_of_joint = np.array(
            [start.index(v) if v in start else -1 for v in arm.v_indices]
        )
        self.state_input = self.DeclareVectorInputPort("state", plant.num_multibody_states())
        self.theta_dot_d_input = self.DeclareVectorInputPort("theta_dot_d", n)
        # Both outputs depend on the two inputs only: with Drake's default
        # prerequisites (every source, the counters among them) the counters'
        # update at each plant step made the request be computed twice per step.
        inputs = {
            self.input_port_ticket(port.get_index())
            for port in (self.state_input, self.theta_dot_d_input)
        }
        self.requested_actuation_output = self.DeclareVectorOutputPort(
            "requested_actuation", nu, self._calc_requested, prerequisites_of_calc=inputs
        )
        self.actuation_output = self.DeclareVectorOutputPort(
            "actuation", nu, self._calc_actuation, prerequisites_of_calc=inputs
        )
        # [steps, saturated steps, first saturated time (-1: none),
        #  max |u_req| / limit (nu), max |v| (n)]
        initial = np.zeros(3 + nu + n)
        initial[2] = -1.0
        self._counters = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._count)
        self._nu = nu

    def _calc_requested(self, context, output):
        x = self.state_input.Eval(context)
        command = self.theta_dot_d_input.Eval(context)
        plant, ctx = self._plant, self._context
        plant.SetPositionsAndVelocities(ctx, x)
        v = x[plant.num_positions() :]
        v_error = np.zeros(plant.num_velocities())
        v_error[self._v_indices] = command - v[self._v_indices]
        tau = plant.CalcMassMatrix(ctx) @ (self._gain * v_error)
        tau -= plant.CalcGravityGeneralizedForces(ctx)
        output.SetFromVector(self._B_pinv @ tau)

    def _calc_actuation(self, context, output):
        requested = self.requested_actuation_output.Eval(context)
        output.SetFromVector(np.clip(requested, -self.limits, self.limits))

    def _count(self, context, discrete_state):
        requested = self.requested_actuation_output.Eval(context)
        x = self.state_input.Eval(context)
        v = np.abs(x[self._plant.num_positions() :][self._v_indices])
        old = context.get_discrete_state(self._counters).get_value()
        nu = self._nu
        new = old.copy()
        ratio = np.abs(requested) / self.limits
        saturated = bool(np.any(ratio > 1.0))
        new[0] += 1.0
        new[1] += float(saturated)
        if saturated and old[2] < 0:
            new[2] = context.get_time()
        new[3 : 3 + nu] = np.maximum(old[3 : 3 + nu], ratio)
        new[3 + nu :] = np.maximum(old[3 + nu :], v)
        discrete_state.get_mutable_vector(self._counters).SetFromVector(new)

    def saturation_in(self, root_context) -> Saturation:
        """The counters in the diagram's ``root_context`` (e.g. after a run)."""
        return self.saturation(self.GetMyContextFromRoot(root_context))

    def saturation(self, context) -> Saturation:
        """The counters in this servo's ``context`` (e.g. after a run)."""
        c = context.get_discrete_state(self._counters).get_value()
        nu = self._nu
        per_actuator = c[3 : 3 + nu]
        joint = self._actuator_of_joint
        torque = np.where(joint >= 0, per_actuator[np.maximum(joint, 0)], 0.0)
        return Saturation(
            int(c[0]), int(c[1]), torque, c[3 + nu :].copy(), float(c[2]) if c[2] >= 0 else None
        )


def coriolis_torque_bound(arm: Arm, q: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """max |C(q, v) v| [N m] per plant velocity over |v_j| <= speeds_j on the arm's
    joints (others at rest): (C v)_i = v^T G_i v with G_i symmetric, recovered
    from Drake's bias term by polarisation (C(e_j + e_k) = G_jj + G_kk + 2 G_jk),
    and bounded by sum_jk |G_i,jk| s_j s_k."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(np.asarray(q, dtype=float)))
    nv, n = plant.num_velocities(), arm.n
    speeds = np.asarray(speeds, dtype=float)

    def bias(*joints):
        v = np.zeros(nv)
        v[arm.v_indices[list(joints)]] = 1.0
        plant.SetVelocities(context, v)
        return plant.CalcBiasTerm(context)

    diagonal = [bias(j) for j in range(n)]
    bound = np.zeros(nv)
    for j in range(n):
        bound += np.abs(diagonal[j]) * speeds[j] ** 2
        for k in range(j + 1, n):
            G_jk = 0.5 * (bias(j, k) - diagonal[j] - diagonal[k])
            bound += 2.0 * np.abs(G_jk) * speeds[j] * speeds[k]
    return bound


def servo_acceleration_bound(
    arm: Arm,
    q: np.ndarray,
    *,
    servo_gain: float,
    time_step: float,
    period: float,
    effort_limit_scale: float = 1.0,
    coriolis_speeds: np.ndarray | None = None,
) -> float:
    """The per-joint bound a_max [rad/s^2] on the change of a command held over
    ``period`` T [s] that keeps the dynamic loop's servo within its effort limits at q.

    Headroom: h_i = limit_i - |tau_g,i(q)| [N m] (gravity compensation comes first),
    less max |(C(q, v) v)_i| over joint speeds within ``coriolis_speeds`` [rad/s]
    when the servo compensates the Coriolis and centripetal terms
    (:func:`add_dynamic_loop`'s Drake servo asks for them too;
    :class:`VelocityServo` does not, ``None``). Accelerations |alpha_j| <= a ask at
    most a sum_j |M_ij(q)| of joint i, so a <= h_i / sum_j |M_ij| for every i. A
    command that ramps by a T per period is followed with a lag: the servo's
    velocity error shrinks by rho = (1 - K_v dt)^(T/dt) over a period (plant step
    dt) and grows by a T at each command step, so it peaks at a T / (1 - rho) and
    the servo then asks for the acceleration K_v a T / (1 - rho) (1.54 a for
    K_v T = 1, dt = T/10). Hence

        a_max = min_i h_i / sum_j |M_ij|  x  (1 - rho) / (K_v T).

    The change of gravity along the motion is left out (q is theta(0): the bound
    holds where the run starts). 0 where gravity alone takes a whole limit.
    """
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(np.asarray(q, dtype=float)))
    M = plant.CalcMassMatrix(context)[np.ix_(arm.v_indices, arm.v_indices)]
    B = plant.MakeActuationMatrix()  # (nv, nu), one actuator per actuated joint
    B_pinv = np.linalg.pinv(B)
    demand = np.abs(B_pinv @ plant.CalcGravityGeneralizedForces(context))
    if coriolis_speeds is not None:
        demand += np.abs(B_pinv) @ coriolis_torque_bound(arm, q, coriolis_speeds)
    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
    limits = float(effort_limit_scale) * np.array([a.effort_limit() for a in actuators])
    # Arm joint i <- its actuator u (a joint without one, or without a limit, binds nothing).
    bound = np.inf
    for i, v in enumerate(arm.v_indices):
        (on_joint,) = np.flatnonzero(B[v]) if np.any(B[v]) else (None,)
        if on_joint is not None and np.isfinite(limits[on_joint]) and limits[on_joint] > 0:
            headroom = max(limits[on_joint] - demand[on_joint], 0.0)
            bound = min(bound, headroom / np.abs(M[i]).sum())
    rho = (1.0 - servo_gain * time_step) ** round(period / time_step)
    return bound * (1.0 - rho) / (servo_gain * period)


def _actuation_limits(plant: MultibodyPlant, effort_limit_scale: float) -> np.ndarray:
    """The actuators' limits [N m]: the scale times the model's (inf where the model
    has none, 0 or inf in the file)."""
    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
    model_limits = np.array([a.effort_limit() for a in actuators])
    return np.where(model_limits > 0, float(effort_limit_scale) * model_limits, np.inf)


def _actuator_of_joint(arm: Arm) -> np.ndarray:
    """Arm joint j <- the actuator on its velocity (-1: none)."""
    plant = arm.plant
    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
    start = [a.joint().velocity_start() for a in actuators]
    return np.array([start.index(v) if v in start else -1 for v in arm.v_indices])


class DrakeServo(NamedTuple):
    """The dynamic loop's servo in Drake's systems, and its logs.

    The loggers sample at every plant step dt, at the state the plant steps from
    (a publish at t_k comes after the step to t_k and before the update at t_k), so
    sample k is what the plant received over [t_k, t_k+1]; the sample at the final
    time is no step and is dropped.

    What the plant received is the request clipped at ``limits`` (the
    ``Saturation`` system's min(max(u, -limit), limit), exact in floating point):
    :meth:`logs` recomputes it from the request rather than logging it too (a
    third 1 kHz logger).

    Attributes:
        requested: the logger of the request B^+ (M K_v e + C v - tau_g) [N m].
        state: the logger of the plant's state [q; v].
        limits: (nu,) the clip [N m] (inf: none).
        actuator_of_joint: (n,) arm joint -> actuator (-1: none, reported as 0).
        v_indices: the arm joints' velocities in the plant's v.
        num_positions: the plant's nq.
        time_step: dt [s].
    """

    requested: object
    state: object
    limits: np.ndarray
    actuator_of_joint: np.ndarray
    v_indices: np.ndarray
    num_positions: int
    time_step: float

    def _steps(self, root_context, logger) -> np.ndarray:
        log = logger.FindLog(root_context)
        before_end = log.sample_times() < root_context.get_time() - 0.5 * self.time_step
        return log.data()[:, before_end]

    def logs(self, root_context) -> dict[str, np.ndarray]:
        """The logs of the plant steps so far: ``t`` (K,) [s], ``requested`` and
        ``applied`` (K, nu) [N m], ``v`` (K, n) the arm's joint speeds [rad/s]."""
        log = self.requested.FindLog(root_context)
        t = log.sample_times()
        t = t[t < root_context.get_time() - 0.5 * self.time_step]
        state = self._steps(root_context, self.state)
        requested = self._steps(root_context, self.requested).T
        return {
            "t": t,
            "requested": requested,
            "applied": np.clip(requested, -self.limits, self.limits),
            "v": state[self.num_positions :][self.v_indices].T,
        }

    def saturation_in(self, root_context) -> Saturation:
        """The figures of :class:`Saturation` from the logs in the diagram's
        ``root_context`` (e.g. after a run)."""
        logs = self.logs(root_context)
        steps = len(logs["t"])
        if steps == 0:
            return Saturation(0, 0, np.zeros(len(self.v_indices)), np.zeros(len(self.v_indices)))
        ratio = np.abs(logs["requested"]) / self.limits
        saturated = np.any(ratio > 1.0, axis=1)
        per_actuator = ratio.max(axis=0)
        joint = self.actuator_of_joint
        torque = np.where(joint >= 0, per_actuator[np.maximum(joint, 0)], 0.0)
        first = np.flatnonzero(saturated)
        return Saturation(
            steps,
            int(np.count_nonzero(saturated)),
            torque,
            np.abs(logs["v"]).max(axis=0),
            float(logs["t"][first[0]]) if first.size else None,
        )


#: ``add_dynamic_loop``'s plant: Drake's discrete approximation by name.
DISCRETE_APPROXIMATIONS = {
    "tamsi": DiscreteContactApproximation.kTamsi,
    "sap": DiscreteContactApproximation.kSap,
    "similar": DiscreteContactApproximation.kSimilar,
    "lagged": DiscreteContactApproximation.kLagged,
}


def _lift_effort_limits(plant: MultibodyPlant) -> None:
    """No effort limit on any actuator of ``plant``: both dynamic loops' servos
    clip at the limits themselves (times ``effort_limit_scale``), and the plant's
    own clamp would apply the model's again, silently, whatever the scale."""
    for index in plant.GetJointActuatorIndices():
        plant.get_joint_actuator(index).set_effort_limit(np.inf)


def _joint_angles(builder: DiagramBuilder, arm, plant: MultibodyPlant):
    """The output port of theta [rad], the arm's joint angles selected from the
    plant's state [q; v] by a ``joint_angles`` MatrixGain added to ``builder``:
    both dynamic loops' theta."""
    select = np.zeros((arm.n, plant.num_multibody_states()))
    select[np.arange(arm.n), arm.q_indices] = 1.0
    theta = builder.AddNamedSystem("joint_angles", MatrixGain(select))
    builder.Connect(plant.get_state_output_port(), theta.get_input_port())
    return theta.get_output_port()


def add_dynamic_loop(
    builder: DiagramBuilder,
    spec: ArmSpec,
    q0: np.ndarray,
    *,
    time_step: float,
    servo_gain: float,
    effort_limit_scale: float = 1.0,
    discrete_approximation: str = "lagged",
    scene_graph: bool = False,
    sampled_output_ports: bool = False,
) -> InternalLoop:
    """The ``dynamic`` loop: a discrete plant and a servo of Drake's C++ systems.

        [theta_dot_d; x] -> MatrixGain (vd = K_v (theta_dot_d - v) on the arm's
        joints) -> InverseDynamics (M vd + C v - tau_g) -> MatrixGain (B^+) ->
        Saturation (+-limit) -> plant

    The plant has no contact to compute: no ``SceneGraph`` (no geometry is
    registered, so no geometry query at each step) and unsampled output ports (the
    plant's step does not also compute its outputs). Its discrete solver stays
    Drake's default, SAP (``"lagged"``): TAMSI (``"tamsi"``) steps ~15 % faster but
    holds the joint limits by penalty forces, which let a diverging run's joints
    far past them until the state overflowed (the paper's law at K_r = 10^5,
    40 s: NaN at t = 37 s; SAP's limit constraints keep it finite). The keyword
    options after ``effort_limit_scale`` put Drake's other defaults back
    (``True``, ``True``) or choose the solver, for benchmarks/dynamic_loop.py.
    The plant's own silent clamp at the model's limits is lifted: the
    ``Saturation`` applies them (times ``effort_limit_scale``), and the request
    before it is logged.
    """
    if scene_graph:
        plant, _ = AddMultibodyPlantSceneGraph(builder, time_step)
    else:
        plant = builder.AddSystem(MultibodyPlant(time_step))
    plant.set_name("plant")
    plant.set_discrete_contact_approximation(DISCRETE_APPROXIMATIONS[discrete_approximation])
    plant.SetUseSampledOutputPorts(sampled_output_ports)
    arm = load_arm(spec, plant=plant)
    plant.SetDefaultPositions(arm.full_positions(q0))
    limits = _actuation_limits(plant, effort_limit_scale)
    _lift_effort_limits(plant)
    n, nq, nv = arm.n, plant.num_positions(), plant.num_velocities()
    K_v = float(servo_gain)
    command = builder.AddNamedSystem("servo_input", Multiplexer([n, nq + nv]))
    # The desired acceleration K_v (theta_dot_d - v) on the arm's joints; none on any
    # other joint of the model (as the Python servo: their velocity error is 0).
    D = np.zeros((nv, n + nq + nv))
    D[arm.v_indices, np.arange(n)] = K_v
    D[arm.v_indices, n + nq + arm.v_indices] = -K_v
    acceleration = builder.AddNamedSystem("servo_acceleration", MatrixGain(D))
    inverse_dynamics = builder.AddNamedSystem(
        "servo_inverse_dynamics",
        InverseDynamics(plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics),
    )
    clip = builder.AddNamedSystem("servo_saturation", SaturationSystem(-limits, limits))
    state = plant.get_state_output_port()
    builder.Connect(state, command.get_input_port(1))
    builder.Connect(command.get_output_port(), acceleration.get_input_port())
    builder.Connect(
        acceleration.get_output_port(), inverse_dynamics.get_input_port_desired_acceleration()
    )
    builder.Connect(state, inverse_dynamics.get_input_port_estimated_state())
    requested = inverse_dynamics.get_output_port_generalized_force()
    to_actuation = np.linalg.pinv(plant.MakeActuationMatrix())
    # One actuator per velocity in order (Baxter's arm): B^+ = I exactly, and a
    # gain of I changes no finite value (x 1 + 0 y + ...), so the generalised force
    # is the request itself, one system fewer evaluated per plant step; otherwise
    # B^+ as a gain.
    if not np.array_equal(to_actuation, np.eye(plant.num_velocities())):
        gain = builder.AddNamedSystem("servo_requested_actuation", MatrixGain(to_actuation))
        builder.Connect(requested, gain.get_input_port())
        requested = gain.get_output_port()
    builder.Connect(requested, clip.get_input_port())
    builder.Connect(clip.get_output_port(), plant.get_actuation_input_port())
    loggers = []
    for name, port in (("requested", requested), ("state", state)):
        logger = LogVectorOutput(port, builder, time_step)
        logger.set_name(f"log_servo_{name}")
        loggers.append(logger)
    servo = DrakeServo(
        *loggers, limits, _actuator_of_joint(arm), arm.v_indices, nq, float(time_step)
    )
    theta = _joint_angles(builder, arm, plant)
    return InternalLoop(theta, command.get_input_port(0), arm, None, servo)


def add_python_dynamic_loop(
    builder: DiagramBuilder,
    spec: ArmSpec,
    q0: np.ndarray,
    *,
    time_step: float,
    servo_gain: float,
    effort_limit_scale: float = 1.0,
) -> InternalLoop:
    """The ``dynamic-python`` loop: the plant driven by :class:`VelocityServo`."""
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step)
    plant.set_name("plant")
    arm = load_arm(spec, plant=plant)
    q_full = arm.full_positions(q0)
    plant.SetDefaultPositions(q_full)
    servo = builder.AddSystem(
        VelocityServo(arm, servo_gain, time_step=time_step, effort_limit_scale=effort_limit_scale)
    )
    # The servo clips (and counts) at its limits; the plant's clamp would otherwise
    # apply the model's limits again, silently, whatever the scale.
    _lift_effort_limits(plant)
    builder.Connect(plant.get_state_output_port(), servo.state_input)
    builder.Connect(servo.actuation_output, plant.get_actuation_input_port())
    theta = _joint_angles(builder, arm, plant)
    return InternalLoop(theta, servo.theta_dot_d_input, arm, None, servo)
