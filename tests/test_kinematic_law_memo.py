"""The kinematic shell keeps its law between steps while its constants stand.

``KinematicController.law`` is built again only when one of the constants it is
built from is not the very object the last one was built from (a gain set, the
servo fed forward, ``compiled`` flipped). Checked against the law built afresh
(field by field, and its command bit for bit) and against a fresh controller built
with the other gain, in Contexts advanced interleaved with different gains fixed on
the ``K_k`` port (the memo follows the Context's gain at every step).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from drake_constrained.laws import kinematic
from drake_constrained.laws.problem import ControlProblem
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram
from drake_constrained.systems.controllers import make_controller

KINEMATIC = {"controller.kind": "kinematic", "controller.K_k": 5.0, "controller.K_r": 0.5}
FIELDS = (
    "period K_p speed_limit K_k K_r kink_branch null_space acceleration_bound servo"
    " servo_compensates_coriolis compiled"
).split()


def _same(law, built) -> None:
    for field in FIELDS:
        a, b = getattr(law, field), getattr(built, field)
        assert (a is b) or np.array_equal(a, b), field


def test_the_law_kept_between_steps_is_the_one_its_constants_build(arm):
    scenario = load_scenario("case1", KINEMATIC)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = make_controller(problem, scenario.period, scenario.controller)
    first = controller.law
    assert controller.law is first  # nothing changed: kept
    _same(first, controller._build_law())
    assert (first.K_k, first.K_r) == (5.0, 0.5)
    controller.set_gain("K_k", 2.0)
    second = controller.law
    assert second is not first and (second.K_k, second.K_r) == (2.0, 0.5)
    _same(second, controller._build_law())
    controller.set_gain("K_k", 2.0)  # the same value again: a new float, a new law
    assert controller.law.K_k == 2.0
    controller.compiled = False
    assert controller.law.compiled is False
    controller.feed_forward_servo(10.0, 1e-3, compensates_coriolis=False)
    assert controller.law.servo == (10.0, 1e-3)
    assert controller.law.servo_compensates_coriolis is False
    _same(controller.law, controller._build_law())
    # The kept law's command is a fresh law's, bit for bit (the numpy path here).
    theta = np.asarray(scenario.q0, float) + 0.01
    p_d, p_d_dot = np.array([0.3, 0.1, 0.4]), np.array([0.01, -0.02, 0.0])
    controller.servo = None
    kept = controller.command(theta, p_d, p_d_dot)
    fresh = kinematic.command(problem, controller._build_law(), theta, p_d, p_d_dot)
    assert kept.tobytes() == fresh.tobytes()


def _simulator(diagram, context, period):
    simulator = Simulator(diagram, context)
    ResetIntegratorFromFlags(simulator, "explicit_euler", period)
    return simulator


def _state(context) -> bytes:
    discrete = context.get_discrete_state()
    parts = [context.get_continuous_state_vector().CopyToVector()]
    parts += [discrete.get_vector(i).CopyToVector() for i in range(discrete.num_groups())]
    return np.concatenate(parts).tobytes()


def test_contexts_with_other_gains_interleaved_step_as_their_own_controllers(arm):
    scenario = load_scenario("case1", {**KINEMATIC, "duration": 0.3})
    T, steps = scenario.period, 30
    built = build_diagram(scenario, arm=arm)
    controller = built.wiring.controller
    # One Context runs with K_k = 2 fixed on its port, the other with the built 5.
    contexts = [built.diagram.CreateDefaultContext() for _ in range(2)]
    controller.K_k_input.FixValue(controller.GetMyMutableContextFromRoot(contexts[0]), [2.0])
    simulators = [_simulator(built.diagram, context, T) for context in contexts]
    for simulator in simulators:
        simulator.Initialize()
    for n in range(1, steps + 1):  # one step each, in turn: the law changes every step
        for simulator in simulators:
            simulator.AdvanceTo(n * T)
    # Each against a diagram of its own, built with that gain, advanced alone.
    for context, gain in zip(contexts, (2.0, 5.0), strict=True):
        alone = build_diagram(scenario.with_overrides({"controller.K_k": gain}), arm=arm)
        simulator = _simulator(alone.diagram, alone.diagram.CreateDefaultContext(), T)
        simulator.Initialize()
        simulator.AdvanceTo(steps * T)
        assert _state(context) == _state(simulator.get_context()), gain
    assert _state(contexts[0]) != _state(contexts[1])  # the gains made a difference
