"""Runs that stop when they fail: a check for divergence and NaN at every control
sample.

:class:`DivergenceStop` holds the check. At every control sample t_n = n T it
reads the tracking error |p_d - p_e| [m] and the holonomic residual f [m] (the
monitor's metrics at that sample's theta, those the run's logs hold, and the
trajectory's ``p_d``) and returns a failed
``EventStatus`` when one passes its threshold of
:class:`~drake_constrained.scenario_data.StopSettings` or is not finite. The Simulator
then stops (``AdvanceTo`` raises); the stop's time and reason stay on the stop
for the summary. It only reads: a run that does not cross a threshold is bit for
bit the run without it.

Two ways to run it, with the same result (tests/test_divergence.py):

- :class:`DivergenceWatch`, what :func:`~drake_constrained.simulation.simulate`
  uses: a system in the diagram with a periodic publish event at T, so Python is
  called once per control step, also on the dynamic loop whose Simulator steps
  every 1 ms plant step. A failed publish stops the Simulator after every publish
  event of that step has run (Drake dispatches all of a step's publish events and
  throws afterwards), so the loggers hold the failing sample t_n, as before;
- the stop itself as ``Simulator.set_monitor(stop)``: Drake calls it after every
  Simulator step, after that step's publish events; it skips the steps between
  control samples (10 of 11 Python calls wasted on the dynamic loop).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import EventStatus, LeafSystem


class DivergenceStop:
    """The monitor callable (see the module docstring).

    Args:
        settings: the scenario's ``stop`` section.
        period: control period T [s]; only samples t = n T are checked.
        monitor: the :class:`~drake_constrained.systems.monitor.Monitor` system.
        trajectory: the :class:`~drake_constrained.systems.trajectory.TrajectorySource`.
        holonomic: whether f is a position residual (not the ``body`` kind's zeros).

    Attributes:
        holonomic: as given.
        stopped_at_s: the sample time [s] the run stopped at, or ``None``.
        reason: one line saying which threshold was passed and by how much.
    """

    def __init__(self, settings, period: float, monitor, trajectory, *, holonomic: bool):
        self.settings = settings
        self.period = float(period)
        self._monitor = monitor
        self._p_d = trajectory.GetOutputPort("p_d")
        self._source = trajectory
        self.holonomic = holonomic
        self.stopped_at_s: float | None = None
        self.reason: str | None = None
        self._contexts = None  # (root, monitor's, trajectory's): bind()

    def bind(self, root_context) -> None:
        """Watch the Simulator whose Context is ``root_context``: the monitor's
        and the trajectory's Contexts are found in it once, not at every call
        (calls with another root Context look them up as before)."""
        self._contexts = (
            root_context,
            self._monitor.GetMyContextFromRoot(root_context),
            self._source.GetMyContextFromRoot(root_context),
        )

    @property
    def bounds(self) -> tuple[float, float]:
        """The screen's bounds [m] (:meth:`~drake_constrained.systems.monitor.Monitor.
        first_may_stop`): the tracking error's and the residual's thresholds, ``inf``
        where one is off (or f is no position residual)."""
        s = self.settings
        return (
            math.inf if s.tracking_error is None else float(s.tracking_error),
            math.inf
            if s.constraint_residual is None or not self.holonomic
            else float(s.constraint_residual),
        )

    @property
    def active(self) -> bool:
        """Whether any check is on (otherwise the monitor need not be set)."""
        s = self.settings
        return s.tracking_error is not None or s.constraint_residual is not None or s.non_finite

    def steps(self) -> int:
        """Control steps done when the run stopped: round(stopped_at_s / T)."""
        return int(round(self.stopped_at_s / self.period))

    def check(self, t: float, metrics: np.ndarray, p_d: np.ndarray) -> str | None:
        """The reason to stop at sample time ``t`` [s], or ``None`` (pure: no I/O).

        ``metrics`` = [p_e (3), w_k, w_r, f (m)] as the monitor system outputs it;
        ``p_d`` (3) [m].
        """
        # Plain floats: this runs at every control sample (a few us, not tens).
        s = self.settings
        values = metrics.tolist()
        target = p_d.tolist()
        if s.non_finite and not math.isfinite(sum(map(abs, values + target))):
            bad = [
                name
                for name, part in (
                    ("p_e", values[:3]),
                    ("w_k", values[3:4]),
                    ("w_r", values[4:5]),
                    ("f", values[5:]),
                )
                if not all(map(math.isfinite, part))
            ]
            return f"not finite at t = {t:.4f} s: {', '.join(bad) or 'p_d'}"
        if s.tracking_error is not None:
            error = math.dist(target, values[:3])
            if error > s.tracking_error:
                return (
                    f"tracking error {error:.4g} m > stop.tracking_error = "
                    f"{s.tracking_error:g} m at t = {t:.4f} s"
                )
        f = values[5:]
        if s.constraint_residual is not None and self.holonomic and f:
            worst = max(map(abs, f))
            if worst > s.constraint_residual:
                return (
                    f"constraint residual {worst:.4g} m > stop.constraint_residual = "
                    f"{s.constraint_residual:g} m at t = {t:.4f} s"
                )
        return None

    def __call__(self, root_context) -> EventStatus:
        t = root_context.get_time()
        n = round(t / self.period)
        # Between control samples (the dynamic plant's steps) there is nothing logged.
        if not math.isclose(t, n * self.period, rel_tol=1e-9, abs_tol=1e-12):
            return EventStatus.DidNothing()
        bound = self._contexts
        if bound is not None and bound[0] is root_context:  # pybind: the same object
            monitor_context, source_context = bound[1], bound[2]
        else:
            monitor_context = self._monitor.GetMyContextFromRoot(root_context)
            source_context = self._source.GetMyContextFromRoot(root_context)
        metrics = self._monitor.metrics_output.Eval(monitor_context)
        p_d = self._p_d.Eval(source_context)
        reason = self.check(t, metrics, p_d)
        if reason is None:
            return EventStatus.DidNothing()
        return self._stop_at(n, reason)

    def observe(self, t: float, metrics: np.ndarray, p_d: np.ndarray) -> EventStatus:
        """The verdict at the control sample ``t`` = n T [s] (:class:`DivergenceWatch`)."""
        reason = self.check(t, metrics, p_d)
        if reason is None:
            return EventStatus.DidNothing()
        return self._stop_at(round(t / self.period), reason)

    def _stop_at(self, n: int, reason: str) -> EventStatus:
        self.stopped_at_s, self.reason = float(n * self.period), reason
        # No system named: Failed(monitor_system, ...) with our Python Monitor crashed
        # pydrake 1.51 when the Simulator formatted its message (a C++ system did not).
        return EventStatus.Failed(None, reason)


class DivergenceWatch(LeafSystem):
    """A :class:`DivergenceStop` as a system: its check as a periodic publish
    event at every control sample t_n = n T.

    Input ports ``theta`` (n) [rad] (the loop's, as the monitor reads it) and
    ``p_d`` (3) [m, W] (attributes ``theta_input``, ``p_d_input``); no output, no
    state. The check reads the monitor's metrics at theta
    (:meth:`~drake_constrained.systems.monitor.Monitor.values`).
    """

    def __init__(self, stop: DivergenceStop, monitor):
        super().__init__()
        self.set_name("divergence_stop")
        self.stop = stop
        self._monitor = monitor
        self.theta_input = self.DeclareVectorInputPort("theta", monitor.theta_input.size())
        self.p_d_input = self.DeclareVectorInputPort("p_d", 3)
        self.DeclarePeriodicPublishEvent(stop.period, 0.0, self._publish)

    def _publish(self, context) -> EventStatus:
        metrics = self._monitor.values(self.theta_input.Eval(context))
        return self.stop.observe(context.get_time(), metrics, self.p_d_input.Eval(context))


def advance_screened(simulator, steps: int, period: float, logs, monitor, stop):
    """Advance ``simulator`` (initialised, its diagram without a
    :class:`DivergenceWatch`) to t = ``steps`` T [s] in stretches of 8, 16, 32, ...
    control steps, ending at control samples; after each, the monitor computes the
    metrics and velocity residuals of the samples logged since
    (:meth:`~drake_constrained.systems.monitor.Monitor.fill`; ``logs``: the
    ``theta``, ``p_d`` and ``theta_dot_d`` loggers) and screens them against
    ``stop``'s thresholds (:meth:`~drake_constrained.systems.monitor.Monitor.
    first_may_stop`): a few compiled and numpy calls a stretch instead of a Python
    event a step, and the run's metrics computed once.

    Returns the run's (metrics (steps + 1, 5 + m), velocity residuals (steps, m))
    where every sample passes the check: the run is the one a watch would have let
    through, bit for bit (the check only reads). ``None`` where a sample could
    fail, or the run raised: the caller runs it again with the watch, which stops
    at the sample that fails (the stretch run past it is discarded)."""
    context = simulator.get_context()
    metrics = np.empty((steps + 1, 5 + monitor.m))
    residual = np.empty((steps, monitor.m))
    done = screened = residual_done = 0
    stretch = 8
    try:
        while done < steps:
            done = min(steps, done + stretch)
            stretch *= 2
            # done * T: the control sample's time as Drake's periodic events have it.
            simulator.AdvanceTo(done * period)
            theta = logs["theta"].FindLog(context).data().T
            # The command logged at t_s+1 is the one computed at t_s.
            theta_dot_d = logs["theta_dot_d"].FindLog(context).data().T[1:]
            monitor.fill(theta, theta_dot_d, screened, residual_done, metrics, residual)
            p_d = logs["p_d"].FindLog(context).data().T
            suspect = monitor.first_may_stop(metrics[: len(theta)], p_d, screened, *stop.bounds)
            if suspect is not None:
                return None
            screened, residual_done = len(theta), len(theta_dot_d)
    except Exception:  # e.g. a diverged run's NaN: the watched run says what happened
        return None
    return metrics, residual
