"""Every controller is a Drake system whose whole state is in its Context.

For each controller kind, on one closed-loop Diagram (case I, ideal loop), bit for bit:

- two Contexts advanced interleaved end where each ends when advanced alone;
- a Context cloned mid-run continues exactly as the original does;
- a Simulator re-initialised at a non-zero time (after a run, its Context reused)
  takes the same steps as a fresh Simulator on a fresh Context.

A controller that kept a step's result on the Python object (the SQP's old warm
start) fails all three: the other Context, the original run or the previous run
would leave it behind. Each case simulates a few tenths of a second. The SQP and
the QP also run behind the dynamic loop's servo, whose predicted arm velocity
(ControllerSystem.predict_servo) is a discrete state of theirs.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import InitializeParams, ResetIntegratorFromFlags, Simulator

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram

KINDS = {
    "kinematic": {"controller.K_k": 5.0, "controller.K_r": 0.5},
    "sqp": {"controller.alpha": 1.0},
    # Our SQP keeps its BFGS matrix in the Context (a discrete state).
    "sqp-daqp": {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": 0.5,
    },
    "qp": {"controller.alpha": 1.0},
    "diffik": {},
    "diffik-constrained": {},
    # Behind the servo: the predicted arm velocity is state too.
    "sqp-daqp-dynamic": {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": 0.5,
        "internal_loop.kind": "dynamic",
    },
    "qp-dynamic": {
        "controller.kind": "qp",
        "controller.alpha": 0.5,
        "internal_loop.kind": "dynamic",
    },
    # controller.reconfigure: the search (an abstract state, at initialisation) and
    # the decision (a discrete state), revisited every 0.1 s (a 2 s preview keeps
    # the search short).
    "sqp-daqp-reconfigure": {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": 0.5,
        "controller.reconfigure": "auto",
        "controller.reconfigure_period": 0.1,
        "controller.preview": 2.0,
    },
    "kinematic-reconfigure": {
        "controller.kind": "kinematic",
        "controller.null_space": "bounded",
        "controller.K_k": 5.0,
        "controller.K_r": 0.5,
        "controller.reconfigure": "auto",
        "controller.reconfigure_period": 0.1,
        "controller.preview": 2.0,
    },
    "qp-reconfigure-dynamic": {
        "controller.kind": "qp",
        "controller.alpha": 0.5,
        "controller.reconfigure": "auto",
        "controller.reconfigure_period": 0.1,
        "controller.preview": 2.0,
        "internal_loop.kind": "dynamic",
    },
}

T = 0.01


@pytest.fixture(scope="module", params=list(KINDS))
def built(request, arm):
    kind = request.param
    scenario = load_scenario("case1", {"controller.kind": kind.split("-dynamic")[0], **KINDS[kind]})
    assert scenario.period == T
    return build_diagram(scenario, arm=arm)


def simulator(built, context=None) -> Simulator:
    sim = Simulator(built.diagram, context or built.diagram.CreateDefaultContext())
    ResetIntegratorFromFlags(sim, "explicit_euler", T)
    return sim


def state(context) -> np.ndarray:
    """The whole state of the diagram: continuous, then every discrete group."""
    discrete = context.get_discrete_state()
    parts = [context.get_continuous_state_vector().CopyToVector()]
    parts += [discrete.get_vector(i).CopyToVector() for i in range(discrete.num_groups())]
    return np.concatenate(parts)


def is_dynamic(built) -> bool:
    return built.wiring.scenario.internal_loop.kind != "ideal"


def set_theta(built, context, theta) -> None:
    """theta [rad] into the loop's state (the dynamic plant's at rest)."""
    if is_dynamic(built):
        plant = built.diagram.GetSubsystemByName("plant")
        plant_context = plant.GetMyMutableContextFromRoot(context)
        plant.SetPositions(plant_context, built.wiring.internal_loop_arm.full_positions(theta))
        plant.SetVelocities(plant_context, np.zeros(plant.num_velocities()))
        return
    loop = built.diagram.GetSubsystemByName("ideal_internal_loop")
    loop.set_integral_value(loop.GetMyMutableContextFromRoot(context), theta)


def get_theta(built, context) -> np.ndarray:
    if is_dynamic(built):
        port = built.wiring.theta
        return port.Eval(port.get_system().GetMyContextFromRoot(context))
    loop = built.diagram.GetSubsystemByName("ideal_internal_loop")
    return loop.GetMyContextFromRoot(context).get_continuous_state_vector().CopyToVector()


def test_two_contexts_interleaved_end_where_each_ends_alone(built):
    # The second run starts elsewhere, so the two really are different runs.
    offset = np.array([0.0, 0.02, 0.0, -0.02, 0.0, 0.02, 0.0])
    theta0 = built.wiring.problem.q0
    alone = []
    for start in (theta0, theta0 + offset):
        sim = simulator(built)
        set_theta(built, sim.get_mutable_context(), start)
        sim.AdvanceTo(0.2)
        alone.append(state(sim.get_context()))
    sims = [simulator(built), simulator(built)]
    set_theta(built, sims[1].get_mutable_context(), theta0 + offset)
    for i in range(1, 21):
        for sim in sims:
            sim.AdvanceTo(i * T)
    assert not np.array_equal(alone[0], alone[1])
    for sim, expected in zip(sims, alone, strict=True):
        np.testing.assert_array_equal(state(sim.get_context()), expected)


def test_a_context_cloned_mid_run_continues_identically(built):
    sim = simulator(built)
    sim.AdvanceTo(0.15)
    clone = sim.get_context().Clone()
    sim.AdvanceTo(0.3)
    resumed = simulator(built, clone)
    # Drake's way to continue a state: no initialisation events (a new run's reset).
    resumed.Initialize(InitializeParams(suppress_initialization_events=True))
    resumed.AdvanceTo(0.3)
    assert not np.array_equal(state(clone), state(built.diagram.CreateDefaultContext()))
    np.testing.assert_array_equal(state(resumed.get_context()), state(sim.get_context()))


def test_a_reinitialised_simulator_steps_as_a_fresh_one(built):
    t0 = 0.5
    used = simulator(built)
    used.AdvanceTo(0.2)  # a run whose command (the warm start) is now in the Context
    theta = get_theta(built, used.get_context())
    ends = []
    for sim in (simulator(built), used):  # a fresh Simulator first, then the used one
        context = sim.get_mutable_context()
        context.SetTime(t0)
        set_theta(built, context, theta)
        sim.Initialize()
        sim.AdvanceTo(t0 + 3 * T)
        ends.append(state(sim.get_context()))
    np.testing.assert_array_equal(ends[1], ends[0])


def test_the_controller_previews_the_path_its_source_outputs(built):
    # The preview (ControllerSystem.preview_path) is the source's own path over the
    # task: at any time ahead it gives what the source's port will output then.
    controller = built.wiring.controller
    assert controller.task_duration == built.wiring.scenario.duration
    source = built.diagram.GetSubsystemByName("trajectory")
    context = source.CreateDefaultContext()
    for t in (0.0, 3.7, controller.task_duration):
        context.SetTime(t)
        p_d, p_d_dot = controller.path_preview.evaluate(t)
        np.testing.assert_array_equal(p_d, source.GetOutputPort("p_d").Eval(context))
        np.testing.assert_array_equal(p_d_dot, source.GetOutputPort("p_d_dot").Eval(context))
