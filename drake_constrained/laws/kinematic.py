"""The kinematic law of eqs. 22-32 and its ``bounded`` variant, as functions.

With S = blockdiag(N, I_{n-k}) and z = [u_f; theta_dot_k+1..n],

    e_p  = p_d - p_e,   u_p = K_p e_p + p_d_dot                    (W frame)
    theta_c = [-A^+ k_c f; 0]             drift correction, A theta_c = -k_c f
    mu   = S^T (K_k grad w_k + K_r grad w_r)
    z    = J_rp^+ (u_p - Jv_WE theta_c) + (I - J_rp^+ J_rp) mu
    theta_dot_d = theta_c + S z

so that Jv_WE theta_dot_d = u_p and A theta_dot_d[:k] = -k_c f exactly
(:func:`kinematic_command`). The paper puts mu_k in the null space of J_kp (eq.
30), which in general leaves the constraint; here both gradients go through S
(``docs/formulation.md``). For the ``body`` kind f does not exist and theta_c = 0.

:func:`bounded_command` is the ``bounded`` null-space law (not the paper's): it
keeps the direction of the last term and bounds its length, within the speed and
joint limits, never past the maximum of K_k w_k + K_r w_r along it, with a
position-level correction of the step (docs/kinematic_stability.md); behind a
torque-limited servo it also limits how fast the null-space motion changes
(``acceleration_bound``) and feeds the servo's velocity error forward
(:attr:`KinematicLaw.servo`). Both read the arm and its constraint
(:class:`~drake_constrained.laws.problem.ControlProblem`) and the law's constants
(:class:`KinematicLaw`), and keep nothing between calls. The Drake shell is
:class:`~drake_constrained.systems.controllers.kinematic.KinematicController`.

For the ``plane`` and ``point`` kinds (behind the ideal loop or the ``dynamic``
loop's Drake servo) :func:`command` runs the step as one compiled call,
:func:`compiled_command` (:mod:`~drake_constrained.maths.kinematic_step`; the same
numbers to round-off); ``KinematicLaw.compiled = False`` keeps the numpy path
here, the reference, which the other kinds always take.

Gains: K_p [1/s] (3 diagonal entries), K_k and K_r [rad/s per m^3/rad]; positions
in the base frame W [m], joint angles [rad].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import ControlProblem, step_box, task_velocity
from drake_constrained.maths import _linalg
from drake_constrained.maths.indices import constrained_jacobian, evaluate_indices
from drake_constrained.maths.kinematic_step import kinematic_step
from drake_constrained.maths.kinematics import Configuration

#: The paper's K_p = diag(2.5, 3, 3.75) [1/s].
PAPER_KP = (2.5, 3.0, 3.75)

#: ``controller.null_space``: the paper's gradient step, or the bounded one.
NULL_SPACE_LAWS = ("gradient", "bounded")

#: The paper's Table 2, experiments 1..4: (K_k, K_r).
TABLE2_GAINS = {1: (0.0, 0.0), 2: (1.0, 0.0), 3: (0.0, 0.3), 4: (5.0, 0.5)}


def table2_gains(experiment: int) -> tuple[float, float]:
    """(K_k, K_r) of the paper's Table 2 experiment 1..4."""
    if experiment not in TABLE2_GAINS:
        raise ValidationError("table2", experiment, "an experiment number 1..4")
    return TABLE2_GAINS[experiment]


class LawParts(NamedTuple):
    """The pieces of eqs. 22-32 at one theta.

    theta_c + S z_p is the tracking and drift-correction command [rad/s], S z_n the
    null-space motion at the full gains (z_n and mu ``None`` when K_k = K_r = 0);
    J = J_rp and its pseudo-inverse, from which the null-space projector
    I - J^+ J is applied; cfg the configuration they were evaluated at.
    """

    cfg: Configuration
    theta_c: np.ndarray
    S: np.ndarray
    z_p: np.ndarray
    z_n: np.ndarray | None
    mu: np.ndarray | None
    J: np.ndarray
    J_pinv: np.ndarray

    @property
    def command(self) -> np.ndarray:
        """The paper's command [rad/s]: theta_c + S (z_p + z_n)."""
        z = self.z_p + self.z_n if self.z_n is not None else self.z_p
        return self.theta_c + self.S @ z

    def null_space_part(self, z: np.ndarray) -> np.ndarray:
        """(I - J^+ J) z: the part of z in reduced coordinates that moves neither
        the task nor the constraint."""
        return z - self.J_pinv @ (self.J @ z)


def law_parts(
    problem: ControlProblem,
    theta: np.ndarray,
    p_d: np.ndarray,
    p_d_dot: np.ndarray,
    K_p: np.ndarray,
    K_k: float = 0.0,
    K_r: float = 0.0,
    kink_branch: int = 1,
) -> LawParts:
    """The pieces of eqs. 22-32 at theta [rad] (:class:`LawParts`)."""
    constraint = problem.constraint
    cfg = problem.kinematics.at(theta)
    cj = constrained_jacobian(cfg, constraint)
    k = cfg.k
    u_p = task_velocity(K_p, p_d, cfg.p_WE, p_d_dot)
    theta_c = np.zeros(cfg.n)
    if constraint.holonomic:
        f = constraint.residual(cfg)
        theta_c[:k] = -constraint.gain * _linalg.lstsq(cj.A, f)
    J = cj.J_rp
    J_pinv = _linalg.pinv(J)
    z_p = J_pinv @ (u_p - cfg.Jv_WE @ theta_c)
    z_n = mu = None
    if K_k or K_r:
        which = tuple(name for name, gain in (("w_k", K_k), ("w_r", K_r)) if gain)
        ind = evaluate_indices(cfg, constraint, kink_branch=kink_branch, jacobian=cj, which=which)
        mu = cj.S.T @ (K_k * ind.grad_w_k + K_r * ind.grad_w_r)
        z_n = mu - J_pinv @ (J @ mu)
    return LawParts(cfg, theta_c, cj.S, z_p, z_n, mu, J, J_pinv)


def kinematic_command(*arguments, **keywords) -> np.ndarray:
    """theta_dot_d [rad/s] of eqs. 22-32 (module docstring): the command of
    :func:`law_parts` (its arguments: the problem, theta [rad], the desired p_d
    [m], p_d_dot [m/s] (W), gains K_p [1/s], K_k, K_r, the kink branch)."""
    return law_parts(*arguments, **keywords).command


@dataclass(frozen=True)
class KinematicLaw:
    """The constants of one kinematic law (what a step reads besides its inputs).

    Attributes:
        period: T [s].
        K_p: (3,) Cartesian gains [1/s]; K_k, K_r: the null-space gains (>= 0).
        speed_limit: (n,) |theta_dot_i| bound of the ``bounded`` law [rad/s].
        kink_branch: subgradient choice at a zero of an index.
        null_space: ``gradient`` (the paper's) or ``bounded``.
        acceleration_bound: the ``bounded`` law's bound on the change of its
            null-space motion per step over T [rad/s^2] (inf: none).
        servo: (K_v [1/s], dt [s]) of the velocity servo whose error the
            ``bounded`` law feeds forward, or ``None`` (the ideal loop).
        servo_compensates_coriolis: that servo asks for C(q, v) v itself.
        compiled: run the step as one compiled call where it applies
            (:func:`compiled_applies`; :mod:`~drake_constrained.maths.kinematic_step`),
            ``False``: the numpy path, the reference.
    """

    period: float
    K_p: np.ndarray
    speed_limit: np.ndarray
    K_k: float = 0.0
    K_r: float = 0.0
    kink_branch: int = 1
    null_space: str = "gradient"
    acceleration_bound: float = np.inf
    servo: tuple[float, float] | None = None
    servo_compensates_coriolis: bool = True
    compiled: bool = True

    @property
    def which(self) -> tuple[str, ...]:
        """The indices whose gradient the null-space term needs (a zero gain skips it)."""
        return tuple(name for name, gain in (("w_k", self.K_k), ("w_r", self.K_r)) if gain)


class BiasScratch:
    """A plant Context :func:`bias_acceleration` reuses (scratch: every call sets
    it whole, so nothing carries between calls)."""

    def __init__(self):
        self.context = None


def command(
    problem: ControlProblem,
    law: KinematicLaw,
    theta: np.ndarray,
    p_d: np.ndarray,
    p_d_dot: np.ndarray,
    previous: np.ndarray | None = None,
    scratch: BiasScratch | None = None,
) -> np.ndarray:
    """theta_dot_d [rad/s] at theta [rad] for the desired p_d [m], p_d_dot [m/s] (W):
    the law ``law.null_space`` names, the paper's (``gradient``) or
    :func:`bounded_command` (``bounded``, which alone reads ``previous``, the
    command held over the last step [rad/s]). With ``law.compiled``, where
    :func:`compiled_applies`, the same by :func:`compiled_command`."""
    if law.compiled and compiled_applies(problem, law):
        return compiled_command(problem, law, theta, p_d, p_d_dot, previous)
    parts = law_parts(problem, theta, p_d, p_d_dot, law.K_p, law.K_k, law.K_r, law.kink_branch)
    if law.null_space == "bounded":
        return bounded_command(problem, law, theta, parts, previous, scratch)
    return parts.command


def compiled_applies(problem: ControlProblem, law: KinematicLaw) -> bool:
    """Whether :func:`compiled_command` covers this step: the world-direction kinds
    (``plane``, ``point``: the compiled chain's constraint), behind the ideal loop
    or a servo that compensates C(q, v) v (the ``dynamic`` loop's Drake servo; the
    ``dynamic-python`` servo's Coriolis feed-forward needs Drake's plant)."""
    return problem.constraint.world_directions and (
        law.servo is None or law.servo_compensates_coriolis
    )


_NO_PREVIOUS = np.empty(0)


def compiled_command(
    problem: ControlProblem,
    law: KinematicLaw,
    theta: np.ndarray,
    p_d: np.ndarray,
    p_d_dot: np.ndarray,
    previous: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`command` [rad/s] by one compiled call,
    :func:`~drake_constrained.maths.kinematic_step.kinematic_step` (only where
    :func:`compiled_applies`; the numpy path's numbers to round-off, tests)."""
    constraint, arm = problem.constraint, problem.arm
    lag_rotation = 0.0 if law.servo is None else 1.0 / law.servo[0] - law.servo[1]
    return kinematic_step(
        _kernel_array(theta),
        _kernel_array(p_d),
        _kernel_array(p_d_dot),
        _kernel_array(law.K_p),
        float(law.K_k),
        float(law.K_r),
        int(law.kink_branch),
        law.null_space == "bounded",
        float(law.period),
        _kernel_array(law.speed_limit),
        arm.q_lower,
        arm.q_upper,
        float(law.acceleration_bound),
        _NO_PREVIOUS if previous is None else _kernel_array(previous),
        law.servo is not None,
        lag_rotation,
        constraint.gain,
        *problem.chain,
        constraint.D_W_contiguous,
        constraint.p_WC0,
    )


def _kernel_array(array) -> np.ndarray:
    """``array`` as the kernel's one argument type, a writable C-order float64 array:
    a read-only one (Drake's input ports give those) would be another numba
    signature, another ~50 s compilation and another cache to load."""
    if (
        isinstance(array, np.ndarray)
        and array.dtype == np.float64
        and array.flags.c_contiguous
        and array.flags.writeable
    ):
        return array
    return np.array(array, dtype=float)


def bounded_command(
    problem: ControlProblem,
    law: KinematicLaw,
    theta: np.ndarray,
    parts: LawParts,
    previous: np.ndarray | None,
    scratch: BiasScratch | None,
) -> np.ndarray:
    """The ``bounded`` law from :func:`law_parts`' ``parts`` at theta [rad]:
    theta_dot_d [rad/s] = a + sigma b + c.

    a = theta_c + S z_p is the paper's tracking and drift-correction command,
    b = S z_n its null-space motion at the full gains (ascent of
    V = K_k w_k + K_r w_r along the self-motion manifold), and sigma in [0, 1]
    the largest share of b that

    1. keeps every joint within the speed limit and its position limits over
       the step (the SQP's box, eqs. 41-42, :func:`~drake_constrained.laws.problem.step_box`):
       max(-v_i, (q_lower_i - theta_i)/T) <= a_i + sigma b_i <=
       min(v_i, (q_upper_i - theta_i)/T);
    2. does not step past the maximum of V along b: the slope of V along b
       is b . grad V(theta) = mu^T P mu >= 0 at theta; at the probe
       theta + sigma_1 T b it is s_1 = b . grad V(probe); if s_1 < 0 the step
       overshoots and sigma is cut to the secant root of the slope,
       sigma_1 s_0 / (s_0 - s_1) (the maximiser of a quadratic V exactly).

    With a finite ``acceleration_bound`` a_max and the ``previous`` command, the
    null-space motion m = sigma b then moves from m_prev, the previous command
    projected on the self-motion directions at theta (S P S^T previous), by at
    most a_max T per joint: m = m_prev + beta (sigma b - m_prev), beta in [0, 1]
    the largest that allows. Both ends lie in the self-motion directions, so m
    does too (the task and the constraint are left alone as before); it keeps
    a torque-limited servo from being asked for a step it cannot follow. So
    that the ascent can brake to rest at the maximum, sigma is then also at most
    sqrt(2 a_max T s* / max_i |b_i|), s* the secant's share of b to the maximum.

    c corrects the step at position level: at theta+ = theta + T (a + sigma b)
    it is the least-norm solution of [A 0; Jv_WE](theta+) c T = r, with r
    what the first-order law intended minus what theta+ gives, for f and for
    p_e. It removes the O(T^2 |theta_dot|^2) drift of fast self-motion off the
    constraint and the path. With :attr:`KinematicLaw.servo`, r also carries the
    servo's velocity error along A and Jv_WE (what the arm would otherwise
    miss): its lag behind the turning command, (1/K_v - dt) (dA/dt)
    theta_dot_d; behind a servo that leaves the Coriolis terms
    (``dynamic-python``) also M^-1 C theta_dot / K_v, and the final speed
    scaling then holds the arm's predicted speed theta_dot_d - M^-1 C
    theta_dot_d / K_v within the bound too. docs/kinematic_stability.md derives
    the law.
    """
    constraint = problem.constraint
    kinematics = problem.kinematics
    T = law.period
    S, z_n, mu = parts.S, parts.z_n, parts.mu
    a = parts.theta_c + S @ parts.z_p
    command = a
    if z_n is not None:
        b = S @ z_n
        slope_0 = float(mu @ z_n)  # = mu^T P mu = b . grad V(theta) >= 0
        lower, upper = step_box(problem.arm, theta, T, law.speed_limit)
        sigma = _share_within(a, b, lower, upper)
        to_maximum = np.inf  # share of b that reaches the maximum along it
        if sigma > 0.0 and slope_0 > 0.0:
            probe = kinematics.at(theta + sigma * T * b)
            ind = evaluate_indices(probe, constraint, kink_branch=law.kink_branch, which=law.which)
            slope_1 = float(b @ (law.K_k * ind.grad_w_k + law.K_r * ind.grad_w_r))
            if slope_1 < slope_0:
                to_maximum = sigma * (slope_0 / (slope_0 - slope_1))
            if slope_1 < 0.0:
                sigma = to_maximum
        rate_limited = previous is not None and np.isfinite(law.acceleration_bound)
        if rate_limited and np.isfinite(to_maximum):
            # Approach the maximum no faster than a_max can brake to rest at it:
            # joint i, T to_maximum |b_i| away, at most sqrt(2 a_max that).
            reach = np.max(np.abs(b))
            sigma = min(sigma, np.sqrt(2.0 * law.acceleration_bound * T * to_maximum / reach))
        motion = sigma * b
        if rate_limited:
            motion = _rate_limited(law, motion, previous, parts)
        command = a + motion
    # The servo's velocity error from the Coriolis terms it does not compensate
    # (zero with the ideal loop and behind the Drake servo, which asks for
    # C(q, v) v): fed forward in the correction, and what the arm's speed will
    # differ from the command by.
    servo_error = (
        np.zeros_like(command)
        if law.servo is None or law.servo_compensates_coriolis
        else bias_acceleration(problem, theta, command, scratch) / law.servo[0]
    )
    command = command + _position_correction(problem, law, parts.cfg, command, servo_error)
    realised = command if law.servo is None else command - servo_error
    peak = np.max(np.maximum(np.abs(command), np.abs(realised)) / law.speed_limit)
    return command / peak if peak > 1.0 else command


def _rate_limited(
    law: KinematicLaw, motion: np.ndarray, previous: np.ndarray, parts: LawParts
) -> np.ndarray:
    """The null-space motion [rad/s] moved from the previous command's null-space
    part by at most ``acceleration_bound`` T per joint, along the segment
    between the two (see :func:`bounded_command`)."""
    before = parts.S @ parts.null_space_part(parts.S.T @ previous)
    change = motion - before
    peak = np.max(np.abs(change)) / (law.acceleration_bound * law.period)
    return before + change / peak if peak > 1.0 else motion


def _position_correction(
    problem: ControlProblem,
    law: KinematicLaw,
    cfg: Configuration,
    command: np.ndarray,
    servo_error: np.ndarray,
) -> np.ndarray:
    """c [rad/s] of :func:`bounded_command` (one Gauss-Newton step)
    from the configuration ``cfg`` at theta."""
    constraint = problem.constraint
    kinematics = problem.kinematics
    T = law.period
    theta = cfg.q
    k = cfg.k
    A = constraint.jacobian(cfg)
    intended_p = cfg.p_WE + T * (cfg.Jv_WE @ command)
    intended_f = constraint.residual(cfg) + T * (A @ command[:k]) if constraint.holonomic else None
    after = kinematics.at(theta + T * command)
    A_after = constraint.jacobian(after)
    M = np.zeros((A.shape[0] + 3, cfg.n))
    M[: A.shape[0], :k] = A_after
    M[A.shape[0] :] = after.Jv_WE
    r = np.zeros(A.shape[0] + 3)
    if intended_f is not None:
        r[: A.shape[0]] = intended_f - constraint.residual(after)
    r[A.shape[0] :] = intended_p - after.p_WE
    if law.servo is not None:
        # The servo's velocity error, averaged over the step (docs/
        # kinematic_stability.md): lag_rotation x the command's change along
        # A and Jv_WE, -(dA/dt) theta_dot_d (A theta_dot_d stays put as the arm
        # moves), and M^-1 C theta_dot / K_v, which it does not compensate.
        # Ask for that much more, so the arm realises what the law intended.
        K_v, dt = law.servo
        lag_rotation = 1.0 / K_v - dt
        bias = T * servo_error
        if intended_f is not None:
            r[: A.shape[0]] += A @ bias[:k] - lag_rotation * ((A_after - A) @ command[:k])
        r[A.shape[0] :] += cfg.Jv_WE @ bias - lag_rotation * ((after.Jv_WE - cfg.Jv_WE) @ command)
    return _linalg.lstsq(M, r / T)


def bias_acceleration(
    problem: ControlProblem,
    theta: np.ndarray,
    theta_dot: np.ndarray,
    scratch: BiasScratch | None = None,
) -> np.ndarray:
    """M^-1 C(theta, theta_dot) theta_dot [rad/s^2] of the arm joints: what the
    Coriolis and centripetal terms, which the servo does not compensate, take
    from the acceleration it asks for (``scratch``: a plant Context to reuse)."""
    arm = problem.arm
    plant = arm.plant
    scratch = BiasScratch() if scratch is None else scratch
    if scratch.context is None:
        scratch.context = plant.CreateDefaultContext()
    context = scratch.context
    plant.SetPositions(context, arm.full_positions(theta))
    v = np.zeros(plant.num_velocities())
    v[arm.v_indices] = theta_dot
    plant.SetVelocities(context, v)
    return np.linalg.solve(plant.CalcMassMatrix(context), plant.CalcBiasTerm(context))[
        arm.v_indices
    ]


def _share_within(a: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """The largest sigma in [0, 1] with lower_i <= a_i + sigma b_i <= upper_i for all i.

    0 when a alone already leaves the box in a joint b moves further out (the
    null-space motion then waits).
    """
    up, down = b > 0.0, b < 0.0
    room = np.concatenate([(upper[up] - a[up]) / b[up], (lower[down] - a[down]) / b[down]])
    return float(np.clip(room.min(), 0.0, 1.0)) if room.size else 1.0
