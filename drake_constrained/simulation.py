"""The closed loop as a Drake ``Diagram``, and one simulation of a scenario.

    trajectory --p_d, p_d_dot, p_d_next--> controller --theta_dot_d--> internal loop
        ^                                      ^                             |
        |                                      +----------- theta -----------+
    theta, p_d, theta_dot_d, status: loggers every T; monitor(theta) -> [p_e, w_k, w_r, f]

:func:`build_diagram` wires it; :func:`simulate` runs it and returns a
:class:`SimulationResult` with the logs and the summary figures. No file I/O here
(see :mod:`.results` for writing).

Logging convention: samples are at t_n = n T, n = 0..N. theta, p_d, p_e, w_k, w_r
and f are the values at t_n; ``theta_dot_d[n]`` and ``status[n]`` (n < N) are the
command computed at t_n and applied over [t_n, t_n+1].
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import NamedTuple

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from drake_constrained.laws.problem import StepStatus, speed_limit
from drake_constrained.maths.path import PaperPath, PathShape
from drake_constrained.maths.robot import Arm, load_arm
from drake_constrained.run_summary import (
    AccelerationBound,
    BodyResiduals,
    FailedStep,
    RunSummary,
    Stop,
    TorqueSaturation,
)
from drake_constrained.scenario_data import Scenario, from_dict, to_dict
from drake_constrained.systems.controllers import (
    ControllerSystem,
    ControlProblem,
    controller_class,
    make_controller,
)
from drake_constrained.systems.controllers.kinematic import KinematicController
from drake_constrained.systems.controllers.qp import QpController
from drake_constrained.systems.controllers.sqp import SqpController
from drake_constrained.systems.divergence import (
    DivergenceStop,
    DivergenceWatch,
    advance_screened,
)
from drake_constrained.systems.internal_loop import (
    DrakeServo,
    Saturation,
    VelocityServo,
    add_dynamic_loop,
    add_ideal_loop,
    add_python_dynamic_loop,
    servo_acceleration_bound,
)
from drake_constrained.systems.monitor import Monitor
from drake_constrained.systems.step_times import StepTimes
from drake_constrained.systems.trajectory import TrajectorySource, add_trajectory


class Wiring(NamedTuple):
    """What :func:`build_diagram` put in the builder, for extras to connect to."""

    builder: DiagramBuilder
    scenario: Scenario
    problem: ControlProblem
    theta: object  # output port, joint angles [rad]
    trajectory: TrajectorySource
    controller: LeafSystem  # a ControllerSystem, or a user's LeafSystem with its ports
    internal_loop_arm: Arm | None
    servo: DrakeServo | VelocityServo | None = None  # the dynamic loop's (saturation)


#: An extra is called with the wiring before the diagram is built (e.g. MeshCat).
Extra = Callable[[Wiring], None]


@dataclass
class SimulationDiagram:
    diagram: Diagram
    wiring: Wiring
    loggers: dict[str, object]
    #: The run's metrics from its logs (:meth:`Monitor.fill`).
    monitor: Monitor
    #: The run's divergence stop when the diagram watches it (``watch_divergence``).
    stop: DivergenceStop | None = None
    #: No watch in the diagram: the logs are screened (systems/divergence.py
    #: advance_screened), and a run that could fail is run again with the watch.
    screened: bool = False


def make_path(scenario: Scenario, problem: ControlProblem) -> PaperPath:
    s = scenario.trajectory
    p0 = problem.kinematics.at(problem.q0).p_WE
    return PaperPath(p0=tuple(p0), shape=PathShape(s.shape), amplitude=s.amplitude, period=s.period)


#: Builds the controller from the diagram's problem and period, in place of the one
#: the scenario names (e.g. :class:`~drake_constrained.systems.replay.TrajectoryReplay`).
ControllerFactory = Callable[[ControlProblem, float], LeafSystem]


def build_diagram(
    scenario: Scenario,
    *,
    arm: Arm | None = None,
    extras: Sequence[Extra] = (),
    controller_factory: ControllerFactory | None = None,
    watch_divergence: bool = False,
    screen: bool = False,
) -> SimulationDiagram:
    """Wire the closed loop of ``scenario``; ``arm`` reuses an already loaded model,
    ``controller_factory`` replaces the scenario's controller; ``watch_divergence``
    adds the scenario's ``stop`` checks (when any is on) as a
    :class:`~drake_constrained.systems.divergence.DivergenceWatch` (the diagram's
    Simulator then stops at the sample that fails them: :func:`simulate`); with
    ``screen`` not where the monitor screens the logs instead
    (:attr:`SimulationDiagram.screened`)."""
    arm = arm if arm is not None else load_arm(scenario.robot)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    T = scenario.period
    builder = DiagramBuilder()
    path = add_trajectory(builder, make_path(scenario, problem), T)
    source = path.source
    loop_settings = scenario.internal_loop
    controller_settings = scenario.controller
    dynamic = loop_settings.kind != "ideal"
    # The Drake servo compensates the Coriolis and centripetal terms, the Python one
    # does not (systems/internal_loop.py).
    drake_servo = loop_settings.kind == "dynamic"
    # The per-step optimisers' rate limit and lag prediction are derived for Drake's
    # servo. Behind the Python servo (kept for comparison) they made things worse
    # (its uncompensated Coriolis terms: case I, alpha 0.5, 10 s, sqp-daqp: 13.7 mm
    # per axis, plane 7.3e-4 m, against 1.49 mm, 1.1e-5 m without), so there the
    # optimisers run as they always did.
    optimiser_behind_python_servo = (
        dynamic and not drake_servo and controller_settings.kind in ("sqp", "qp")
    )
    if (
        dynamic
        and controller_settings.acceleration_bound is None
        and not optimiser_behind_python_servo
    ):
        # What the servo's effort limits allow after gravity (and, for the Drake
        # servo, the Coriolis terms at the speed bound) (the ideal loop: no bound;
        # none either where gravity alone takes a whole limit: nothing can help then).
        speeds = speed_limit(arm, controller_settings.velocity_bound) if drake_servo else None
        bound = servo_acceleration_bound(
            arm,
            problem.q0,
            servo_gain=loop_settings.servo_gain,
            time_step=loop_settings.time_step,
            period=T,
            effort_limit_scale=loop_settings.effort_limit_scale,
            coriolis_speeds=speeds,
        )
        controller_settings = replace(
            controller_settings, acceleration_bound=bound if bound > 0 else np.inf
        )
    controller = builder.AddSystem(
        make_controller(problem, T, controller_settings)
        if controller_factory is None
        else controller_factory(problem, T)
    )
    if isinstance(controller, ControllerSystem):
        controller.preview_path(source.path, scenario.duration)
    if (
        dynamic
        and controller_settings.servo_feedforward
        and isinstance(controller, KinematicController)
    ):
        controller.feed_forward_servo(
            loop_settings.servo_gain, loop_settings.time_step, compensates_coriolis=drake_servo
        )
    elif (
        drake_servo
        and controller_settings.servo_feedforward
        and isinstance(controller, SqpController | QpController)
    ):
        # The per-step optimisers hold the tube and the constraint where the
        # servo's lag takes the arm (ControllerSystem.predict_servo).
        controller.predict_servo(
            loop_settings.servo_gain,
            loop_settings.time_step,
            effort_limit_scale=loop_settings.effort_limit_scale,
            gravity_margin=loop_settings.gravity_margin,
        )
    if (
        dynamic
        and getattr(controller, "reconfigure", "off") != "off"
        and np.isfinite(controller.acceleration_bound)
    ):
        # controller.reconfigure: a family is headed for only where the effort
        # limits allow the rate limit (derived at theta(0)) all the way.
        controller.limit_efforts(
            partial(
                servo_acceleration_bound,
                arm,
                servo_gain=loop_settings.servo_gain,
                time_step=loop_settings.time_step,
                period=T,
                effort_limit_scale=loop_settings.effort_limit_scale,
                coriolis_speeds=speed_limit(arm, controller_settings.velocity_bound)
                if drake_servo
                else None,
            )
        )
    if loop_settings.kind == "ideal":
        loop = add_ideal_loop(builder, arm.n, problem.q0)
    else:
        add = add_dynamic_loop if drake_servo else add_python_dynamic_loop
        loop = add(
            builder,
            scenario.robot,
            problem.q0,
            time_step=loop_settings.time_step,
            servo_gain=loop_settings.servo_gain,
            effort_limit_scale=loop_settings.effort_limit_scale,
        )
    for name in ("p_d", "p_d_dot", "p_d_next"):  # one Python call a step for the three
        builder.Connect(getattr(path, name), controller.GetInputPort(name))
    builder.Connect(loop.theta, controller.GetInputPort("theta"))
    builder.Connect(controller.GetOutputPort("theta_dot_d"), loop.theta_dot_d)
    # The monitor shares the controller's kinematics for the kinds it evaluates with
    # Drake's (body, rcm: the controllers that read the kinematics at theta itself
    # then get theta(t_n) from the cache); plane and point it evaluates compiled.
    monitor = builder.AddSystem(Monitor(problem))
    builder.Connect(loop.theta, monitor.theta_input)
    loggers = {
        "theta": LogVectorOutput(loop.theta, builder, T),
        "p_d": LogVectorOutput(path.p_d, builder, T),
        "theta_dot_d": LogVectorOutput(controller.GetOutputPort("theta_dot_d"), builder, T),
        "status": LogVectorOutput(controller.GetOutputPort("status"), builder, T),
    }
    for name, logger in loggers.items():
        logger.set_name(f"log_{name}")
    stop = None
    screened = False
    if watch_divergence:
        stop = DivergenceStop(
            scenario.stop, T, monitor, source, holonomic=problem.constraint.holonomic
        )
        screened = screen and stop.active and monitor.compiled
        if stop.active and not screened:
            watch = builder.AddSystem(DivergenceWatch(stop, monitor))
            builder.Connect(loop.theta, watch.theta_input)
            builder.Connect(path.p_d, watch.p_d_input)
    wiring = Wiring(
        builder, scenario, problem, loop.theta, source, controller, loop.arm, loop.servo
    )
    for extra in extras:
        extra(wiring)
    diagram = builder.Build()
    diagram.set_name(f"closed_loop_{scenario.controller.kind}")
    return SimulationDiagram(diagram, wiring, loggers, monitor, stop, screened)


@dataclass
class SimulationResult:
    """Logs of one run (see the module docstring for the time convention) and summary.

    Arrays: ``t`` (N+1,) [s]; ``theta`` (N+1, n) [rad]; ``p_d``, ``p_e`` (N+1, 3)
    [m, W]; ``w_k``, ``w_r`` (N+1,) [m^3]; ``f`` (N+1, m) [m];
    ``theta_dot_d`` (N, n) [rad/s]; ``status`` (N, 3) [status, solver code,
    solve time s]; ``velocity_residual`` (N, m): A(theta_n) theta_dot_d[n][:k] [m/s];
    for the ``body`` kind also ``velocity_residual_predicted`` (N, m):
    A(theta_n + T theta_dot_d[n]) theta_dot_d[n][:k] [m/s], at the configuration the
    step is predicted to reach (what the SQP holds, eq. 40), else ``None``.
    ``saturation``: the dynamic loop's servo counters (``None`` for the ideal loop).
    """

    scenario: Scenario
    t: np.ndarray
    theta: np.ndarray
    p_d: np.ndarray
    p_e: np.ndarray
    w_k: np.ndarray
    w_r: np.ndarray
    f: np.ndarray
    theta_dot_d: np.ndarray
    status: np.ndarray
    velocity_residual: np.ndarray
    wall_time_s: float
    saturation: Saturation | None = None
    summary: RunSummary | None = None
    velocity_residual_predicted: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        names = "t theta p_d p_e w_k w_r f theta_dot_d status velocity_residual".split()
        names.append("velocity_residual_predicted")
        return {name: getattr(self, name) for name in names if getattr(self, name) is not None}


def simulate(
    *,
    scenario: Scenario,
    arm: Arm | None = None,
    extras: Sequence[Extra] = (),
    progress: Callable[[float], None] | None = None,
    controller_factory: ControllerFactory | None = None,
    realtime_rate: float = 0.0,
) -> SimulationResult:
    """Run ``scenario`` to its duration and return the logs and the summary.

    ``progress`` is called with the fraction done (0..1) about 20 times per run;
    ``controller_factory`` as for :func:`build_diagram`; ``realtime_rate`` > 0
    paces the run at that multiple of real time (live tuning), 0 runs it as fast
    as it goes.
    """
    start = time.perf_counter()
    from_dict(to_dict(scenario))  # a scenario built in Python gets the file's data checks
    # Without extras, progress or pacing the stop's checks screen the logs (the
    # same runs, less Python a step); a run that could fail runs again, watched.
    screen = not extras and progress is None and realtime_rate <= 0 and not controller_factory
    run = _advance(scenario, arm, extras, progress, controller_factory, realtime_rate, screen)
    if run is None:
        run = _advance(scenario, arm, extras, progress, controller_factory, realtime_rate, False)
    built, simulator, N, times, series = run
    stop, controller = built.stop, built.wiring.controller
    context = simulator.get_context()
    logs = {name: logger.FindLog(context) for name, logger in built.loggers.items()}
    servo = built.wiring.servo
    saturation = servo.saturation_in(context) if servo is not None else None
    if series is None:  # the metrics once, from the logs (the monitor only observes)
        m = built.monitor.m
        series = np.empty((N + 1, 5 + m)), np.empty((N, m))
        theta, theta_dot_d = (logs[name].data().T[: N + 1] for name in ("theta", "theta_dot_d"))
        built.monitor.fill(theta, theta_dot_d[1:], 0, 0, *series)
    wall = time.perf_counter() - start
    result = _collect(
        scenario,
        built.wiring.problem,
        built.monitor,
        logs,
        series,
        N,
        wall,
        times.last(N) if isinstance(controller, ControllerSystem) else solve_times(controller, N),
        saturation,
    )
    # None unless the monitor stopped the run (systems/divergence.py).
    summary = replace(result.summary, stop=Stop(stop.stopped_at_s, stop.reason))
    if isinstance(controller, KinematicController | SqpController | QpController):
        # The bound the law ran with: the scenario's, or the one derived from the
        # servo's effort limits when the scenario leaves it unset (null) [rad/s^2].
        bound = controller.acceleration_bound
        summary = replace(
            summary, acceleration_bound=AccelerationBound(bound if np.isfinite(bound) else None)
        )
        if getattr(controller, "reconfigure", "off") != "off":
            # The searches and decisions of controller.reconfigure (docs/reconfigure.md).
            summary = summary.updated({"reconfigure": times.reports})
    result.summary = summary
    return result


def _advance(scenario, arm, extras, progress, controller_factory, realtime_rate, screen):
    """The run of :func:`simulate` to its end or its stop: (the diagram, its
    Simulator, the control steps done, their times, the metrics and velocity
    residuals where the screen computed them, else ``None``); ``None`` where the screened
    logs (``screen``: :func:`~drake_constrained.systems.divergence.advance_screened`)
    say a sample could fail the stop's checks."""
    built = build_diagram(
        scenario,
        arm=arm,
        extras=extras,
        controller_factory=controller_factory,
        watch_divergence=True,
        screen=screen,
    )
    simulator = Simulator(built.diagram)
    # The command is constant over each period: explicit Euler at T is exact for the
    # ideal loop, and the dynamic loop has only discrete state.
    ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
    if realtime_rate > 0:
        simulator.set_target_realtime_rate(realtime_rate)
    # The stop's checks run in the diagram, at the control samples only
    # (systems/divergence.py), or on the logs (screened).
    stop = built.stop
    N = scenario.steps
    t_f = N * scenario.period
    # This run's step times and reports, on no system: the controller only adds to them.
    times = StepTimes()
    controller = built.wiring.controller
    timing = (
        controller.timed_into(times)
        if isinstance(controller, ControllerSystem)
        else contextlib.nullcontext()
    )
    with timing:
        simulator.Initialize()
        if built.screened:
            series = advance_screened(
                simulator, N, scenario.period, built.loggers, built.monitor, stop
            )
            return None if series is None else (built, simulator, N, times, series)
        try:
            if progress is None:
                simulator.AdvanceTo(t_f)
            else:
                chunks = 20
                for i in range(1, chunks + 1):
                    simulator.AdvanceTo(t_f * i / chunks)
                    progress(i / chunks)
        except RuntimeError:
            if stop.stopped_at_s is None:
                raise
            N = stop.steps()  # the logs end at the sample that failed
    return built, simulator, N, times, None


def solve_times(controller, steps: int) -> np.ndarray:
    """The wall-clock time [s] of each of the last ``steps`` control steps of a
    diagram run outside :func:`simulate` (a Simulator of one's own: the
    controller's own recorder, ``controller.solve_times``; :func:`simulate` times
    each run into a :class:`~drake_constrained.systems.step_times.StepTimes` of its
    own). NaN for a user's ``LeafSystem`` that does not keep ``solve_times``.
    """
    times = np.asarray(getattr(controller, "solve_times", ()), dtype=float)
    if times.size < steps:
        return np.full(steps, np.nan)
    return times[times.size - steps :]


def _collect(
    scenario: Scenario,
    problem: ControlProblem,
    monitor: Monitor,
    logs,
    series: tuple[np.ndarray, np.ndarray],
    N: int,
    wall: float,
    step_times: np.ndarray,
    saturation: Saturation | None = None,
) -> SimulationResult:
    t = logs["theta"].sample_times()[: N + 1]
    theta = logs["theta"].data().T[: N + 1]
    # The controller's held state logged at t_n+1 is the command computed at t_n.
    theta_dot_d = logs["theta_dot_d"].data().T[1 : N + 1]
    # [status, solver code] from the Context; the solve time from the side channel.
    status = np.column_stack([logs["status"].data().T[1 : N + 1, :2], step_times])
    # A(theta_n) theta_dot_d[n][:k], and for the body kind also at the predicted theta.
    metrics, velocity_residual = series
    predicted = monitor.predicted_residuals(theta, theta_dot_d, scenario.period)
    result = SimulationResult(
        scenario=scenario,
        t=t,
        theta=theta,
        p_d=logs["p_d"].data().T[: N + 1],
        p_e=metrics[:, :3],
        w_k=metrics[:, 3],
        w_r=metrics[:, 4],
        f=metrics[:, 5:],
        theta_dot_d=theta_dot_d,
        status=status,
        velocity_residual=velocity_residual,
        wall_time_s=wall,
        velocity_residual_predicted=predicted,
        saturation=saturation,
    )
    result.summary = summarize(result, problem.arm)
    return result


def summarize(r: SimulationResult, arm: Arm) -> RunSummary:
    """The figures of ``summary.json`` (SI units; see the README for each key)."""
    error = np.linalg.norm(r.p_d - r.p_e, axis=1)
    after_1s = error[r.t >= 1.0 - 1e-9]
    scenario = r.scenario
    if not after_1s.size and r.t[-1] < min(1.0, scenario.duration) - 1e-9:
        # Stopped (diverged) before 1 s: its error there is at least the last one.
        after_1s = error[-1:]
    holonomic = scenario.constraint.kind.value != "body"
    body, violation, violation_kind = (None, r.f, "position [m]")
    if not holonomic:
        body, violation, violation_kind = _body_residuals(r)
    failed = np.flatnonzero(r.status[:, 0] == StepStatus.FALLBACK)
    retried = int(np.count_nonzero(r.status[:, 0] == StepStatus.RETRIED))
    inaccurate = np.flatnonzero(r.status[:, 0] == StepStatus.INACCURATE)
    solve_ms = 1e3 * r.status[:, 2]
    below = r.theta < arm.q_lower - 1e-9
    above = r.theta > arm.q_upper + 1e-9
    finite = bool(np.all(np.isfinite(r.theta)))
    speed, speed_over_bound = _joint_speeds(r, arm)
    return RunSummary(
        scenario=scenario.name,
        controller=scenario.controller.kind,
        W_k=float(np.trapezoid(r.w_k, r.t)),
        W_r=float(np.trapezoid(r.w_r, r.t)),
        tracking_error_max_m=float(error.max()),
        tracking_error_rms_m=float(np.sqrt(np.mean(error**2))),
        tracking_error_max_after_1s_m=float(after_1s.max()) if after_1s.size else 0.0,
        tracking_error_max_axis_m=float(np.abs(r.p_d - r.p_e).max()),
        constraint_violation_max=float(np.abs(violation).max()),
        constraint_violation_kind=violation_kind,
        body=body,
        steps=int(len(r.status)),
        solver_failures=int(failed.size),
        retried_steps=retried,
        # Accepted steps whose solver could not reach the requested accuracy
        # (SNOPT info 3); not failures, not degraded.
        inaccurate_steps=int(inaccurate.size),
        failed_steps=tuple(
            FailedStep(step=int(i), t=float(r.t[i]), solver_code=int(r.status[i, 1]))
            for i in failed[:200]
        ),
        # Degraded: some step needed the fallback, or the run left the joint limits or
        # stopped being finite (the kinematic controller has no solver to fail).
        degraded=bool(failed.size > 0 or not finite or np.any(below | above)),
        joint_limit_violations=int(np.count_nonzero(below | above)),
        solve_time_ms_median=float(np.median(solve_ms)),
        solve_time_ms_p95=float(np.percentile(solve_ms, 95)),
        solve_time_ms_p99=float(np.percentile(solve_ms, 99)),
        # Steps whose compute() took longer than the period T: a real-time loop at
        # this rate would have missed its deadline there (machine-dependent).
        deadline_miss_fraction=float(np.mean(r.status[:, 2] > scenario.period)),
        wall_time_s=float(r.wall_time_s),
        kink_branch=scenario.controller.kink_branch,
        theta_change_first_second=tuple(_change_over(r.t, r.theta, 1.0)),
        w_k_mean=float(np.mean(r.w_k)),
        w_r_mean=float(np.mean(r.w_r)),
        theta_final=tuple(r.theta[-1].tolist()),
        saturation=_torque_saturation(r),
        joint_speed_max=speed,
        joint_speed_max_over_bound=speed_over_bound,
        settings=to_dict(scenario),
    )


#: ``constraint_violation_kind`` of the body kind, by where the controller holds it.
BODY_VIOLATION_KINDS = {
    "theta_n": "velocity A(theta_n) theta_dot_d [m/s]",
    "predicted": "velocity A(theta_n + T theta_dot_d) theta_dot_d [m/s] (eq. 40)",
}


def _body_residuals(r: SimulationResult) -> tuple[BodyResiduals, np.ndarray, str]:
    """The body kind's two velocity residuals [m/s], the one the run's controller
    enforces (``ControllerSystem.body_constraint_at``) and its violation kind."""
    # A user's LeafSystem may not say: then it is taken at theta_n, like ours.
    at = getattr(controller_class(r.scenario.controller.kind), "body_constraint_at", "theta_n")
    start = r.velocity_residual
    predicted = (
        r.velocity_residual_predicted if r.velocity_residual_predicted is not None else start
    )
    body = BodyResiduals(
        constraint_enforced_at=at,
        at_theta_n_max=float(np.abs(start).max()),
        at_predicted_max=float(np.abs(predicted).max()),
    )
    return body, (predicted if at == "predicted" else start), BODY_VIOLATION_KINDS[at]


def _torque_saturation(r: SimulationResult) -> TorqueSaturation | None:
    """The dynamic loop's torque saturation (``None`` for the ideal loop)."""
    s = r.saturation
    if s is None:
        return None
    return TorqueSaturation(
        fraction=float(s.fraction),
        max_over_limit=tuple(s.torque_over_limit.tolist()),
        first_s=s.first_saturated_s,
    )


def _joint_speeds(r: SimulationResult, arm: Arm) -> tuple[float, float]:
    """The largest joint speed [rad/s] and its ratio to the controllers' bound.

    The speeds are the plant's at every plant step (dynamic loop) or the commands
    (ideal loop, where theta_dot = theta_dot_d), against the controllers' bound
    (velocity_bound capped by the model's limits).
    """
    bound = speed_limit(arm, r.scenario.controller.velocity_bound)
    s = r.saturation
    speed = (
        s.speed_max
        if s is not None
        else (np.abs(r.theta_dot_d).max(axis=0) if len(r.theta_dot_d) else np.zeros(arm.n))
    )
    return float(speed.max()), float(np.max(speed / bound))


def _change_over(t: np.ndarray, theta: np.ndarray, seconds: float) -> list[float]:
    """theta(seconds) - theta(0) [rad]: which branch the run took from theta(0)."""
    i = min(int(np.searchsorted(t, seconds - 1e-9)), len(t) - 1)
    return (theta[i] - theta[0]).tolist()
