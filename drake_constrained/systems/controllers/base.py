"""What every controller shares: the problem it solves and its Drake system shell.

A controller is a ``LeafSystem`` with a periodic discrete update every T. At each
update it reads theta(t) and the desired path, computes a joint-velocity command
theta_dot_d, and holds it (zero-order hold) until the next update.

Ports (all vectors; held as attributes of the same names, e.g. ``theta_input``):
    inputs  ``theta`` (n) [rad], ``p_d`` (3) [m], ``p_d_dot`` (3) [m/s],
            ``p_d_next`` (3) [m] = p_d(t + T), every position in the base frame W.
    optional inputs, one per tunable gain (``alpha`` of the SQP and the QP, ``K_k``
            and ``K_r`` of the kinematic law), size 1: unconnected, the gain is
            the one the controller was built with (:meth:`ControllerSystem.declare_gain_input`);
    outputs ``theta_dot_d`` (n) [rad/s], the held command;
            ``status`` (2): [step status (:class:`StepStatus`), solver code
            (solver-specific, 0 when the controller has no solver)].

State. Everything that carries from one step to the next is in the Context: the
held command (which is also the warm start of the optimising controllers: the
previous step's solution) and the status. A Drake initialisation event sets both
to zero when a Simulator is initialised, so every run starts the same, whatever
its start time and whatever the Context held before. Python attributes hold only
what each step rebuilds from its inputs (programs built once, scratch arrays,
caches keyed by their exact inputs), so Contexts of one diagram can be advanced
interleaved, cloned mid-run and restarted.

Wall-clock time. The time each :meth:`ControllerSystem.compute` takes is measured
but is not state: in the Context it would make the states of two identical runs
differ (and a cloned Context would carry another run's measurement). Each
update appends it to :attr:`ControllerSystem.solve_times`, a list on the system
that nothing reads back (a side channel for reports, in the order the updates ran:
with one Context per diagram, as :func:`~drake_constrained.simulation.simulate`
runs it, entry i is step i).

Both outputs are state output ports, so nothing downstream re-runs the controller.
Subclasses implement :meth:`ControllerSystem.compute`.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
from pydrake.systems.framework import LeafSystem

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

    @cached_property
    def chain(self) -> ChainData:
        """The arm's constant transforms for the compiled kernels (read once)."""
        return chain_data(self.arm)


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


def task_velocity(K_p: np.ndarray, p_d: np.ndarray, p_e: np.ndarray,
                  p_d_dot: np.ndarray) -> np.ndarray:
    """u_p = K_p (p_d - p_e) + p_d_dot [m/s] in W (eq. 24): the Cartesian velocity
    every controller's tracking asks for (K_p [1/s] per axis, positions [m])."""
    return K_p * (p_d - p_e) + p_d_dot


def step_box(arm: Arm, theta: np.ndarray, period: float, speed_limit: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) [rad/s], eqs. 41-42 as one box on a command held for ``period``
    T [s] from theta [rad]: max(-v, (theta^- - theta)/T) <= theta_dot <=
    min(v, (theta^+ - theta)/T), v = ``speed_limit``. Empty (lower > upper in some
    joint) when theta is outside its limits by more than v T."""
    lower = np.maximum(-speed_limit, (arm.q_lower - theta) / period)
    upper = np.minimum(speed_limit, (arm.q_upper - theta) / period)
    return lower, upper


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
    """Drake shell of a per-step controller; subclasses provide :meth:`compute`.

    Attributes:
        theta_input, p_d_input, p_d_dot_input, p_d_next_input: the input ports.
        theta_dot_d_output, status_output: the output ports.
        solve_times: wall-clock seconds of every :meth:`compute`, in call order
            (a measurement, not state: see the module docstring).
    """

    #: Where a controller holds the ``body`` kind's velocity constraint A x = 0:
    #: ``"theta_n"``, A(theta(t)) at the step's start (the velocity-level laws), or
    #: ``"predicted"``, A(theta(t) + T x) at the configuration the step reaches
    #: (the SQP's eq. 40). The summary reports both and names this one.
    body_constraint_at = "theta_n"

    def __init__(self, problem: ControlProblem, period: float, name: str):
        super().__init__()
        self.set_name(name)
        self.problem = problem
        self.period = check_positive("period", period)
        n = problem.arm.n
        self.theta_input = self.DeclareVectorInputPort("theta", n)
        self.p_d_input = self.DeclareVectorInputPort("p_d", 3)
        self.p_d_dot_input = self.DeclareVectorInputPort("p_d_dot", 3)
        self.p_d_next_input = self.DeclareVectorInputPort("p_d_next", 3)
        self._command = self.DeclareDiscreteState(n)
        self._status = self.DeclareDiscreteState(2)
        self.theta_dot_d_output = self.DeclareStateOutputPort("theta_dot_d", self._command)
        self.status_output = self.DeclareStateOutputPort("status", self._status)
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.solve_times: list[float] = []
        #: gain name -> (optional input port, the constructor's value).
        self._gain_inputs: dict[str, tuple[object, float]] = {}

    def declare_gain_input(self, name: str):
        """An optional input port ``name`` (size 1) that sets the gain of that name
        at every step (e.g. from a MeshCat slider: :mod:`..tuning`).

        Unconnected, the gain is the value the controller was built with, so a run
        without it is the run it always was. Subclasses apply a new value in
        :meth:`set_gain`; returns the port.
        """
        port = self.DeclareVectorInputPort(name, 1)
        self._gain_inputs[name] = (port, float(getattr(self, name)))
        return port

    @property
    def gain_names(self) -> tuple[str, ...]:
        """The gains that have an input port (:meth:`declare_gain_input`)."""
        return tuple(self._gain_inputs)

    def set_gain(self, name: str, value: float) -> None:
        """Apply gain ``name`` = ``value`` from the next :meth:`compute` on."""
        raise NotImplementedError(f"{type(self).__name__} has no tunable gain {name!r}")

    def _read_gains(self, context) -> None:
        # The step's gains come from this Context's inputs (or the built value), so
        # Contexts advanced interleaved each run with their own.
        for name, (port, built) in self._gain_inputs.items():
            value = float(port.Eval(context)[0]) if port.HasValue(context) else built
            if value != getattr(self, name):
                self.set_gain(name, value)

    def compute(self, t: float, theta: np.ndarray, p_d: np.ndarray,
                p_d_dot: np.ndarray, p_d_next: np.ndarray,
                previous: np.ndarray | None = None) -> StepResult:
        """The command for the step starting at ``t`` [s]; see the module docstring.

        ``previous`` is the command held over the last step [rad/s] (zeros at the
        start of a run; ``None`` when called outside a simulation): the warm start
        of the optimising controllers. Nothing else may carry between calls.
        """
        raise NotImplementedError

    def _start(self, context, discrete_state):
        # A run starts with no previous command (nor warm start) and status OK.
        discrete_state.get_mutable_vector(self._command).SetZero()
        discrete_state.get_mutable_vector(self._status).SetZero()

    def _update(self, context, discrete_state):
        if self._gain_inputs:
            self._read_gains(context)
        inputs = (self.theta_input.Eval(context), self.p_d_input.Eval(context),
                  self.p_d_dot_input.Eval(context), self.p_d_next_input.Eval(context),
                  context.get_discrete_state(self._command).value().copy())
        start = time.perf_counter()
        result = self.compute(context.get_time(), *inputs)
        self.solve_times.append(time.perf_counter() - start)
        command = result.theta_dot
        if not np.all(np.isfinite(command)):
            # Never let NaN reach the state: hold still and say so.
            command = np.zeros_like(command)
            result = result._replace(status=StepStatus.FALLBACK)
        discrete_state.get_mutable_vector(self._command).SetFromVector(command)
        discrete_state.get_mutable_vector(self._status).SetFromVector(
            [float(result.status), float(result.solver_code)])
