"""Runs that stop when they fail: the divergence watch, and the same check as the
Simulator's monitor (systems/divergence.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drake_constrained.errors import ValidationError
from drake_constrained.figures.simulation import save_figures
from drake_constrained.results import write_simulation
from drake_constrained.scenario import load_scenario
from drake_constrained.scenario_data import StopSettings
from drake_constrained.simulation import simulate
from drake_constrained.studies.kinematic_reach import verdict
from drake_constrained.systems.divergence import DivergenceStop

NEVER = {"stop.tracking_error": None, "stop.constraint_residual": None}


def _first_crossing(result, threshold: float) -> float:
    error = np.linalg.norm(result.p_d - result.p_e, axis=1)
    (above,) = np.nonzero(error > threshold)
    assert above.size, "the reference run never crosses the threshold"
    return float(result.t[above[0]])


@pytest.mark.parametrize("loop, K_r, duration", [("ideal", 7500.0, 3.0), ("dynamic", 3000.0, 1.0)])
def test_a_divergent_K_r_run_stops_at_the_sample_that_crosses_the_threshold(
    loop, K_r, duration, tmp_path
):
    overrides = {"controller.K_r": K_r, "duration": duration, "internal_loop.kind": loop}
    stopped = simulate(scenario=load_scenario("case1", overrides))
    full = simulate(scenario=load_scenario("case1", {**overrides, **NEVER}))
    assert not full.summary.stopped and full.summary.stop.at_s is None
    crossing = _first_crossing(full, 0.1)
    s = stopped.summary
    assert s.stopped
    assert 0.0 <= s.stop.at_s - crossing <= 0.1
    assert s.stop.at_s == pytest.approx(crossing, abs=1e-9)  # the same sample
    assert "tracking error" in s.stop.reason and "stop.tracking_error" in s.stop.reason
    # Up to the stop it is the same run, bit for bit; then it ends.
    n = len(stopped.t)
    assert stopped.t[-1] == pytest.approx(s.stop.at_s)
    assert n < len(full.t)
    np.testing.assert_array_equal(stopped.theta, full.theta[:n])
    np.testing.assert_array_equal(stopped.theta_dot_d, full.theta_dot_d[: n - 1])
    assert s.steps == n - 1
    assert s.tracking_error_max_after_1s_m > 0.1
    assert verdict(s) == "diverged"
    # summary.json says why, and the figures are drawn up to the stop.
    written = write_simulation(
        stopped,
        tmp_path,
        figures=lambda out: save_figures(
            stopped, out, q_lower=-np.ones(7) * 4, q_upper=np.ones(7) * 4
        ),
    )
    saved = json.loads(written["summary"].read_text())
    assert saved["stopped_at_s"] == s.stop.at_s
    assert saved["stop_reason"] == s.stop.reason
    for name in ("path", "time_series", "joint_limits"):
        assert written[name].stat().st_size > 0


def test_a_run_that_does_not_diverge_is_the_run_without_the_monitor():
    overrides = {"controller.kind": "qp", "duration": 0.5}
    watched = simulate(scenario=load_scenario("case1", overrides))
    free = simulate(
        scenario=load_scenario("case1", {**overrides, **NEVER, "stop.non_finite": False})
    )
    assert watched.summary.stop.at_s is None and watched.summary.stop.reason is None
    for name, array in free.arrays().items():
        if name != "status":
            np.testing.assert_array_equal(getattr(watched, name), array, err_msg=name)


def test_a_lower_constraint_threshold_stops_on_the_residual():
    # The kinematic law holds the plane to ~1e-9 m: a 1e-12 m threshold is passed.
    result = simulate(
        scenario=load_scenario(
            "case1",
            {"duration": 1.0, "stop.tracking_error": None, "stop.constraint_residual": 1e-12},
        )
    )
    s = result.summary
    assert s.stopped and "constraint residual" in s.stop.reason
    assert np.abs(result.f[-1]).max() > 1e-12
    assert np.all(np.abs(result.f[:-1]) <= 1e-12)


def test_check_names_what_is_not_finite_and_each_threshold():
    stop = DivergenceStop(StopSettings(), 0.01, None, _NoPort(), holonomic=True)
    p_d = np.zeros(3)
    fine = np.array([0.05, 0.0, 0.0, 1e-4, 0.08, 0.01])  # |e| = 0.05 m, f = 0.01 m
    assert stop.check(1.0, fine, p_d) is None
    far = fine.copy()
    far[0] = 0.2
    assert "tracking error 0.2 m" in stop.check(1.0, far, p_d)
    bent = fine.copy()
    bent[5] = -0.3
    assert "constraint residual 0.3 m" in stop.check(1.0, bent, p_d)
    nan = fine.copy()
    nan[3] = np.nan
    assert "not finite" in stop.check(1.0, nan, p_d) and "w_k" in stop.check(1.0, nan, p_d)
    off = DivergenceStop(StopSettings(None, None, False), 0.01, None, _NoPort(), holonomic=True)
    assert not off.active and off.check(1.0, nan, p_d) is None


@pytest.mark.parametrize("field", ["tracking_error", "constraint_residual"])
def test_a_threshold_must_be_positive_or_null(field):
    with pytest.raises(ValidationError, match=f"stop.{field}"):
        load_scenario("case1", {f"stop.{field}": -0.1}, check_model=False)


class _NoPort:
    def GetOutputPort(self, name):
        return None


@pytest.mark.parametrize("loop, K_r, duration", [("ideal", 7500.0, 3.0), ("dynamic", 3000.0, 1.0)])
def test_the_watch_in_the_diagram_stops_where_the_simulator_monitor_stops(loop, K_r, duration):
    # simulate() checks at the control samples only (a publish event at T); the
    # same check as the Simulator's monitor (called after every Simulator step,
    # after its publishes) must stop at the same sample with the same logs.
    from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

    from drake_constrained.simulation import build_diagram

    scenario = load_scenario(
        "case1", {"controller.K_r": K_r, "duration": duration, "internal_loop.kind": loop}
    )
    watched = simulate(scenario=scenario)
    assert watched.summary.stop.at_s is not None
    built = build_diagram(scenario)
    assert built.stop is None  # build_diagram alone adds no watch
    stop = DivergenceStop(
        scenario.stop,
        scenario.period,
        built.diagram.GetSubsystemByName("monitor"),
        built.wiring.trajectory,
        holonomic=True,
    )
    simulator = Simulator(built.diagram)
    ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
    stop.bind(simulator.get_context())
    simulator.set_monitor(stop)
    simulator.Initialize()
    with pytest.raises(RuntimeError):
        simulator.AdvanceTo(duration)
    context = simulator.get_context()
    assert stop.stopped_at_s == watched.summary.stop.at_s
    assert stop.reason == watched.summary.stop.reason
    assert context.get_time() == pytest.approx(stop.stopped_at_s, abs=1e-12)
    theta = built.loggers["theta"].FindLog(context).data().T
    np.testing.assert_array_equal(theta, watched.theta)
    command = built.loggers["theta_dot_d"].FindLog(context).data().T[1:]
    np.testing.assert_array_equal(command, watched.theta_dot_d)
    servo = built.wiring.servo
    if servo is not None:
        mine, theirs = servo.saturation_in(context), watched.saturation
        assert mine.steps == theirs.steps > 0
        assert mine.saturated_steps == theirs.saturated_steps
        assert mine.first_saturated_s == theirs.first_saturated_s
        np.testing.assert_array_equal(mine.torque_over_limit, theirs.torque_over_limit)
        np.testing.assert_array_equal(mine.speed_max, theirs.speed_max)


def test_the_screen_passes_no_sample_the_check_would_stop(arm):
    # simulate() skips the check where the monitor's screen of the logged metrics
    # (Monitor.first_may_stop) says it passes: at thresholds right at a sample's
    # error or residual (from Drake's kinematics, not the kernels), and with NaN, the
    # screen must flag every sample where the check on its metrics fails.
    from drake_constrained.systems.controllers import ControlProblem
    from drake_constrained.systems.monitor import Monitor

    scenario = load_scenario("case1")
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    monitor = Monitor(problem)
    rng = np.random.default_rng(3)
    checked = failing = 0
    for _ in range(40):
        theta = np.asarray(scenario.q0) + rng.normal(scale=0.3, size=problem.arm.n)
        cfg = problem.kinematics.at(theta)
        p_d = cfg.p_WE + rng.normal(scale=0.05, size=3)
        error = float(np.linalg.norm(p_d - cfg.p_WE))
        worst = float(np.abs(problem.constraint.residual(cfg)).max())
        values = monitor.values(theta)
        # The sample among passing neighbours: the screen names its row or none.
        calm = values.copy()
        calm[5:] = 0.0
        metrics = np.vstack([calm, values, calm])
        targets = np.vstack([values[:3], p_d, values[:3]])
        for scale in (1 - 1e-12, 1.0, 1 + 1e-12):
            settings = StopSettings(error * scale, worst * scale, True)
            stop = DivergenceStop(settings, 0.01, None, _NoPort(), holonomic=True)
            fails = stop.check(1.0, values, p_d) is not None
            first = monitor.first_may_stop(metrics, targets, 0, *stop.bounds)
            assert first == 1 or (first is None and not fails)
            assert monitor.first_may_stop(metrics, targets, 2, *stop.bounds) is None
            checked += 1
            failing += fails
    assert 0 < failing < checked  # both verdicts were tried
    nan = np.full((1, 5 + monitor.m), np.nan)
    assert monitor.first_may_stop(nan, np.zeros((1, 3)), 0, np.inf, np.inf) == 0
    finite = monitor.values(np.asarray(scenario.q0, float))[None]
    assert monitor.first_may_stop(finite, np.full((1, 3), np.nan), 0, np.inf, np.inf) == 0
    assert monitor.first_may_stop(finite, finite[:, :3], 0, np.inf, np.inf) is None


@pytest.mark.parametrize("loop", ["ideal", "dynamic"])
def test_a_screened_run_is_the_watched_run(loop):
    # simulate() screens the logs in stretches of steps (no watch in the diagram);
    # the same scenario with the watch, advanced in one AdvanceTo, logs the same.
    from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

    from drake_constrained.simulation import build_diagram

    scenario = load_scenario(
        "case1", {"controller.kind": "sqp", "duration": 1.33, "internal_loop.kind": loop}
    )
    screened = simulate(scenario=scenario)
    assert not screened.summary.stopped
    built = build_diagram(scenario, watch_divergence=True)
    assert not built.screened
    assert built.diagram.HasSubsystemNamed("divergence_stop")
    simulator = Simulator(built.diagram)
    ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
    simulator.Initialize()
    simulator.AdvanceTo(scenario.steps * scenario.period)
    context = simulator.get_context()
    for name, expected in (
        ("theta", screened.theta),
        ("p_d", screened.p_d),
        ("theta_dot_d", np.vstack([np.zeros((1, 7)), screened.theta_dot_d])),
    ):
        np.testing.assert_array_equal(built.loggers[name].FindLog(context).data().T, expected)
    # The metrics computed at the end from the logs are the monitor's port's values.
    monitor = built.monitor
    last = monitor.metrics_output.Eval(monitor.GetMyContextFromRoot(context))
    np.testing.assert_array_equal(last[:3], screened.p_e[-1])
    np.testing.assert_array_equal(last[3:5], [screened.w_k[-1], screened.w_r[-1]])
    np.testing.assert_array_equal(last[5:], screened.f[-1])
