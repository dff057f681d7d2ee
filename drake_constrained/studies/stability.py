"""Why the kinematic controller goes unstable as K_r grows, as a number.

The null-space term of :mod:`.controllers.kinematic` is gradient ascent on w_r
along the self-motion manifold: theta_dot = ... + K_r g(theta), with
g = S (I - J_rp^+ J_rp) S^T grad w_r. Near a maximum of w_r, the sampled loop
theta_{n+1} = theta_n + T theta_dot_n linearises to I + T K_r G (G = dg/dtheta),
and G's most negative eigenvalue lambda sets the step where the ascent starts to
overshoot and oscillate with growing amplitude:

    1 + T K_r lambda < -1   <=>   K_r > K_r* = 2 / (T |lambda|).

The tracking part (-K_p in the task directions) decouples from it. A slower
internal loop (the ``dynamic`` one, a servo lag of 1/K_v) adds phase and lowers
the boundary further; see ``docs/kinematic_stability.md`` for the figures.
"""

from __future__ import annotations

import numpy as np

from drake_constrained.maths.indices import constrained_jacobian, evaluate_indices
from drake_constrained.systems.controllers.base import ControlProblem


def null_space_gradient(problem: ControlProblem, theta: np.ndarray) -> np.ndarray:
    """g(theta) [rad/s per unit K_r]: the self-motion the K_r term commands."""
    cfg = problem.kinematics.at(theta)
    cj = constrained_jacobian(cfg, problem.constraint)
    grad = evaluate_indices(cfg, problem.constraint, jacobian=cj).grad_w_r
    mu = cj.S.T @ grad
    J = cj.J_rp
    return cj.S @ (mu - np.linalg.pinv(J) @ (J @ mu))


def null_space_gain_limit(problem: ControlProblem, theta: np.ndarray, period: float,
                          step: float = 1e-6) -> float:
    """K_r* = 2 / (T |lambda_min(dg/dtheta)|) at ``theta`` (near a maximum of w_r).

    dg/dtheta by central differences of the analytic gradient (step [rad]).
    """
    n = theta.size
    G = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = step
        G[:, i] = (null_space_gradient(problem, theta + e)
                   - null_space_gradient(problem, theta - e)) / (2 * step)
    lam = np.linalg.eigvals(G).real.min()
    return float("inf") if lam >= 0 else 2.0 / (period * abs(lam))
