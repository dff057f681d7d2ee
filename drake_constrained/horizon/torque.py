"""The horizon program's torque rows: what the per-step controllers keep behind the servo.

Behind Drake's servo the per-step SQP and QP keep two sets of rows at every step
(:mod:`~drake_constrained.laws.servo_torque`): gravity's static load within
(1 - GRAVITY_MARGIN) of each effort limit, and the servo's first request of the step
within (1 - TORQUE_MARGIN) of it. Their counterparts on the knots of the horizon
program (``optimal --torque gravity|servo``):

* **gravity** (every knot n = 1..N): |g(theta_n)| <= (1 - GRAVITY_MARGIN) limit per
  limited actuator, g = -B^+ tau_g(theta_n) [N m], the servo's gravity term. The
  per-step rows hold gravity at the step's end with a look-ahead (a step sees only
  itself); the horizon program holds it at every knot, which is what the look-ahead
  approximates.
* **servo** (gravity and, for the command set at t_k, k = 0..N-1): the request

      tau_k = B^+ (M(theta_k) K_v e_k + C(theta_k, v_k) v_k - tau_g(theta_k))

  within (1 - TORQUE_MARGIN) limit, with the command u_k = (theta_k+1 - theta_k) / T,
  the servo's velocity when it is set v_k ~ u_k-1 (u_-1 = 0: the arm starts at
  rest) and its velocity error at that instant e_k ~ (u_k - u_k-1) / (1 - r),
  r = (1 - K_v dt)^(T / dt). Why: the servo's error decays by r over a period, so
  e_k = (u_k - u_k-1) + r e_k-1, whose value on a steady ramp of the commands is
  that one (exact for a constant change per period; the plant's velocity then lags
  by r e_k-1, which the C v term leaves out). That request is the first plant step's
  of the period, the per-step row's ``tau_1`` (``ServoTorque.rows_for``: L x + b
  with v_1 the lagged velocity); later requests of the period are convex
  combinations of it and of holding v, so bounding it bounds the period.

Values and gradients from Drake's AutoDiffXd plant (``ToAutoDiffXd``):
``CalcGravityGeneralizedForces`` for gravity, ``CalcInverseDynamics`` (M vd + C v,
no applied forces) minus gravity for the request, each row divided by its bound so
the program sees ratios (<= 1 inside). Units: N m, rad, rad/s, s.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.multibody.tree import MultibodyForces_

from drake_constrained.errors import ValidationError
from drake_constrained.laws.servo_torque import GRAVITY_MARGIN, TORQUE_MARGIN

#: What ``--torque`` may be: no rows (the kinematic program), gravity's, or both.
TORQUE_KINDS = ("off", "gravity", "servo")


@dataclasses.dataclass(frozen=True)
class KnotTorque:
    """The torque rows' model for one arm, servo and limits (module docstring).

    Attributes:
        kind: ``gravity`` or ``servo``.
        servo_gain: K_v [1/s]; time_step: the servo's dt [s].
        effort_limit_scale: the scale the loop applies to the model's limits.
        from_rest: the task's knot 0 is the run's start (v = 0 before it); False for
            a piece of a task (its knot 0's request needs the knot before it: skipped).
        gravity_margin: the fraction of each limit gravity's rows leave free (the
            per-step controllers' :data:`GRAVITY_MARGIN`); None: no gravity rows,
            the request's alone (``servo`` only: what the plant itself needs, since
            gravity may pass a limit in a transient the request stays within).
    """

    kind: str
    servo_gain: float
    time_step: float
    effort_limit_scale: float = 1.0
    from_rest: bool = True
    gravity_margin: float | None = GRAVITY_MARGIN

    def __post_init__(self):
        if self.kind not in TORQUE_KINDS[1:]:
            raise ValidationError("torque", self.kind, f"one of {', '.join(TORQUE_KINDS)}")
        if not (np.isfinite(self.servo_gain) and self.servo_gain > 0):
            raise ValidationError("internal_loop.servo_gain", self.servo_gain, "a gain > 0 [1/s]")
        if not (np.isfinite(self.effort_limit_scale) and self.effort_limit_scale > 0):
            raise ValidationError(
                "internal_loop.effort_limit_scale", self.effort_limit_scale, "a scale > 0"
            )
        if self.gravity_margin is None:
            if self.kind != "servo":
                raise ValidationError(
                    "gravity_margin", None, "a fraction in [0, 1) (None only with servo)"
                )
        elif not 0.0 <= self.gravity_margin < 1.0:
            raise ValidationError("gravity_margin", self.gravity_margin, "a fraction in [0, 1)")

    @property
    def gravity_rows(self) -> bool:
        """Whether gravity's rows are on (every kind but ``servo`` without them)."""
        return self.gravity_margin is not None

    @property
    def request(self) -> bool:
        """Whether the servo's request rows are on (``servo``)."""
        return self.kind == "servo"

    def lag_ratio(self, period: float) -> float:
        """r = (1 - K_v dt)^(T / dt): the servo's error left after one period."""
        return float(max(0.0, 1.0 - self.servo_gain * self.time_step) ** (period / self.time_step))

    @classmethod
    def from_settings(cls, kind: str, internal_loop) -> KnotTorque | None:
        """The model of ``kind`` (None for ``off``) from the scenario's
        ``internal_loop`` settings (its servo gain, step, effort-limit scale and
        gravity margin)."""
        if kind == "off":
            return None
        return cls(
            kind,
            float(internal_loop.servo_gain),
            float(internal_loop.time_step),
            float(internal_loop.effort_limit_scale),
            gravity_margin=float(internal_loop.gravity_margin),
        )


class TorqueRows:
    """The rows of one arm: gravity's at a knot, the request's at a command.

    Args:
        arm: the arm (:class:`~drake_constrained.maths.robot.Arm`).
        model: the :class:`KnotTorque`.
        period: the control period T [s].
    """

    def __init__(self, arm, model: KnotTorque, period: float):
        self.arm, self.model, self.period = arm, model, float(period)
        plant = arm.plant
        actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
        limits = np.array([a.effort_limit() for a in actuators])
        limits = np.where(limits > 0, model.effort_limit_scale * limits, np.inf)
        #: The limited actuators and their limits [N m].
        self.rows = np.flatnonzero(np.isfinite(limits))
        self.limits = limits[self.rows]
        # Without gravity's rows its ratios are read against the limits themselves.
        self.gravity_bound = (1.0 - (model.gravity_margin or 0.0)) * self.limits
        self.request_bound = (1.0 - TORQUE_MARGIN) * self.limits
        self._to_actuation = np.linalg.pinv(plant.MakeActuationMatrix())[self.rows]
        self._plant = plant.ToAutoDiffXd()
        self._context = self._plant.CreateDefaultContext()
        self._forces = MultibodyForces_[AutoDiffXd](self._plant)  # none applied
        self._double = plant.CreateDefaultContext()
        #: The servo's error left after one period, r, and the factor 1 / (1 - r)
        #: of the steady ramp's error (module docstring).
        self.lag = model.lag_ratio(period)
        self._gain = model.servo_gain / (1.0 - self.lag)

    @property
    def size(self) -> int:
        return int(self.rows.size)

    def _state(self, x: np.ndarray, derivatives: int) -> None:
        """The AutoDiff plant at the arm's (q, v) = x [:n], x[n:] (v zero when x
        holds q only), each with its derivatives; any other joint at rest."""
        plant, context, arm = self._plant, self._context, self.arm
        n = arm.n
        values = arm.full_positions(ExtractValue(x[:n]).reshape(-1))
        q = InitializeAutoDiff(values, np.zeros((values.size, derivatives))).reshape(-1)
        q[arm.q_indices] = x[:n]
        plant.SetPositions(context, q)
        nv = plant.num_velocities()
        v = InitializeAutoDiff(np.zeros(nv), np.zeros((nv, derivatives))).reshape(-1)
        if x.size > n:
            v[arm.v_indices] = x[n:]
        plant.SetVelocities(context, v)

    def gravity(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(g(q) / gravity bound, its gradient in q (rows, n)): the servo's gravity
        term -B^+ tau_g(q) [N m] over (1 - gravity_margin) limit (the limit
        itself without gravity's rows)."""
        q = np.asarray(q, dtype=float)
        self._state(InitializeAutoDiff(q).reshape(-1), q.size)
        tau_g = self._plant.CalcGravityGeneralizedForces(self._context)
        g = -(self._to_actuation @ tau_g) / self.gravity_bound
        return ExtractValue(g).reshape(-1), ExtractGradient(g)

    def request(
        self, before: np.ndarray | None, q: np.ndarray, after: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(tau_k / request bound, its gradient in (theta_k-1, theta_k, theta_k+1)
        (rows, 3 n)): the request of the command set at theta_k = ``q`` towards
        ``after``, the previous knot ``before`` (None: from rest, its columns zero).

        tau = B^+ (ID(q, v, vd) - tau_g(q)) with v = u_k-1, vd = K_v (u_k - u_k-1)
        / (1 - r): AutoDiff in (q, v) with vd held, and d tau / d vd = B^+ M(q)."""
        arm, T = self.arm, self.period
        n = arm.n
        q = np.asarray(q, dtype=float)
        u = (np.asarray(after, dtype=float) - q) / T
        u_prev = np.zeros(n) if before is None else (q - np.asarray(before, dtype=float)) / T
        vd = self._gain * (u - u_prev)
        self._state(InitializeAutoDiff(np.concatenate([q, u_prev])).reshape(-1), 2 * n)
        plant, context = self._plant, self._context
        nv = plant.num_velocities()
        vd_full = np.zeros(nv)
        vd_full[arm.v_indices] = vd
        vd_ad = InitializeAutoDiff(vd_full, np.zeros((nv, 2 * n))).reshape(-1)
        tau = plant.CalcInverseDynamics(context, vd_ad, self._forces)
        tau = tau - plant.CalcGravityGeneralizedForces(context)
        r = (self._to_actuation @ tau) / self.request_bound
        d_qv = ExtractGradient(r)  # (rows, 2 n): d/dq at fixed v, vd; d/dv
        double = arm.plant
        double.SetPositions(self._double, arm.full_positions(q))
        M = double.CalcMassMatrix(self._double)[:, arm.v_indices]
        d_vd = (self._to_actuation @ M) / self.request_bound[:, None]
        d_q, d_v = d_qv[:, :n], d_qv[:, n:]
        # v = (theta_k - theta_k-1) / T, vd = g (theta_k+1 - 2 theta_k + theta_k-1) / T
        # (from rest: v = 0, vd = g (theta_k+1 - theta_k) / T).
        a = self._gain / T
        gradient = np.zeros((self.size, 3 * n))
        gradient[:, 2 * n :] = a * d_vd
        if before is None:
            gradient[:, n : 2 * n] = d_q - a * d_vd
        else:
            gradient[:, :n] = -d_v / T + a * d_vd
            gradient[:, n : 2 * n] = d_q + d_v / T - 2 * a * d_vd
        return ExtractValue(r).reshape(-1), gradient

    def acceleration_caps(self, q: np.ndarray, fraction: float) -> np.ndarray:
        """(n,) [rad/s^2]: per joint, the change of its command per period over T
        that takes ``fraction`` of what gravity leaves of its actuator's request
        bound at ``q``, by the request's acceleration term alone: a_j = fraction
        (bound_i - |g_i(q)|) / (|(B^+ M(q))_ij| K_v / (1 - r) T), i the actuator
        that drives joint j most (Baxter's: its own). The braking start's cap
        (:class:`~drake_constrained.horizon.starts.Braking`); joints no limited
        actuator drives get no cap (inf)."""
        arm = self.arm
        q = np.asarray(q, dtype=float)
        load = np.abs(self.gravity(q)[0]) * self.gravity_bound
        margin = np.maximum(self.request_bound - load, 0.0)
        arm.plant.SetPositions(self._double, arm.full_positions(q))
        M = arm.plant.CalcMassMatrix(self._double)[:, arm.v_indices]
        effect = np.abs(self._to_actuation @ M)  # (rows, n)
        caps = np.full(arm.n, np.inf)
        for j in range(arm.n):
            i = int(np.argmax(effect[:, j]))
            if effect[i, j] > 0:
                caps[j] = fraction * margin[i] / (effect[i, j] * self._gain * self.period)
        return caps


_ROWS: dict = {}


def knot_rows(arm, model: KnotTorque, period: float) -> TorqueRows:
    """The :class:`TorqueRows` of ``arm``, ``model`` and ``period`` [s], built once
    per process (the AutoDiff plant's conversion is the costly part)."""
    key = (id(arm), dataclasses.replace(model, from_rest=True), float(period))
    hit = _ROWS.get(key)
    if hit is None or hit.arm is not arm:
        hit = _ROWS[key] = TorqueRows(arm, model, period)
    return hit
