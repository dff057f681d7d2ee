"""Kinematic control in Cartesian space through the constrained Jacobian (eqs. 22-32).

With S = blockdiag(N, I_{n-k}) and z = [u_f; theta_dot_k+1..n],

    e_p  = p_d - p_e,   u_p = K_p e_p + p_d_dot                    (W frame)
    theta_c = [-A^+ k_c f; 0]             drift correction, A theta_c = -k_c f
    mu   = S^T (K_k grad w_k + K_r grad w_r)
    z    = J_rp^+ (u_p - Jv_WE theta_c) + (I - J_rp^+ J_rp) mu
    theta_dot_d = theta_c + S z

so that Jv_WE theta_dot_d = u_p and A theta_dot_d[:k] = -k_c f exactly. The paper
puts mu_k in the null space of J_kp (eq. 30), which in general leaves the
constraint; here both gradients go through S (``docs/formulation.md``). For the
``body`` kind f does not exist and theta_c = 0.

Gains: K_p [1/s] (3 diagonal entries), K_k and K_r [rad/s per m^3/rad].
"""

from __future__ import annotations

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.maths.indices import constrained_jacobian, evaluate_indices
from drake_constrained.systems.controllers.base import (
    ControllerSystem,
    ControlProblem,
    StepResult,
    check_gains,
    task_velocity,
)

#: The paper's K_p = diag(2.5, 3, 3.75) [1/s].
PAPER_KP = (2.5, 3.0, 3.75)

#: The paper's Table 2, experiments 1..4: (K_k, K_r).
TABLE2_GAINS = {1: (0.0, 0.0), 2: (1.0, 0.0), 3: (0.0, 0.3), 4: (5.0, 0.5)}


def table2_gains(experiment: int) -> tuple[float, float]:
    """(K_k, K_r) of the paper's Table 2 experiment 1..4."""
    if experiment not in TABLE2_GAINS:
        raise ValidationError("table2", experiment, "an experiment number 1..4")
    return TABLE2_GAINS[experiment]


def kinematic_command(problem: ControlProblem, theta: np.ndarray, p_d: np.ndarray,
                      p_d_dot: np.ndarray, K_p: np.ndarray, K_k: float = 0.0,
                      K_r: float = 0.0, kink_branch: int = 1) -> np.ndarray:
    """theta_dot_d [rad/s] of eqs. 22-32 (module docstring) at theta [rad] for the
    desired p_d [m], p_d_dot [m/s] (W), gains K_p [1/s], K_k, K_r."""
    constraint = problem.constraint
    cfg = problem.kinematics.at(theta)
    cj = constrained_jacobian(cfg, constraint)
    k = cfg.k
    u_p = task_velocity(K_p, p_d, cfg.p_WE, p_d_dot)
    theta_c = np.zeros(cfg.n)
    if constraint.holonomic:
        f = constraint.residual(cfg)
        theta_c[:k] = -constraint.gain * np.linalg.lstsq(cj.A, f, rcond=None)[0]
    J = cj.J_rp
    J_pinv = np.linalg.pinv(J)
    z = J_pinv @ (u_p - cfg.Jv_WE @ theta_c)
    if K_k or K_r:
        ind = evaluate_indices(cfg, constraint, kink_branch=kink_branch, jacobian=cj)
        mu = cj.S.T @ (K_k * ind.grad_w_k + K_r * ind.grad_w_r)
        z += mu - J_pinv @ (J @ mu)
    return theta_c + cj.S @ z


def fallback_command(problem: ControlProblem, K_p: np.ndarray, theta: np.ndarray,
                     p_d: np.ndarray, p_d_dot: np.ndarray, speed_limit: np.ndarray,
                     lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The solvers' fallback [rad/s]: :func:`kinematic_command` with K_k = K_r = 0
    (tracks p_d with gains K_p, keeps A theta_dot = -k_c f), brought inside a step's
    bounds.

    First scaled by one common factor into |theta_dot_i| <= speed_limit [rad/s]
    (a common factor keeps the direction of the task and A theta_dot = -k_c f
    up to that factor; clipping each joint alone would leave the constraint),
    then clipped to the step's box [lower, upper] [rad/s] (joint limits, see
    :func:`~drake_constrained.systems.controllers.base.step_box`). Zero when the
    command is not finite (a singular configuration).
    """
    command = kinematic_command(problem, theta, p_d, p_d_dot, K_p)
    if not np.all(np.isfinite(command)):
        return np.zeros_like(command)
    peak = np.max(np.abs(command) / speed_limit)
    if peak > 1.0:
        command = command / peak
    return np.minimum(np.maximum(command, lower), upper)


class KinematicController(ControllerSystem):
    """The paper's kinematic controller, one update every ``period`` T [s]."""

    def __init__(self, problem: ControlProblem, period: float, *,
                 K_p=PAPER_KP, K_k: float = 0.0, K_r: float = 0.0,
                 kink_branch: int = 1, name: str = "kinematic_controller"):
        super().__init__(problem, period, name)
        K_p = check_gains(K_p)
        for field, value in (("K_k", K_k), ("K_r", K_r)):
            if not (np.isfinite(value) and value >= 0):
                raise ValidationError(field, value, "a gain >= 0")
        self.K_p = K_p
        self.K_k = float(K_k)
        self.K_r = float(K_r)
        self.kink_branch = kink_branch

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        return StepResult(self.command(theta, p_d, p_d_dot))

    def command(self, theta: np.ndarray, p_d: np.ndarray, p_d_dot: np.ndarray) -> np.ndarray:
        """theta_dot_d [rad/s] at theta [rad] for the desired p_d [m], p_d_dot [m/s] (W)."""
        return kinematic_command(self.problem, theta, p_d, p_d_dot, self.K_p, self.K_k,
                                 self.K_r, self.kink_branch)

    @classmethod
    def from_settings(cls, problem: ControlProblem, period: float, settings
                      ) -> KinematicController:
        """Built from a scenario's :class:`~drake_constrained.scenario.ControllerSettings`."""
        return cls(problem, period, K_p=settings.K_p, K_k=settings.K_k, K_r=settings.K_r,
                   kink_branch=settings.kink_branch)
