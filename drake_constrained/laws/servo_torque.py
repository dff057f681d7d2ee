"""The torque the dynamic loop's servo asks for over one control step, as linear rows.

Behind Drake's servo (:func:`~drake_constrained.systems.internal_loop.add_dynamic_loop`)
every plant step dt asks for

    tau = B^+ (M(q) vd + C(q, v) v - tau_g(q)),   vd = K_v (u - v) on the arm's joints,

clipped at the effort limits. A command x [rad/s] that a controller sets at t_n is
first read by the plant's step at t_n + dt, from the state (q_1, v_1) that the
previous command led to (:class:`~drake_constrained.laws.problem.ServoLag`):
v_1 = v_0 + K_v dt (u_prev - v_0), q_1 = theta + dt v_1 (the plant steps
semi-implicitly). Its request is affine in x:

    tau_1(x) = L x + b,   L = K_v B^+ M(q_1)[:, arm],
                          b = B^+ (C(q_1, v_1) v_1 - tau_g(q_1)) - L v_1.

Over the rest of the step the servo's velocity error decays geometrically,
v_j - x = (1 - K_v dt)^(j-1) (v_1 - x), so each later request is (to the change of
M, C and tau_g along the step) the convex combination r tau_1 + (1 - r) tau_bias
(r in (0, 1], tau_bias = b + L v_1, what holding v_1 would cost): when both lie
within the limits, all do. Holding |tau_1(x)| <= (1 - margin) limit per actuator
therefore keeps the whole step unsaturated; the margin covers gravity's change
while the arm moves (|d tau_g / dq| |v| T ~ 0.2 N m on Baxter's s1 at the speed
bound against its 50 N m: 0.4 %). Drake's servo only (the Python servo leaves C v out).

Those rows bound one step; they cannot keep the arm out of configurations where
gravity alone takes a whole limit (at alpha = 1 the optimum heads for them: on case
I, SNOPT's run reaches 1.017x s1's limit in gravity alone at t = 11.7 s, where no
command is within the limits and the steps turn infeasible). So the static load is
bounded too, with a look-ahead as the tube has: gravity at the step's end held
``horizon`` h (the tube's tau) longer at its rate,

    tau_g(theta_0) + dtau_g/dq (T' + h) x  within  +-(1 - gravity_margin) limit,

(tau_g and dtau_g/dq at theta_0 in closed form, one compiled call:
:mod:`~drake_constrained.maths.gravity`; forward differences of Drake's gravity
term until issue 24's seventh session), relaxed where the load is already
past that to "no further" (the rows then hold 0), so x = 0 always meets them. A
step whose tube and constraint cannot meet gravity's rows is solved again
without them (:meth:`TorqueRows.without_gravity`): they are a margin, the
request's rows are the limits.

:meth:`ServoTorque.rows_for` builds both in one compiled call
(:func:`~drake_constrained.maths.dynamics.servo_rows`: M and C v - tau_g at q_1 by
recursive Newton-Euler on the chain, gravity at theta_0, B^+ and the bounds;
Drake's M and C v through pybind until issue 24's eighth session);
:meth:`ServoTorque.request` stays Drake's (the check the tests and the horizon
code read).

Units: N m, rad, rad/s; the plant's generalised coordinates.
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.maths.dynamics import CompiledDynamics, servo_rows
from drake_constrained.maths.gravity import CompiledGravity
from drake_constrained.maths.robot import Arm

#: Fraction of each effort limit the predicted request keeps free (module docstring).
TORQUE_MARGIN = 0.005
#: Fraction of each effort limit gravity alone may not take (module docstring).
GRAVITY_MARGIN = 0.05


class TorqueRows(NamedTuple):
    """``lower <= matrix @ x <= upper`` [N m]: the predicted first request of the
    step within the limits, one row per limited actuator (x [rad/s]), then from
    ``gravity_start`` on gravity's rows (:meth:`ServoTorque.rows_for`)."""

    matrix: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    gravity_start: int | None = None

    @property
    def has_gravity(self) -> bool:
        """Whether gravity's rows bind (not yet relaxed)."""
        return self.gravity_start is not None and bool(
            np.any(np.isfinite(self.upper[self.gravity_start :]))
        )

    def without_gravity(self) -> TorqueRows:
        """The request's rows alone (gravity's unbounded): where the tube, the
        constraint and gravity's margin cannot all be met in a step, the limits
        themselves still can."""
        lower, upper = self.lower.copy(), self.upper.copy()
        lower[self.gravity_start :], upper[self.gravity_start :] = -np.inf, np.inf
        return self._replace(lower=lower, upper=upper)

    def violation(self, x: np.ndarray) -> float:
        """max(0, largest row outside its bounds) [N m]."""
        value = self.matrix @ x
        return float(
            max(np.max(value - self.upper, initial=0.0), np.max(self.lower - value, initial=0.0))
        )


def _check_fraction(name: str, value: float) -> None:
    if not (0.0 <= value < 1.0):
        raise ValidationError(name, value, "a fraction in [0, 1)")


class ServoTorque:
    """The servo's predicted request (module docstring) for one arm, gain and limits.

    Args:
        arm: the arm (its plant gives M, C v, tau_g and the actuators' limits).
        servo_gain: K_v [1/s].
        time_step: the plant's step dt [s].
        effort_limit_scale: the scale on the model's effort limits the loop applies.
        margin: the fraction of each limit kept free (:data:`TORQUE_MARGIN`).
        gravity_margin: the fraction gravity alone leaves free (:data:`GRAVITY_MARGIN`).
        horizon: the gravity rows' look-ahead h [s] (0: none).
    """

    def __init__(
        self,
        arm: Arm,
        servo_gain: float,
        time_step: float,
        effort_limit_scale: float = 1.0,
        margin: float = TORQUE_MARGIN,
        gravity_margin: float = GRAVITY_MARGIN,
        horizon: float = 0.0,
    ):
        _check_fraction("margin", margin)
        _check_fraction("gravity_margin", gravity_margin)
        self.horizon = float(horizon)
        self.arm = arm
        self.gain = float(servo_gain)
        self.time_step = float(time_step)
        plant = arm.plant
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
        model = np.array([a.effort_limit() for a in actuators])
        limits = np.where(model > 0, float(effort_limit_scale) * model, np.inf)
        #: The actuators whose limit binds (finite), and their limits [N m].
        self.rows = np.flatnonzero(np.isfinite(limits))
        self.limits = limits[self.rows]
        #: The fraction of each limit the request's rows keep free.
        self.margin = float(margin)
        self._bound = (1.0 - self.margin) * self.limits
        #: The fraction of each limit gravity alone leaves free (the family search's
        #: slices read it too: :func:`~drake_constrained.systems.controllers.
        #: reconfigure_plan.gravity_load`).
        self.gravity_margin = float(gravity_margin)
        #: What gravity alone may take of each limit [N m]: (1 - gravity_margin) limits.
        self.gravity_bound = (1.0 - self.gravity_margin) * self.limits
        self._to_actuation = np.linalg.pinv(plant.MakeActuationMatrix())[self.rows]
        others = np.setdiff1d(np.arange(plant.num_velocities()), arm.v_indices)
        if np.any(self._to_actuation[:, others]):
            # Gravity comes from the arm's chain (maths/gravity.py): a limited
            # actuator on another joint would need that joint's share too.
            raise ValidationError(
                "robot", arm.spec.name, "effort-limited actuators on the arm's joints only"
            )
        #: B^+ on the arm's joints (the columns the gravity kernel fills).
        self._arm_actuation = np.ascontiguousarray(self._to_actuation[:, arm.v_indices])
        self._gravity_kernel = CompiledGravity(arm)
        # M, C v and tau_g on the chain for the rows (maths/dynamics.py: one call).
        self._dynamics_kernel = CompiledDynamics(arm)
        self._v_full = np.zeros(plant.num_velocities())
        self._g_full = np.zeros(plant.num_velocities())
        # An arm that is the whole plant (q, v in order): its state is set in one
        # call, without full_positions' checks, on the per-step path.
        self._state_is_arm = (
            plant.num_positions() == plant.num_velocities() == arm.n
            and np.array_equal(arm.q_indices, np.arange(arm.n))
            and np.array_equal(arm.v_indices, np.arange(arm.n))
        )

    def with_margin(self, margin: float) -> ServoTorque:
        """This model with the request's rows at (1 - ``margin``) of each limit,
        everything else (gravity's rows, the plant, the kernels) shared: the
        reconfiguring rollouts' stricter model
        (:data:`~drake_constrained.laws.reconfigure.ROLLOUT_TORQUE_MARGIN`)."""
        _check_fraction("margin", margin)
        other = copy.copy(self)
        other.margin = float(margin)
        other._bound = (1.0 - other.margin) * self.limits
        return other

    @property
    def size(self) -> int:
        """How many rows: the request's and gravity's per limited actuator."""
        return 2 * int(self.rows.size)

    def request(self, q: np.ndarray, v: np.ndarray, command: np.ndarray) -> np.ndarray:
        """The servo's request [N m] at the arm's state (q [rad], v [rad/s]) for the
        held ``command`` [rad/s], on the limited actuators: the law above, evaluated."""
        M, bias = self._dynamics(q, v)
        vd = self.gain * (np.asarray(command, dtype=float) - v)
        return self._to_actuation @ (M[:, self.arm.v_indices] @ vd + bias)

    def rows_for(
        self, theta: np.ndarray, v1: np.ndarray, theta_0: np.ndarray, period: float
    ) -> TorqueRows:
        """The rows on the step's command x from theta = theta(t_n) [rad] and v_1
        [rad/s], the velocity after the plant's step at t_n (q_1 = theta + dt v_1):
        the first request's (module docstring), then gravity's at theta~ = theta_0
        + T' x, T' = ``period`` [s], held :attr:`horizon` longer."""
        matrix, lower, upper = servo_rows(
            np.ascontiguousarray(theta, dtype=float),
            np.ascontiguousarray(v1, dtype=float),
            np.ascontiguousarray(theta_0, dtype=float),
            self.time_step,
            self.gain,
            period + self.horizon,
            self._arm_actuation,
            self._bound,
            self.gravity_bound,
            *self._dynamics_kernel.data,
        )
        return TorqueRows(matrix, lower, upper, self.rows.size)

    def gravity_and_derivative(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(the servo's gravity term -tau_g(q) on the limited actuators [N m], its
        derivative in the arm's q (rows, n) [N m/rad]): one compiled call."""
        tau, dtau = self._gravity_kernel.at(q)
        return -(self._arm_actuation @ tau), -(self._arm_actuation @ dtau)

    def _dynamics(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """(M(q), C(q, v) v - tau_g(q)) in the plant's velocities (the arm's joints at
        (q, v), any other at rest, as the servo holds them): M and C v from Drake,
        tau_g on the arm's joints from the chain (the only ones B^+ reads)."""
        plant, context, arm = self._plant, self._context, self.arm
        q = np.asarray(q, dtype=float)
        v_full = self._v_full
        v_full[arm.v_indices] = v
        if self._state_is_arm:  # one pybind call for the state
            plant.SetPositionsAndVelocities(context, np.concatenate((q, v_full)))
        else:
            plant.SetPositions(context, arm.full_positions(q))
            plant.SetVelocities(context, v_full)
        M = plant.CalcMassMatrix(context)
        g_full = self._g_full
        g_full[arm.v_indices] = self._gravity_kernel.at(q)[0]
        return M, plant.CalcBiasTerm(context) - g_full
