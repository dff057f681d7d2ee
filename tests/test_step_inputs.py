"""The controller's stacked input (``step_inputs``) against its four public ports.

:func:`~drake_constrained.simulation.build_diagram` feeds a controller's step
from one C++ ``Multiplexer`` of theta and the trajectory's ``path`` port; a user
who wires the controller by hand through ``theta``, ``p_d``, ``p_d_dot`` and
``p_d_next`` alone must get the same commands and statuses, bit for bit. And the
kinematic shell's law, kept between steps while its constants stand, is the law
built from them.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_constrained.laws.problem import ControlProblem
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram, make_path
from drake_constrained.systems.controllers import make_controller
from drake_constrained.systems.internal_loop import add_ideal_loop
from drake_constrained.systems.trajectory import add_trajectory

KINDS = {
    "kinematic": {"controller.kind": "kinematic", "controller.K_k": 5.0, "controller.K_r": 0.5},
    "qp": {"controller.kind": "qp", "controller.alpha": 0.5},
    "sqp-daqp": {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": 0.5,
    },
    "diffik": {"controller.kind": "diffik"},
}
DURATION = 0.3


def _run(diagram, scenario, loggers):
    simulator = Simulator(diagram)
    ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
    simulator.Initialize()
    simulator.AdvanceTo(scenario.steps * scenario.period)
    context = simulator.get_context()
    return simulator, [logger.FindLog(context).data().copy() for logger in loggers]


def _by_hand(scenario, arm):
    """The ideal loop wired through the controller's four public ports only (as
    docs/controllers_in_diagrams.md does), with loggers of its two outputs."""
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    T = scenario.period
    builder = DiagramBuilder()
    path = add_trajectory(builder, make_path(scenario, problem), T)
    controller = builder.AddSystem(make_controller(problem, T, scenario.controller))
    controller.preview_path(path.source.path, scenario.duration)
    loop = add_ideal_loop(builder, arm.n, problem.q0)
    builder.Connect(loop.theta, controller.theta_input)
    builder.Connect(path.source.GetOutputPort("p_d"), controller.p_d_input)
    builder.Connect(path.source.GetOutputPort("p_d_dot"), controller.p_d_dot_input)
    builder.Connect(path.source.GetOutputPort("p_d_next"), controller.p_d_next_input)
    builder.Connect(controller.theta_dot_d_output, loop.theta_dot_d)
    loggers = [
        LogVectorOutput(controller.theta_dot_d_output, builder, T),
        LogVectorOutput(controller.status_output, builder, T),
        LogVectorOutput(loop.theta, builder, T),
    ]
    return builder.Build(), controller, loggers


@pytest.mark.parametrize("kind", list(KINDS))
def test_a_controller_wired_by_hand_steps_as_the_built_diagram(kind, arm):
    scenario = load_scenario("case1", {**KINDS[kind], "duration": DURATION})
    built = build_diagram(scenario, arm=arm)
    names = ("theta_dot_d", "status", "theta")
    simulator, ours = _run(built.diagram, scenario, [built.loggers[name] for name in names])
    controller = built.wiring.controller
    # The built diagram's steps read the stacked port ...
    assert controller.step_inputs_input.HasValue(
        controller.GetMyContextFromRoot(simulator.get_context())
    )
    diagram, hand_controller, loggers = _by_hand(scenario, arm)
    simulator, theirs = _run(diagram, scenario, loggers)
    # ... the hand-wired one the four ports.
    assert not hand_controller.step_inputs_input.HasValue(
        hand_controller.GetMyContextFromRoot(simulator.get_context())
    )
    for name, a, b in zip(names, ours, theirs, strict=True):
        assert a.shape == b.shape, name
        assert a.tobytes() == b.tobytes(), name
    assert np.any(ours[0] != 0.0)  # the loop moved


def test_step_values_come_from_the_stacked_port_when_it_has_one(arm):
    scenario = load_scenario("case1", KINDS["qp"])
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = make_controller(problem, scenario.period, scenario.controller)
    context = controller.CreateDefaultContext()
    rng = np.random.default_rng(7)
    four = [rng.standard_normal(arm.n), *(rng.standard_normal(3) for _ in range(3))]
    for port, value in zip(
        (
            controller.theta_input,
            controller.p_d_input,
            controller.p_d_dot_input,
            controller.p_d_next_input,
        ),
        four,
        strict=True,
    ):
        port.FixValue(context, value)
    got = controller.step_values(context)
    assert [g.tobytes() for g in got] == [v.tobytes() for v in four]
    # Fixed in this Context, the stacked port wins over the four.
    stacked = rng.standard_normal(arm.n + 9)
    controller.step_inputs_input.FixValue(context, stacked)
    got = controller.step_values(context)
    expected = np.split(stacked, [arm.n, arm.n + 3, arm.n + 6])
    assert [g.tobytes() for g in got] == [e.tobytes() for e in expected]
    assert [g.shape for g in got] == [(arm.n,), (3,), (3,), (3,)]
    # A fresh Context has neither: the four are what a step would ask for.
    assert not controller.step_inputs_input.HasValue(controller.CreateDefaultContext())


def test_the_kinematic_law_kept_between_steps_is_the_one_its_constants_build(arm):
    scenario = load_scenario("case1", KINDS["kinematic"])
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = make_controller(problem, scenario.period, scenario.controller)
    fields = (
        "period K_p speed_limit K_k K_r kink_branch null_space acceleration_bound servo"
        " servo_compensates_coriolis compiled"
    ).split()

    def same(law, built):
        for field in fields:
            a, b = getattr(law, field), getattr(built, field)
            assert (a is b) or np.array_equal(a, b), field

    first = controller.law
    assert controller.law is first  # nothing changed: kept
    same(first, controller._build_law())
    assert (first.K_k, first.K_r) == (5.0, 0.5)
    controller.set_gain("K_k", 2.0)
    second = controller.law
    assert second is not first and second.K_k == 2.0 and second.K_r == 0.5
    same(second, controller._build_law())
    controller.compiled = False
    assert controller.law.compiled is False
    controller.feed_forward_servo(10.0, 1e-3)
    assert controller.law.servo == (10.0, 1e-3)
    # The command of the kept law is the command of a fresh one, bit for bit.
    theta = np.asarray(scenario.q0, float) + 0.01
    p_d, p_d_dot = np.array([0.3, 0.1, 0.4]), np.array([0.01, -0.02, 0.0])
    from drake_constrained.laws import kinematic

    kept = controller.command(theta, p_d, p_d_dot)
    fresh = kinematic.command(problem, controller._build_law(), theta, p_d, p_d_dot)
    assert kept.tobytes() == fresh.tobytes()
