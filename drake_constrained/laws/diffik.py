"""The diff IK laws: Drake's differential IK (``DoDifferentialInverseKinematics``).

Drake's differential IK solves, per step (see its documentation),

    max alpha - |P v|^2 / 100  s.t.  J v = alpha V, 0 <= alpha <= 1,
                                     q_lower <= q + T v <= q_upper, |v| <= v_max

(P spans null(J); the joint-centering term is off here), i.e. the least-norm
joint velocity whose task velocity is V scaled down only as far as the limits
force. Both controllers ask for V = u_p = K_p (p_d - p_e) + p_d_dot [m/s, W]:

:class:`DiffIkLaw` (:class:`~drake_constrained.systems.controllers.diffik.DiffIkController`)
    what a Drake user writes first: the plant/frame overload with frame E, the
    desired spatial velocity V_WE = [0; u_p] (Drake's [omega; v] order) and
    ``end_effector_velocity_flag`` = translational rows only, joint position
    limits, velocity limits +-velocity_bound, time step T. It knows nothing of
    the constraint, so the constraint point leaves the plane: the baseline.
:class:`ConstrainedDiffIkLaw` (:class:`~drake_constrained.systems.controllers.diffik.
ConstrainedDiffIkController`)
    the known workaround: the constraint row(s) stacked under the task in the
    lower-level overload (q, v, V, J), with J = [Jv_WE; A | 0] and
    V = [u_p; -k_c f] (f = 0 for the ``body`` kind). Drake scales the whole V by
    one alpha, so when the limits force alpha < 1 the constraint row is scaled
    too, which still holds A v = -alpha k_c f (a slower drift correction).

A step whose status is not ``kSolutionFound`` (``kNoSolutionFound`` = 1, or
``kStuck`` = 2: alpha below 0.01) returns ``StepStatus.FALLBACK`` with that code
and zero joint velocity: holding still is always within every limit and keeps
the constraint (only the drift is not corrected for that step).

Solver options are Drake's own (OSQP through ``get_mutable_solver_options``,
left at Drake's defaults) on purpose: these are the baselines as a Drake user
gets them.

Each law is built once for one problem (Drake's parameters, scratch arrays that
every step overwrites); its ``step`` is a function of the step's inputs.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)

from drake_constrained.laws.problem import (
    ControlProblem,
    StepResult,
    StepStatus,
    task_velocity,
)

_FOUND = DifferentialInverseKinematicsStatus.kSolutionFound

#: Drake's flag order is [omega; v]: only the three translational rows.
TRANSLATION_ONLY = np.array([False, False, False, True, True, True])


def parameters(period: float, q_lower, q_upper, v_max) -> DifferentialInverseKinematicsParameters:
    """Drake's parameters: time step T [s], joint position limits [rad] and
    velocity limits +-v_max [rad/s]."""
    params = DifferentialInverseKinematicsParameters(q_lower.size, v_max.size)
    params.set_time_step(period)
    params.set_joint_position_limits((q_lower, q_upper))
    params.set_joint_velocity_limits((-v_max, v_max))
    return params


class DiffIkLaw:
    """Drake's frame-E differential IK on the end-effector position only: K_p [1/s],
    ``speed_limit`` (n,) [rad/s], period T [s]."""

    def __init__(
        self, problem: ControlProblem, period: float, K_p: np.ndarray, speed_limit: np.ndarray
    ):
        self.problem, self.K_p = problem, K_p
        arm = problem.arm
        plant = arm.plant
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._frame_E = arm.end_effector_frame
        # The overload works on the plant's whole q and v: the arm's limits at the
        # arm's indices, the model's own (or +-inf) for anything else.
        q_lower = plant.GetPositionLowerLimits()
        q_upper = plant.GetPositionUpperLimits()
        v_max = np.full(plant.num_velocities(), np.inf)
        q_lower[arm.q_indices] = arm.q_lower
        q_upper[arm.q_indices] = arm.q_upper
        v_max[arm.v_indices] = speed_limit
        self.params = parameters(period, q_lower, q_upper, v_max)
        self.params.set_end_effector_velocity_flag(TRANSLATION_ONLY)
        self._V_WE = np.zeros(6)

    def step(self, theta, p_d, p_d_dot) -> StepResult:
        """The command [rad/s] at theta [rad] for p_d [m], p_d_dot [m/s] (W)."""
        arm = self.problem.arm
        cfg = self.problem.kinematics.at(theta)
        self._plant.SetPositions(self._plant_context, arm.full_positions(cfg.q))
        self._V_WE[3:] = task_velocity(self.K_p, p_d, cfg.p_WE, p_d_dot)
        result = DoDifferentialInverseKinematics(
            self._plant, self._plant_context, self._V_WE, self._frame_E, self.params
        )
        if result.status != _FOUND or result.joint_velocities is None:
            return StepResult(np.zeros(arm.n), StepStatus.FALLBACK, int(result.status))
        v = np.asarray(result.joint_velocities)
        return StepResult(v[arm.v_indices], StepStatus.OK, int(result.status))


class ConstrainedDiffIkLaw:
    """Drake's differential IK with the constraint rows stacked under the task."""

    def __init__(
        self, problem: ControlProblem, period: float, K_p: np.ndarray, speed_limit: np.ndarray
    ):
        self.problem, self.K_p = problem, K_p
        arm = problem.arm
        n, m = arm.n, problem.constraint.m
        self.params = parameters(period, arm.q_lower, arm.q_upper, speed_limit)
        self._J = np.zeros((3 + m, n))  # [Jv_WE; A | 0]
        self._V = np.zeros(3 + m)  # [u_p; -k_c f]
        self._v_current = np.zeros(n)

    def step(self, theta, p_d, p_d_dot) -> StepResult:
        """The command [rad/s] at theta [rad] for p_d [m], p_d_dot [m/s] (W)."""
        constraint = self.problem.constraint
        cfg = self.problem.kinematics.at(theta)
        k = cfg.k
        self._J[:3] = cfg.Jv_WE
        self._J[3:, :k] = constraint.jacobian(cfg)
        self._V[:3] = task_velocity(self.K_p, p_d, cfg.p_WE, p_d_dot)
        self._V[3:] = -constraint.gain * constraint.residual(cfg)
        result = DoDifferentialInverseKinematics(
            cfg.q, self._v_current, self._V, self._J, self.params
        )
        if result.status != _FOUND or result.joint_velocities is None:
            return StepResult(np.zeros(cfg.n), StepStatus.FALLBACK, int(result.status))
        return StepResult(np.asarray(result.joint_velocities), StepStatus.OK, int(result.status))
