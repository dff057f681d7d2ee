"""What every controller shares: the problem it solves and its Drake system shell.

A controller is a ``LeafSystem`` with a periodic discrete update every T. At each
update it reads theta(t) and the desired path, computes a joint-velocity command
theta_dot_d, and holds it (zero-order hold) until the next update.

Ports (all vectors):
    inputs  ``theta`` (n) [rad], ``p_d`` (3) [m], ``p_d_dot`` (3) [m/s],
            ``p_d_next`` (3) [m] = p_d(t + T), every position in the base frame W.
    outputs ``theta_dot_d`` (n) [rad/s], the held command;
            ``status`` (3): [step status (:class:`StepStatus`), solver code
            (solver-specific, 0 when the controller has no solver), solve time [s]].

Both outputs are state output ports, so nothing downstream re-runs the controller.
Subclasses implement :meth:`ControllerSystem.compute`.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_constrained.errors import ValidationError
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


class StepResult(NamedTuple):
    """One step's command and how it was obtained.

    Attributes:
        theta_dot: (n,) joint-velocity command [rad/s].
        status: :class:`StepStatus`.
        solver_code: the solver's own status code (0 if no solver).
    """

    theta_dot: np.ndarray
    status: StepStatus = StepStatus.OK
    solver_code: int = 0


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


class IndexScales(NamedTuple):
    """Magnitudes s_k, s_r [m^3] that ``normalize_indices`` divides w_k, w_r by."""

    w_k: float
    w_r: float


def index_scales(problem: ControlProblem, samples: int = 256, seed: int = 0
                 ) -> IndexScales:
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
    best_k = max(w_k(kinematics.at(arm.q_lower + u * (arm.q_upper - arm.q_lower)))
                 for u in rng.random((samples, arm.n)))
    return IndexScales(w_k=best_k, w_r=w_r(kinematics.at(problem.q0), constraint))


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


class ControllerSystem(LeafSystem):
    """Drake shell of a per-step controller; subclasses provide :meth:`compute`."""

    def __init__(self, problem: ControlProblem, period: float, name: str):
        super().__init__()
        self.set_name(name)
        self.problem = problem
        self.period = check_positive("period", period)
        n = problem.arm.n
        self.DeclareVectorInputPort("theta", n)
        self.DeclareVectorInputPort("p_d", 3)
        self.DeclareVectorInputPort("p_d_dot", 3)
        self.DeclareVectorInputPort("p_d_next", 3)
        command = self.DeclareDiscreteState(n)
        status = self.DeclareDiscreteState(3)
        self.DeclareStateOutputPort("theta_dot_d", command)
        self.DeclareStateOutputPort("status", status)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self._command_index = command
        self._status_index = status

    def compute(self, t: float, theta: np.ndarray, p_d: np.ndarray,
                p_d_dot: np.ndarray, p_d_next: np.ndarray) -> StepResult:
        """The command for the step starting at ``t`` [s]; see the module docstring."""
        raise NotImplementedError

    def _update(self, context, discrete_state):
        theta = self.get_input_port(0).Eval(context)
        p_d = self.get_input_port(1).Eval(context)
        p_d_dot = self.get_input_port(2).Eval(context)
        p_d_next = self.get_input_port(3).Eval(context)
        start = time.perf_counter()
        result = self.compute(context.get_time(), theta, p_d, p_d_dot, p_d_next)
        elapsed = time.perf_counter() - start
        command = result.theta_dot
        if not np.all(np.isfinite(command)):
            # Never let NaN reach the state: hold still and say so.
            command = np.zeros_like(command)
            result = result._replace(status=StepStatus.FALLBACK)
        discrete_state.get_mutable_vector(self._command_index).SetFromVector(command)
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(
            [float(result.status), float(result.solver_code), elapsed]
        )
