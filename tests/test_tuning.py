"""Live tuning: gains from MeshCat sliders through the controllers' gain inputs."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram
from drake_constrained.systems.controllers import ControlProblem, make_controller
from drake_constrained.systems.tuning import add_gain_sliders

INPUTS = ("theta", "p_d", "p_d_dot", "p_d_next")


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def _fresh_command(scenario, root_context, controller, gains: dict) -> np.ndarray:
    """The command a new controller built with ``gains`` computes from the run's
    controller state and inputs in ``root_context`` (one periodic update)."""
    settings = scenario.controller
    for name, value in gains.items():
        settings = type(settings)(**{**settings.__dict__, name: value})
    problem = ControlProblem.create(controller.problem.arm, scenario.constraint, scenario.q0)
    fresh = make_controller(problem, scenario.period, settings)
    run_context = controller.GetMyContextFromRoot(root_context)
    context = fresh.CreateDefaultContext()
    context.SetTime(run_context.get_time())
    context.get_mutable_discrete_state().SetFrom(run_context.get_discrete_state())
    for name in INPUTS:
        fresh.GetInputPort(name).FixValue(context, controller.GetInputPort(name).Eval(run_context))
    update = fresh.EvalUniquePeriodicDiscreteUpdate(context)
    return update.get_vector(0).value().copy()


@pytest.mark.parametrize(
    "overrides, gain, old, new",
    [
        ({"controller.kind": "qp", "controller.alpha": 0.5}, "alpha", 0.5, 1.0),
        (
            {"controller.kind": "sqp", "controller.solver": "sqp-daqp", "controller.alpha": 0.5},
            "alpha",
            0.5,
            1.0,
        ),
        ({"controller.kind": "kinematic", "controller.K_r": 1.0}, "K_r", 1.0, 50.0),
    ],
)
def test_a_slider_moved_mid_run_sets_the_gain_of_the_next_step(meshcat, overrides, gain, old, new):
    scenario = load_scenario("case1", {**overrides, "duration": 1.0})
    sliders = add_gain_sliders(meshcat)
    built = build_diagram(scenario, extras=[sliders])
    controller = built.wiring.controller
    assert gain in sliders.sources and meshcat.GetSliderValue(gain) == old
    simulator = Simulator(built.diagram)
    ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
    simulator.Initialize()
    T = scenario.period
    t_n = 30 * T
    simulator.AdvanceTo(t_n)  # the update at t_n is still to come
    before = simulator.get_context().Clone()
    meshcat.SetSliderValue(gain, new)
    simulator.AdvanceTo(t_n + 0.5 * T)
    context = simulator.get_context()
    command = controller.theta_dot_d_output.Eval(controller.GetMyContextFromRoot(context))
    expected = _fresh_command(scenario, before, controller, {gain: new})
    np.testing.assert_array_equal(command, expected)
    # The gain mattered: at the old value the step is another.
    unchanged = _fresh_command(scenario, before, controller, {gain: old})
    assert np.abs(unchanged - command).max() > 1e-9
    assert getattr(controller, gain) == new
    meshcat.DeleteSlider(gain)


def test_unconnected_gain_inputs_keep_the_scenarios_gains():
    scenario = load_scenario("case1", {"controller.kind": "qp", "duration": 0.1})
    built = build_diagram(scenario)
    controller = built.wiring.controller
    assert controller.gain_names == ("alpha",)
    context = controller.GetMyContextFromRoot(built.diagram.CreateDefaultContext())
    assert not controller.alpha_input.HasValue(context)


def test_simulate_interactive_runs_at_real_time_with_the_sliders(tmp_path, capsys):
    from drake_constrained.cli import run

    code = run(
        [
            "simulate",
            "--scenario",
            "case1",
            "--controller",
            "qp",
            "--duration",
            "0.3",
            "--out",
            str(tmp_path / "run"),
            "--interactive",
            "--meshcat-wait",
            "0",
            "--no-plots",
        ]
    )
    assert code == 0
    err = capsys.readouterr().err
    assert "gains from the sliders of http://" in err
    import json

    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    # Paced at real time: 0.3 s simulated take at least ~0.3 s.
    assert summary["wall_time_s"] >= 0.25


def test_simulate_interactive_refuses_a_controller_without_gains(tmp_path, capsys):
    from drake_constrained.cli import run

    code = run(
        [
            "simulate",
            "--scenario",
            "case1",
            "--controller",
            "diffik",
            "--duration",
            "0.1",
            "--out",
            str(tmp_path / "run"),
            "--interactive",
        ]
    )
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--interactive" in err[0] and "diffik" in err[0]
