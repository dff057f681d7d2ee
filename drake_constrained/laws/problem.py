"""The control problem and the pieces of one control step, below the Drake systems.

What every control law and the horizon program share, free of Drake's systems
framework (and of I/O): the arm with its constraint and the indices' scales
(:class:`ControlProblem`, :func:`index_scales`), a step's status and result
(:class:`StepStatus`, :class:`StepResult`), the joint-velocity box of eqs. 41-42
(:func:`step_box`, with the servo-aware :func:`rate_limited_box` and
:func:`braking_box`), the tube's lookahead (:func:`lookahead_time`,
:func:`lookahead_tube`), and the settings' checks. Units: radians, rad/s, metres,
positions in the base frame W.

The Drake shell that runs a law every T and keeps its state in the Context is
:mod:`drake_constrained.systems.controllers.base`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.maths.chain import ChainData, chain_data
from drake_constrained.maths.constraint import Constraint, ConstraintSpec
from drake_constrained.maths.indices import w_k, w_r
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import Arm


class StepStatus(enum.IntEnum):
    """Outcome of one control step."""

    OK = 0
    #: The solver failed or reported infeasibility; the documented fallback was used.
    FALLBACK = 1
    #: The first solver did not converge; a second one solved the same program.
    RETRIED = 2
    #: Accepted, but the solver says it could not reach the requested accuracy
    #: (SNOPT's info 3, which Drake reports as success).
    INACCURATE = 3


class StepResult(NamedTuple):
    """One step's command and how it was obtained.

    Attributes:
        theta_dot: (n,) joint-velocity command [rad/s].
        status: :class:`StepStatus`.
        solver_code: the solver's own status code (0 if no solver).
        solves: how many programs the step solved (the QP's re-linearisations;
            a diagnostic, nothing reads it back).
        state: the law's state for the next step (the SQP-on-daqp's BFGS matrix,
            flattened), which the Drake shell keeps in the Context; ``None``: the
            law has none.
    """

    theta_dot: np.ndarray
    status: StepStatus = StepStatus.OK
    solver_code: int = 0
    solves: int = 1
    state: np.ndarray | None = None


@dataclass
class ControlProblem:
    """The arm, its kinematics and the constraint anchored at theta(0).

    Each controller makes its own (a :class:`Kinematics` owns a plant context).
    """

    arm: Arm
    kinematics: Kinematics
    constraint: Constraint
    q0: np.ndarray

    @classmethod
    def create(cls, arm: Arm, constraint_spec: ConstraintSpec, q0) -> ControlProblem:
        q0 = arm.check_configuration(q0, "q0")
        kinematics = Kinematics(arm)
        constraint = Constraint(constraint_spec, kinematics.at(q0))
        return cls(arm=arm, kinematics=kinematics, constraint=constraint, q0=q0)

    @cached_property
    def chain(self) -> ChainData:
        """The arm's constant transforms for the compiled kernels (read once)."""
        return chain_data(self.arm)


class IndexScales(NamedTuple):
    """Magnitudes s_k, s_r [m^3] that ``normalize_indices`` divides w_k, w_r by."""

    w_k: float
    w_r: float


def index_scales(problem: ControlProblem, samples: int = 256, seed: int = 0) -> IndexScales:
    """The scales of ``normalize_indices``, the same for every optimising controller.

    s_r = w_r(theta(0)), the start of the task; s_k = the largest w_k over
    ``samples`` configurations drawn (seeded, so deterministic) uniformly within
    the joint limits, because w_k(theta(0)) can be zero (the paper's start is a
    kink of w_k). Weighing w_k / s_k against w_r / s_r is a different problem
    from the paper's (whose w_k ~ 1e-4 m^3 is swamped by w_r ~ 0.08 m^3 unless
    alpha is near 1); the controllers label it so.
    """
    arm, constraint, kinematics = problem.arm, problem.constraint, problem.kinematics
    rng = np.random.default_rng(seed)
    best_k = max(
        w_k(kinematics.at(arm.q_lower + u * (arm.q_upper - arm.q_lower)))
        for u in rng.random((samples, arm.n))
    )
    return IndexScales(w_k=best_k, w_r=w_r(kinematics.at(problem.q0), constraint))


def task_velocity(
    K_p: np.ndarray, p_d: np.ndarray, p_e: np.ndarray, p_d_dot: np.ndarray
) -> np.ndarray:
    """u_p = K_p (p_d - p_e) + p_d_dot [m/s] in W (eq. 24): the Cartesian velocity
    every controller's tracking asks for (K_p [1/s] per axis, positions [m])."""
    return K_p * (p_d - p_e) + p_d_dot


def step_box(
    arm: Arm, theta: np.ndarray, period: float, speed_limit: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) [rad/s], eqs. 41-42 as one box on a command held for ``period``
    T [s] from theta [rad]: max(-v, (theta^- - theta)/T) <= theta_dot <=
    min(v, (theta^+ - theta)/T), v = ``speed_limit``. Empty (lower > upper in some
    joint) when theta is outside its limits by more than v T."""
    lower = np.maximum(-speed_limit, (arm.q_lower - theta) / period)
    upper = np.minimum(speed_limit, (arm.q_upper - theta) / period)
    return lower, upper


class ServoLag(NamedTuple):
    """How the dynamic loop's velocity servo follows a command held over a period.

    The servo asks for the acceleration K_v (theta_dot_d - v) at every plant step
    dt (after gravity and, behind Drake's servo, the Coriolis terms:
    :func:`~drake_constrained.systems.internal_loop.add_dynamic_loop`); the plant
    steps semi-implicitly, q += dt v+. A command u that a controller computes at
    t_n reaches the plant one plant step later (the plant's step at t_n reads the
    command held before), so with c = K_v dt, N = T / dt and v_0 the velocity at
    t_n:

        v_1 = v_0 + c (u_prev - v_0),   v_j - u = (1 - c)^(j-1) (v_1 - u), j = 1..N
        theta(t_n + T) - theta(t_n) = dt sum_j v_j = (T - G) u + G v_1,
        G = ``lead`` = dt (1 - (1 - c)^N) / c [s],
        v(t_n + T) = u + ``decay`` (v_1 - u),   ``decay`` = (1 - c)^(N-1).

    (G = 6.5 ms of T = 10 ms at K_v = 100 /s, dt = 1 ms: the arm covers barely a
    third of a new command's step within it.) Exact for the servo as modelled
    (no saturation, no joint-limit penalty), which the rate limit keeps it.
    """

    gain: float
    time_step: float
    lead: float
    decay: float

    @classmethod
    def of(cls, servo_gain: float, time_step: float, period: float) -> ServoLag:
        K_v, dt, T = float(servo_gain), float(time_step), float(period)
        if not (np.isfinite(K_v) and K_v > 0 and 0 < dt < 1.0 / K_v and dt <= T):
            raise ValidationError(
                "servo", (K_v, dt), "K_v > 0 [1/s] and 0 < dt < min(1/K_v, T) [s]"
            )
        c, N = K_v * dt, max(int(round(T / dt)), 1)
        return cls(K_v, dt, dt * (1.0 - (1.0 - c) ** N) / c, (1.0 - c) ** (N - 1))

    def first_velocity(self, v0: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """v_1 [rad/s]: the velocity after the plant's step at t_n, which still
        follows the ``previous`` command."""
        return v0 + (self.gain * self.time_step) * (previous - v0)

    def end_velocity(self, v1: np.ndarray, command: np.ndarray) -> np.ndarray:
        """v(t_n + T) [rad/s] under ``command`` held from t_n."""
        return command + self.decay * (v1 - command)


def rate_limited_box(
    lower: np.ndarray, upper: np.ndarray, previous: np.ndarray, change: float
) -> tuple[np.ndarray, np.ndarray]:
    """The step box [lower, upper] [rad/s] intersected with |x - previous| <=
    ``change`` (a_max T) per joint.

    Where the two do not meet (the joint-limit box has moved past the rate limit's
    reach, or ``previous`` is outside it), the step box wins: that joint's bounds
    become the point of [lower, upper] nearest to the rate-limited interval, so
    the box stays non-empty whenever the step box is (the limits first, the rate
    limit where it can be kept). Expects lower <= upper.
    """
    lo = np.minimum(np.maximum(previous - change, lower), upper)
    hi = np.minimum(np.maximum(previous + change, lower), upper)
    return lo, hi


def braking_box(
    arm: Arm,
    theta: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    acceleration_bound: float,
    delay: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The step box [lower, upper] [rad/s] cut so that each joint can still stop
    before its limit at a_max = ``acceleration_bound`` [rad/s^2]: towards a limit d
    [rad] away, |x| <= b(d) with b^2 / (2 a_max) + b ``delay`` = d (``delay`` [s]:
    the step's own T and the servo's lead, before a slower command shows), i.e.
    b = a_max (sqrt(delay^2 + 2 d / a_max) - delay). Without it the joint-limit box
    (eq. 41) would stop a fast joint within one step, which no rate limit allows:
    the step becomes infeasible and the servo saturates. Keeps lower <= upper
    where the box had it (b >= 0)."""
    a = float(acceleration_bound)
    to_upper = np.maximum(arm.q_upper - theta, 0.0)
    to_lower = np.maximum(theta - arm.q_lower, 0.0)
    up = a * (np.sqrt(delay * delay + 2.0 * to_upper / a) - delay)
    down = a * (np.sqrt(delay * delay + 2.0 * to_lower / a) - delay)
    hi = np.maximum(np.minimum(upper, up), lower)
    lo = np.minimum(np.maximum(lower, -down), hi)
    return lo, hi


def lookahead_time(
    problem: ControlProblem, period: float, delta: float, acceleration_bound: float, lag: ServoLag
) -> float:
    """tau [s] of the optimisers' look-ahead tube behind a rate-limited servo.

    A greedy step drives p_e to the tube's wall (the indices gain there); with the
    command's change bounded by a_max T per step the arm then cannot stop at it.
    The look-ahead rows also hold p_e + tau (Jv_WE x - p_d_dot) within the tube
    (the command held tau longer), so the relative speed towards a wall stays
    below its distance / tau. Braking from there within one step's worth of
    headroom needs the task acceleration 2 delta / (tau (T + tau)); the rate
    limit gives at least a_max sigma_min(Jv_WE) at theta(0) in any direction, of
    which half is left to the task (the rest brakes the self-motion and keeps the
    constraint): tau (T + tau) = 4 delta / (a_max sigma_min), plus the servo's
    lead G (:class:`ServoLag`), the time a new command takes to show. 0 without a
    rate limit (a_max = inf: the arm stops at once).
    """
    if not np.isfinite(acceleration_bound):
        return 0.0
    cfg = problem.kinematics.at(problem.q0)
    sigma = max(float(np.linalg.svd(cfg.Jv_WE, compute_uv=False)[-1]), 1e-9)
    need = 4.0 * delta / (acceleration_bound * sigma)
    return 0.5 * (np.sqrt(period * period + 4.0 * need) - period) + lag.lead


def lookahead_tube(
    p_e0: np.ndarray,
    p_d_next: np.ndarray,
    p_d_dot: np.ndarray,
    delta: float,
    period: float,
    lookahead: float,
    p_d_ahead: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) [m] on p_e(theta~) at the step's end: the tube p_d(t+T) +-
    delta, and with the command held ``lookahead`` tau [s] longer (p_e moving on at
    its step's mean velocity (p_e(theta~) - p_e0) / T', p_d at p_d_dot) the tube
    there too; to first order that is p_e(theta~) within p_e0 + T' / (T' + tau)
    (p_d(t+T) + tau p_d_dot - p_e0 +- delta), p_e0 = p_e(theta_0) [m], T' =
    ``period`` (:meth:`ControllerSystem.predicted_step`). With ``p_d_ahead`` =
    p_d(t + T + tau) [m] read from the path ahead (:meth:`ControllerSystem.
    preview_path`) that point replaces the extrapolation p_d(t+T) + tau p_d_dot,
    so the look-ahead turns before a corner of the path. Where the two do not meet
    the tube at t + T wins (the look-ahead's interval clipped into it)."""
    lower, upper = p_d_next - delta, p_d_next + delta
    share = period / (period + lookahead)
    if p_d_ahead is None:
        ahead = p_d_next + lookahead * p_d_dot - p_e0
    else:
        ahead = p_d_ahead - p_e0
    lo = np.minimum(np.maximum(p_e0 + share * (ahead - delta), lower), upper)
    hi = np.minimum(np.maximum(p_e0 + share * (ahead + delta), lower), upper)
    return lo, hi


def check_alpha(alpha: float) -> float:
    """alpha, the weight of w_k against w_r, as a float in [0, 1], or ValidationError."""
    if not (np.isfinite(alpha) and 0.0 <= alpha <= 1.0):
        raise ValidationError("alpha", alpha, "a weight in [0, 1]")
    return float(alpha)


def check_gains(K_p) -> np.ndarray:
    """K_p as an array of three positive Cartesian gains [1/s], or ValidationError."""
    K_p = np.asarray(K_p, dtype=float)
    if K_p.shape != (3,) or not np.all(K_p > 0):
        raise ValidationError("K_p", K_p.tolist(), "three positive gains [1/s]")
    return K_p


def speed_limit(arm: Arm, velocity_bound: float) -> np.ndarray:
    """|theta_dot_i| bound [rad/s] per joint: ``velocity_bound``, capped by the
    model's own speed limits (eq. 42)."""
    return np.minimum(check_positive("velocity_bound", velocity_bound), arm.v_max)


def check_positive(field: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValidationError(field, value, "a positive number")
    return value
