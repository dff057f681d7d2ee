"""Why the kinematic controller goes unstable as K_r grows, as a number.

The null-space term of :mod:`.controllers.kinematic` is gradient ascent on w_r
along the self-motion manifold: theta_dot = ... + K_r g(theta), with
g = S (I - J_rp^+ J_rp) S^T grad w_r. Near a maximum of w_r, the sampled loop
theta_{n+1} = theta_n + T theta_dot_n linearises to I + T K_r G (G = dg/dtheta),
and G's most negative eigenvalue lambda sets the step where the ascent starts to
overshoot and oscillate with growing amplitude:

    1 + T K_r lambda < -1   <=>   K_r > K_r* = 2 / (T |lambda|).

The tracking part (-K_p in the task directions) decouples from it.

The dynamic internal loop's lower boundary (between 1500 and 1750, against ~7000
for the ideal loop) is not its servo's lag: it is torque saturation (Baxter's
50 N m on s1, 84 % of it gravity at theta(0)); with the limits lifted the dynamic
loop holds to between 7250 and 7500. A linear model of the lag
(:func:`servo_lag_map`, :func:`lagged_gain_limit`) raises the boundary rather
than lowering it. ``docs/kinematic_stability.md`` has the figures.
"""

from __future__ import annotations

import numpy as np

from drake_constrained.laws.problem import ControlProblem
from drake_constrained.maths.indices import constrained_jacobian, evaluate_indices


def null_space_gradient(problem: ControlProblem, theta: np.ndarray) -> np.ndarray:
    """g(theta) [rad/s per unit K_r]: the self-motion the K_r term commands."""
    cfg = problem.kinematics.at(theta)
    cj = constrained_jacobian(cfg, problem.constraint)
    grad = evaluate_indices(cfg, problem.constraint, jacobian=cj).grad_w_r
    mu = cj.S.T @ grad
    J = cj.J_rp
    return cj.S @ (mu - np.linalg.pinv(J) @ (J @ mu))


def null_space_gain_limit(
    problem: ControlProblem, theta: np.ndarray, period: float, step: float = 1e-6
) -> float:
    """K_r* = 2 / (T |lambda_min(dg/dtheta)|) at ``theta`` (near a maximum of w_r).

    dg/dtheta by central differences of the analytic gradient (step [rad]).
    """
    lam = null_space_eigenvalue(problem, theta, step)
    return float("inf") if lam >= 0 else 2.0 / (period * abs(lam))


def servo_lag_map(g: float, period: float, servo_gain: float, time_step: float) -> np.ndarray:
    """One control period of a self-motion mode theta_dot_d = g x behind the servo.

    The mode's state [x [rad], v [rad/s]]; the command u = g x is held over the
    period while the servo's velocity loop (gain K_v, plant step dt, semi-implicit
    Euler like the discrete plant: v_j+1 = v_j + dt K_v (u - v_j),
    x_j+1 = x_j + dt v_j+1) follows it. With r = 1 - K_v dt and s = T / dt steps:
    v+ = u + (v - u) r^s and x+ = x + s dt u + (v - u) dt r (1 - r^s) / (1 - r).
    The ideal loop is the limit K_v -> oo: x+ = (1 + T g) x.
    """
    steps = int(round(period / time_step))
    r = 1.0 - servo_gain * time_step
    a = r**steps
    h = time_step * r * (1.0 - a) / (1.0 - r)
    T = steps * time_step
    return np.array([[1.0 + (T - h) * g, h], [(1.0 - a) * g, a]])


def lagged_gain_limit(lam: float, period: float, servo_gain: float, time_step: float) -> float:
    """The smallest K_r >= 0 at which :func:`servo_lag_map` of g = K_r lam is unstable.

    lam [rad/s per unit K_r, < 0] is the mode's eigenvalue of dg/dtheta (as in
    :func:`null_space_gain_limit`). Found by a scan of the spectral radius on a
    log grid of K_r and bisection of the first crossing of 1.
    """
    if lam >= 0:
        return float("inf")

    def unstable(K_r: float) -> bool:
        M = servo_lag_map(K_r * lam, period, servo_gain, time_step)
        return bool(np.abs(np.linalg.eigvals(M)).max() > 1.0)

    ideal = 2.0 / (period * abs(lam))
    grid = ideal * np.logspace(-3, 3, 601)
    crossing = next((i for i, K in enumerate(grid) if unstable(K)), None)
    if crossing is None:
        return float("inf")
    lo, hi = (grid[crossing - 1] if crossing else 0.0), grid[crossing]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
    return float(hi)


def null_space_eigenvalue(problem: ControlProblem, theta: np.ndarray, step: float = 1e-6) -> float:
    """lambda_min of dg/dtheta at ``theta`` [rad/s per unit K_r] (central differences)."""
    n = theta.size
    G = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = step
        G[:, i] = (
            null_space_gradient(problem, theta + e) - null_space_gradient(problem, theta - e)
        ) / (2 * step)
    return float(np.linalg.eigvals(G).real.min())
