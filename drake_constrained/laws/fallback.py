"""The optimisers' fallbacks: what a step returns when its program has no solution.

:func:`fallback_command` is the kinematic law with K_k = K_r = 0 brought inside the
step's box (the SQP's, the QP's and the MPC's fallback). Behind a rate-limited
servo (:meth:`~drake_constrained.systems.controllers.base.ControllerSystem.
predict_servo`) the arm's momentum can carry p_e out of the tube faster than the
rate limit lets it turn (case II's corners, where p_d_dot jumps by ~0.013 m/s);
clipping the kinematic command joint by joint into the rate-limited box then
leaves the constraint (case II: |f| ~ 2e-4 m), so :func:`tracking_fallback` keeps
what can be kept: the constraint row and the box, with the tube replaced by the
closest approach to p_d(t+T). Units: rad, rad/s, m (base frame W).
"""

from __future__ import annotations

import daqp
import numpy as np

from drake_constrained.laws.kinematic import kinematic_command
from drake_constrained.laws.problem import ControlProblem

#: Weight of |x - previous|^2 against the squared tracking error [m^2 per
#: (rad/s)^2]: small, it only makes the least-squares problem strictly convex
#: (Jv_WE has rank 3 in 7 joints).
REGULARIZATION = 1e-10


def fallback_command(
    problem: ControlProblem,
    K_p: np.ndarray,
    theta: np.ndarray,
    p_d: np.ndarray,
    p_d_dot: np.ndarray,
    speed_limit: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> np.ndarray:
    """The solvers' fallback [rad/s]: :func:`kinematic_command` with K_k = K_r = 0
    (tracks p_d with gains K_p, keeps A theta_dot = -k_c f), brought inside a step's
    bounds.

    First scaled by one common factor into |theta_dot_i| <= speed_limit [rad/s]
    (a common factor keeps the direction of the task and A theta_dot = -k_c f
    up to that factor; clipping each joint alone would leave the constraint),
    then clipped to the step's box [lower, upper] [rad/s] (joint limits, see
    :func:`~drake_constrained.laws.problem.step_box`). Zero when the
    command is not finite (a singular configuration).
    """
    command = kinematic_command(problem, theta, p_d, p_d_dot, K_p)
    if not np.all(np.isfinite(command)):
        return np.zeros_like(command)
    peak = np.max(np.abs(command) / speed_limit)
    if peak > 1.0:
        command = command / peak
    return np.minimum(np.maximum(command, lower), upper)


def tracking_fallback(
    problem: ControlProblem,
    theta_0: np.ndarray,
    period: float,
    p_d_next: np.ndarray,
    previous: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    torque_rows=None,
) -> np.ndarray | None:
    """x [rad/s] minimising |p_e(theta_0) + T' Jv_WE x - p_d(t+T)|^2 (+ a tiny
    |x - previous|^2) subject to the constraint to first order, A x_1..k = -f / T'
    (A x_1..k = 0 for ``body``), and lower <= x <= upper (the rate-limited box),
    at theta_0 [rad] with T' = ``period`` [s] (:meth:`~drake_constrained.systems.
    controllers.base.ControllerSystem.predicted_step`), and within ``torque_rows``
    (:class:`~drake_constrained.laws.servo_torque.TorqueRows`: the servo's request
    within its limits) if given; ``None`` when even that is empty (then the usual
    fallback)."""
    constraint = problem.constraint
    cfg = problem.kinematics.at(theta_0)
    n, k = cfg.n, cfg.k
    J = cfg.Jv_WE
    error = p_d_next - cfg.p_WE
    T = period
    H = 2.0 * (T * T * (J.T @ J) + REGULARIZATION * np.eye(n))
    g = -2.0 * (T * (J.T @ error) + REGULARIZATION * previous)
    A = constraint.jacobian(cfg)
    m = A.shape[0]
    rows = np.zeros((m, n))
    rows[:, :k] = A
    b = -constraint.residual(cfg) / T if constraint.holonomic else np.zeros(m)
    upper_all = np.concatenate([upper, b])
    lower_all = np.concatenate([lower, b])
    sense = np.array([0] * n + [5] * m, dtype=np.int32)
    if torque_rows is not None:
        rows = np.vstack([rows, torque_rows.matrix])
        upper_all = np.concatenate([upper_all, torque_rows.upper])
        lower_all = np.concatenate([lower_all, torque_rows.lower])
        sense = np.concatenate([sense, np.zeros(torque_rows.matrix.shape[0], dtype=np.int32)])
    x, _, code, _ = daqp.solve(H, g, rows, upper_all, lower_all, sense, primal_tol=1e-10)
    if code <= 0 or not np.all(np.isfinite(x)):
        return None
    return np.minimum(np.maximum(x, lower), upper)
