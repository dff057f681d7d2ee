"""What every controller shares: its Drake system shell (the problem it solves and the
pieces of a step are in :mod:`drake_constrained.laws.problem`).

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
its start time and whatever the Context held before. Behind the dynamic loop's
servo the optimisers also keep the arm velocity they predict
(:meth:`ControllerSystem.predict_servo`) as a discrete state. Python attributes hold only
what each step rebuilds from its inputs (programs built once, scratch arrays,
caches keyed by their exact inputs), so Contexts of one diagram can be advanced
interleaved, cloned mid-run and restarted.

Wall-clock time. The time each :meth:`ControllerSystem.compute` takes is measured
but is not state (:mod:`~drake_constrained.systems.step_times`): each update adds
it to the :class:`~drake_constrained.systems.step_times.StepTimes` of the run in
progress, the one :func:`~drake_constrained.simulation.simulate` lends the
controller for its run (:meth:`ControllerSystem.timed_into`), else the
controller's own (:attr:`ControllerSystem.solve_times`, for a user's Simulator).

Both outputs are state output ports, so nothing downstream re-runs the controller.
Subclasses implement :meth:`ControllerSystem.compute`.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import (
    ControlProblem,
    IndexScales,
    ServoLag,
    StepResult,
    StepStatus,
    check_alpha,
    check_positive,
    index_scales,
    lookahead_time,
    speed_limit,
)
from drake_constrained.laws.servo_torque import GRAVITY_MARGIN, ServoTorque
from drake_constrained.laws.settings import constructor_arguments, settings_for
from drake_constrained.laws.step_problem import StepObjective, StepProblem, StepProblemView
from drake_constrained.maths.path import PaperPath
from drake_constrained.systems.step_times import StepTimes


class ControllerSystem(LeafSystem):
    """Drake shell of a per-step controller; subclasses provide :meth:`compute`.

    Attributes:
        theta_input, p_d_input, p_d_dot_input, p_d_next_input: the input ports.
        theta_dot_d_output, status_output: the output ports.
        solve_times: wall-clock seconds of every :meth:`compute` run outside
            :meth:`timed_into` (a user's Simulator), in call order (a measurement,
            not state: see the module docstring).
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
        self._own_times = StepTimes()
        self._add_time = self._own_times.seconds.append
        self._report = self._own_times.reports.append
        #: gain name -> (optional input port, the constructor's value).
        self._gain_inputs: dict[str, tuple[object, float]] = {}
        #: The dynamic loop's servo the optimisers predict (:meth:`predict_servo`),
        #: or ``None`` (the ideal loop: theta~ = theta + T x).
        self.servo_lag: ServoLag | None = None
        self._servo_state = None
        self._servo_velocity = None  # v(t_n) for the compute() in progress
        self._law_state = None  # declare_law_state()
        #: The desired path over the task (:meth:`preview_path`), or ``None``: the
        #: controller sees p_d, p_d_dot and p_d(t + T) only.
        self.path_preview: PaperPath | None = None
        self.task_duration: float | None = None

    @property
    def solve_times(self) -> list[float]:
        """Wall-clock seconds [s] of the steps timed outside :meth:`timed_into`."""
        return self._own_times.seconds

    @contextlib.contextmanager
    def timed_into(self, times: StepTimes) -> Iterator[StepTimes]:
        """Within the block, every step's time and report goes to ``times`` (one
        run's recorder) instead of the controller's own (:attr:`solve_times`)."""
        previous = self._add_time, self._report
        self._add_time, self._report = times.seconds.append, times.reports.append
        try:
            yield times
        finally:
            self._add_time, self._report = previous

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

    def declare_law_state(self, size: int) -> None:
        """A discrete state of ``size`` the law carries from step to step (zero at
        initialisation): :meth:`compute` gets a copy as ``state`` and returns the
        next one as :attr:`StepResult.state`, which goes back to the Context."""
        self._law_state = self.DeclareDiscreteState(size)

    def predict_servo(self, servo_gain: float, time_step: float) -> None:
        """Predict the dynamic loop's servo (:class:`ServoLag`) of gain K_v =
        ``servo_gain`` [1/s] and plant step dt = ``time_step`` [s]: a setting made
        before the diagram is built. The predicted arm velocity v(t_n) carries from
        step to step as a discrete state of the Context (zero at initialisation:
        the arm starts at rest)."""
        self.servo_lag = ServoLag.of(servo_gain, time_step, self.period)
        if self._servo_state is None:
            self._servo_state = self.DeclareDiscreteState(self.problem.arm.n)

    def preview_path(self, path: PaperPath, duration: float) -> None:
        """Let the controller look ahead along the desired path: ``path`` gives p_d(t)
        and p_d_dot(t) in W [m], [m/s] for any t in [0, ``duration``] [s] (the task).

        A setting made before the diagram is built, like :meth:`predict_servo`: the
        path is a pure function of time, the same for every Context, so reading it
        ahead carries nothing between steps. Controllers that do not look ahead
        ignore it.
        """
        self.path_preview = path
        self.task_duration = check_positive("duration", duration)

    def previewed_target(self, t: float) -> np.ndarray | None:
        """p_d(t + T + tau) [m] from the path's preview (:meth:`preview_path`), where
        an optimiser's look-ahead tube of tau = ``lookahead`` [s] aims at the step
        from t [s]; ``None`` without a preview or a look-ahead (the ideal loop: the
        tube as it always was)."""
        lookahead = getattr(self, "lookahead", 0.0)
        if self.path_preview is None or not lookahead > 0.0:
            return None
        return self.path_preview.evaluate(t + self.period + lookahead)[0]

    def predicted_step(
        self, theta: np.ndarray, previous: np.ndarray | None
    ) -> tuple[np.ndarray, float]:
        """(theta_0 [rad], T' [s]) with theta(t_n + T) = theta_0 + T' u for the command
        u held from t_n: (theta, T) with the ideal loop, (theta + G v_1, T - G)
        behind the predicted servo (:class:`ServoLag`; outside a simulation v(t_n)
        is taken as ``previous``, the servo at rest on it)."""
        lag = self.servo_lag
        if lag is None:
            return theta, self.period
        previous = np.zeros_like(theta) if previous is None else previous
        v0 = previous if self._servo_velocity is None else self._servo_velocity
        return theta + lag.lead * lag.first_velocity(v0, previous), self.period - lag.lead

    def compute(
        self,
        t: float,
        theta: np.ndarray,
        p_d: np.ndarray,
        p_d_dot: np.ndarray,
        p_d_next: np.ndarray,
        previous: np.ndarray | None = None,
    ) -> StepResult:
        """The command for the step starting at ``t`` [s]; see the module docstring.

        ``previous`` is the command held over the last step [rad/s] (zeros at the
        start of a run; ``None`` when called outside a simulation): the warm start
        of the optimising controllers. A law with a state of its own
        (:meth:`declare_law_state`) also gets ``state=`` (a copy from the Context)
        and returns the next one in the result. Nothing else may carry between
        calls.
        """
        raise NotImplementedError

    def _start(self, context, discrete_state):
        # A run starts with no previous command (nor warm start) and status OK.
        discrete_state.get_mutable_vector(self._command).SetZero()
        discrete_state.get_mutable_vector(self._status).SetZero()
        if self._servo_state is not None:
            discrete_state.get_mutable_vector(self._servo_state).SetZero()
        if self._law_state is not None:
            discrete_state.get_mutable_vector(self._law_state).SetZero()

    def _update(self, context, discrete_state):
        # Per-step Python kept to one pybind call per value where Drake offers it
        # (DiscreteValues.get_value / set_value: the numbers are the same); the
        # law gets copies of the Context's vectors, never views into it.
        if self._gain_inputs:
            self._read_gains(context)
        # The held command as the state output port gives it: a copy of the state
        # in one call (cached: the loop read it since the last update).
        previous = self.theta_dot_d_output.Eval(context)
        inputs = (
            self.theta_input.Eval(context),
            self.p_d_input.Eval(context),
            self.p_d_dot_input.Eval(context),
            self.p_d_next_input.Eval(context),
            previous,
        )
        if self._servo_state is not None:
            values = context.get_discrete_state()
            self._servo_velocity = values.get_value(self._servo_state).copy()
        if self._law_state is None:
            start = time.perf_counter()
            result = self.compute(context.get_time(), *inputs)
        else:
            state = context.get_discrete_state().get_value(self._law_state).copy()
            start = time.perf_counter()
            result = self.compute(context.get_time(), *inputs, state=state)
        self._add_time(time.perf_counter() - start)
        if self._law_state is not None and result.state is not None:
            discrete_state.set_value(self._law_state, result.state)
        command = result.theta_dot
        # A finite sum has finite terms; only a sum that is not (NaN, inf, or an
        # overflow of finite terms) needs the check term by term (a few us fewer).
        finite = isinstance(command, np.ndarray) and math.isfinite(sum(command.tolist()))
        if not finite and not np.isfinite(command).all():
            # Never let NaN reach the state: hold still and say so.
            command = np.zeros_like(command)
            result = result._replace(status=StepStatus.FALLBACK)
        if self._servo_state is not None:
            lag = self.servo_lag
            v1 = lag.first_velocity(self._servo_velocity, previous)
            discrete_state.set_value(self._servo_state, lag.end_velocity(v1, command))
            self._servo_velocity = None
        discrete_state.set_value(self._command, command)
        discrete_state.set_value(
            self._status, np.array((float(result.status), float(result.solver_code)))
        )


class BuiltFromSettings:
    """``from_settings`` for a shell whose constructor takes its kind's settings
    (:mod:`drake_constrained.laws.settings`) as keywords."""

    #: The kind whose settings the constructor takes (laws/settings.py SETTINGS).
    settings_kind: str = ""
    #: constructor keyword -> settings field, where the two names differ.
    renamed_settings: dict[str, str] = {}

    @classmethod
    def from_settings(cls, problem: ControlProblem, period: float, settings, **options):
        """Built from a scenario's ``controller:`` section (the kind's settings:
        :func:`~drake_constrained.laws.settings.settings_for`); ``options`` are the
        constructor's other keywords (e.g. ``fast_path``)."""
        arguments = constructor_arguments(
            settings_for(cls.settings_kind, settings), **cls.renamed_settings
        )
        return cls(problem, period, **arguments, **options)


def law_attribute(name: str, doc: str) -> property:
    """A read-only attribute of the shell's law (``self.law.<name>``)."""
    return property(lambda self: getattr(self.law, name), doc=doc)


class OptimiserSystem(StepProblemView, ControllerSystem):
    """The shell of a law that solves the per-step problem of eqs. 33-42 (the SQP,
    the QP, the MPC): its settings as its law's
    :class:`~drake_constrained.laws.step_problem.StepProblem` states them
    (:class:`~drake_constrained.laws.step_problem.StepProblemView`)."""

    @property
    def step_problem(self) -> StepProblem:
        """Eqs. 33-42 as the law states them (:mod:`~drake_constrained.laws.
        step_problem`)."""
        return self.law.step_problem

    def set_gain(self, name: str, value: float) -> None:
        """``alpha`` (the only tunable gain) in [0, 1], from the next step on."""
        if name != "alpha":
            super().set_gain(name, value)
        self.law.set_alpha(check_alpha(value))

    #: Whether the per-step problem has the tube the look-ahead applies to.
    has_tube = True

    def predict_servo(
        self,
        servo_gain: float,
        time_step: float,
        effort_limit_scale: float | None = None,
        gravity_margin: float = GRAVITY_MARGIN,
    ) -> None:
        """Solve each step where the dynamic loop's servo takes the arm
        (:meth:`ControllerSystem.predict_servo`), with the look-ahead tube of
        :func:`~drake_constrained.laws.problem.lookahead_time` when the rate limit
        is finite (and the law has a tube); with ``effort_limit_scale`` (the loop's
        scale on the model's limits) also the servo's request within those limits
        in every step (:mod:`~drake_constrained.laws.servo_torque`, laws that have
        ``limit_torque``), gravity's static load within (1 - ``gravity_margin``) of
        them."""
        super().predict_servo(servo_gain, time_step)
        lookahead = (
            lookahead_time(
                self.problem, self.period, self.delta, self.acceleration_bound, self.servo_lag
            )
            if self.has_tube
            else 0.0
        )
        self.law.behind_servo(self.servo_lag.lead, lookahead)
        if effort_limit_scale is not None and hasattr(self.law, "limit_torque"):
            self.law.limit_torque(
                ServoTorque(
                    self.problem.arm,
                    servo_gain,
                    time_step,
                    effort_limit_scale,
                    gravity_margin=gravity_margin,
                    horizon=lookahead,
                )
            )

    def make_step_problem(
        self,
        *,
        alpha: float = 0.5,
        delta: float = 1e-3,
        velocity_bound: float = 0.5,
        kink_branch: int = 1,
        objective_scale: float = 1000.0,
        normalize_indices: bool = False,
        regularization: float = 1e-4,
        acceleration_bound: float = np.inf,
    ) -> StepProblem:
        """The per-step problem's settings, the one place of their defaults (the
        shells' constructors pass theirs on), checked (field-named
        ValidationErrors) and stated as one
        :class:`~drake_constrained.laws.step_problem.StepProblem` (eqs. 33-42): the
        box (the speed bound [rad/s] capped by the arm's, eq. 42; a finite
        ``acceleration_bound`` [rad/s^2] rate-limits it), the tube (half-width
        ``delta`` [m]; its look-ahead set by :meth:`~ControllerSystem.predict_servo`),
        the objective's weights (alpha, the scale s, rho; the index scales when
        ``normalize_indices``, kept as :attr:`normalize_indices`)."""
        if kink_branch not in (-1, 0, 1):
            raise ValidationError("kink_branch", kink_branch, "-1, 0 or 1")
        check_alpha(alpha)
        if not (np.isfinite(regularization) and regularization >= 0):
            raise ValidationError("regularization", regularization, "a weight >= 0")
        if not (acceleration_bound > 0):  # also NaN
            raise ValidationError(
                "acceleration_bound", acceleration_bound, "a bound > 0 [rad/s^2] (inf: none)"
            )
        problem = self.problem
        #: Whether the objective divides each index by its scale (a different problem).
        self.normalize_indices = bool(normalize_indices)
        return StepProblem.create(
            problem,
            self.period,
            speed_limit(problem.arm, velocity_bound),
            check_positive("delta", delta),
            StepObjective(
                float(alpha),
                index_scales(problem) if self.normalize_indices else IndexScales(1.0, 1.0),
                check_positive("objective_scale", objective_scale),
                float(regularization),
                int(kink_branch),
            ),
            float(acceleration_bound),
        )
