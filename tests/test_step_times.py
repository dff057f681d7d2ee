"""The wall-clock time of each control step: one run's measurement, kept off the
controller (systems/step_times.py)."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram, simulate, solve_times
from drake_constrained.systems.step_times import StepTimes


def test_each_run_times_into_its_own_recorder_and_the_controller_keeps_nothing():
    scenario = load_scenario("case1", {"controller.kind": "qp", "duration": 0.2})
    built = build_diagram(scenario)
    controller = built.wiring.controller
    # An independent clock inside the controller's compute(): what the recorder
    # holds must enclose those calls, one entry each, in order.
    compute, inner_times = controller.compute, []

    def clocked(*args, **kwargs):
        start = time.perf_counter()
        result = compute(*args, **kwargs)
        inner_times.append(time.perf_counter() - start)
        return result

    controller.compute = clocked
    simulator = Simulator(built.diagram)
    ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
    runs = []
    for _ in range(2):
        times, inner_times[:] = StepTimes(), []
        with controller.timed_into(times):
            simulator.get_mutable_context().SetTime(0.0)
            simulator.Initialize()
            simulator.AdvanceTo(scenario.duration)
        runs.append(times)
        assert len(times) == scenario.steps == len(inner_times)
        # Each entry encloses the independent clock's call, and not by much.
        seconds, inner = np.asarray(times.seconds), np.asarray(inner_times)
        assert np.all(seconds >= inner)
        assert np.median(seconds - inner) < 0.5 * np.median(inner)
    assert runs[0].seconds != runs[1].seconds  # two measurements, not one list
    assert controller.solve_times == []  # nothing left on the system
    # Outside timed_into (a user's own Simulator) the controller's own recorder.
    simulator.get_mutable_context().SetTime(0.0)
    simulator.Initialize()
    simulator.AdvanceTo(scenario.duration)
    assert len(controller.solve_times) == scenario.steps
    assert np.array_equal(
        solve_times(controller, scenario.steps), np.asarray(controller.solve_times)
    )


def test_simulate_reports_its_own_run_only():
    scenario = load_scenario("case1", {"controller.kind": "kinematic", "duration": 0.3})
    result = simulate(scenario=scenario)
    step = result.status[:, 2]
    assert step.shape == (scenario.steps,) and np.all(step > 0)
    assert step.sum() < result.wall_time_s
    assert result.summary.solve_time_ms_median == np.median(1e3 * step)


def test_fewer_times_than_steps_are_nan():
    times = StepTimes()
    times.seconds.extend([1.0, 2.0, 3.0])
    assert np.array_equal(times.last(2), [2.0, 3.0])
    assert np.all(np.isnan(times.last(4)))
