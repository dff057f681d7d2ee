"""The laws (drake_constrained/laws/) are functions of their arguments: a step gives
the same bits whatever step ran before it on the same law object (nothing of a step
is kept for the next; a law's carried state comes in and goes out as an argument)."""

import numpy as np
import pytest

from drake_constrained.laws.problem import ControlProblem
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import make_path
from drake_constrained.systems.controllers import make_controller


def _steps(scenario, problem, times):
    path, T = make_path(scenario, problem), scenario.period
    rng = np.random.default_rng(11)
    for t in times:
        p_d, p_d_dot = path.evaluate(t)
        theta = problem.q0 + rng.uniform(-0.02, 0.02, problem.arm.n)
        yield theta, p_d, p_d_dot, path.evaluate(t + T)[0]


@pytest.mark.parametrize(
    "overrides",
    [
        {"controller.kind": "qp"},
        {"controller.kind": "qp", "controller.qp_solver": "osqp"},
        {"controller.kind": "sqp"},
        {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
        {"controller.kind": "kinematic", "controller.K_r": 0.5, "controller.null_space": "bounded"},
        {"controller.kind": "diffik-constrained"},
    ],
    ids=["qp-daqp", "qp-osqp", "sqp-snopt", "sqp-daqp", "kinematic-bounded", "diffik-constrained"],
)
def test_a_step_does_not_depend_on_the_step_before(arm, overrides):
    scenario = load_scenario("case1", {**overrides, "controller.alpha": 0.5})
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = make_controller(problem, scenario.period, scenario.controller)
    n = arm.n
    (a, b) = list(_steps(scenario, problem, (1.0, 7.5)))
    previous = np.full(n, 0.01)
    keywords = {}
    if getattr(getattr(controller, "law", None), "state_size", 0):
        # sqp-daqp: its BFGS matrix is the law's state, passed in and out.
        keywords = {"state": np.zeros(n * n)}
    first = controller.compute(1.0, *a, previous, **dict(keywords))
    state_out = None if first.state is None else first.state.copy()
    if keywords:
        keywords = {"state": np.zeros(n * n)}
    controller.compute(7.5, *b, -previous, **dict(keywords))  # another step between
    if keywords:
        keywords = {"state": np.zeros(n * n)}
    again = controller.compute(1.0, *a, previous, **keywords)
    assert again.theta_dot.tobytes() == first.theta_dot.tobytes()
    assert (again.status, again.solver_code, again.solves) == (
        first.status,
        first.solver_code,
        first.solves,
    )
    if state_out is not None:
        # The state that goes out is the same both times (that it is the Context's,
        # step after step: tests/test_step_sqp.py replays a run with it).
        assert again.state.tobytes() == state_out.tobytes()
