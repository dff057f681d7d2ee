"""The sqp-daqp law's plain step (maths/plain_step.py: the ideal loop's step as one
compiled call on packed buffers) against the law's general path, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.maths import plain_step
from drake_constrained.maths.plain_step import PlainStep
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate


@pytest.mark.parametrize(
    "case, alpha, bound",
    [
        ("case1", 0.5, 0.5),
        ("case2", 0.0, 0.5),
        ("case1", 1.0, 0.5),
        # 1 mrad/s cannot follow p_d: steps the loop does not converge on (the
        # general path's SNOPT retries, after the plain step returned nothing).
        ("case1", 0.5, 0.001),
    ],
)
def test_the_plain_step_is_the_general_path_bit_for_bit(monkeypatch, case, alpha, bound):
    """A closed-loop run with the plain step and one with the law's general path
    (step_box, Tube.plain, step_sqp.solve compiled, the result's copies) log the
    same bits: configurations, commands, statuses and solver codes."""
    scenario = load_scenario(case).with_overrides(
        {
            "duration": 1.0,
            "controller.kind": "sqp",
            "controller.alpha": alpha,
            "controller.solver": "sqp-daqp",
            "controller.velocity_bound": bound,
        }
    )
    arm = load_arm(scenario.robot)
    calls, answers = [0], [0]
    original = PlainStep.__call__

    def counted(self, *args):
        calls[0] += 1
        x = original(self, *args)
        answers[0] += x is not None
        return x

    monkeypatch.setattr(PlainStep, "__call__", counted)
    plain = simulate(scenario=scenario, arm=arm)
    monkeypatch.setattr(PlainStep, "__call__", lambda self, *args: None)
    general = simulate(scenario=scenario, arm=arm)
    assert calls[0] == scenario.steps  # every step tried plain (the warm start: zeros first)
    if bound < 0.5:
        assert 0 < answers[0] < calls[0]  # some steps fell through to the retries
    else:
        assert answers[0] == calls[0]
    assert plain.theta.tobytes() == general.theta.tobytes()
    assert plain.theta_dot_d.tobytes() == general.theta_dot_d.tobytes()
    assert plain.status[:, :2].tobytes() == general.status[:, :2].tobytes()


def test_the_packed_buffers_hold_the_constants_and_do_not_overlap():
    """The layout's views tile the buffers (no two share an entry, none is left
    out) and hold the chain's and the constraint's constants as given."""
    from drake_constrained.maths.step_terms import WorldStepProgram
    from drake_constrained.systems.controllers import ControlProblem

    scenario = load_scenario("case2")
    arm = load_arm(scenario.robot)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    c = problem.constraint
    program = WorldStepProgram(problem.chain, c.D_W, c.p_WC0, 0.01, -1.0, -1.0, 1)
    box = (arm.q_lower, arm.q_upper, np.full(arm.n, 0.5), 0.01)
    step = PlainStep(program, box, 1e-3, 1e-4)
    n, rows, m = step.sizes
    views = plain_step._cut(step.f64, step.i32, step.i64, step.flags, n, rows, m)
    (R_pre, p_pre, axes, p_KC), D_W, p_WC0 = views[0]
    for view, expected in (
        (R_pre, problem.chain.R_pre),
        (p_pre, problem.chain.p_pre),
        (axes, problem.chain.axes),
        (p_KC, problem.chain.p_KC),
        (D_W, c.D_W),
        (p_WC0, c.p_WC0),
        (views[1][0], arm.q_lower),
        (views[1][2], box[2]),
    ):
        assert view.tobytes() == np.ascontiguousarray(expected, dtype=float).tobytes()
    for buffer in (step.f64, step.i32, step.i64):
        marks = np.zeros(buffer.size, dtype=int)
        stack = list(views[:5])
        while stack:
            item = stack.pop()
            if isinstance(item, tuple):
                stack.extend(item)
            elif isinstance(item, np.ndarray) and item.size and np.shares_memory(item, buffer):
                offset = item.__array_interface__["data"][0] - buffer.ctypes.data
                start = offset // buffer.itemsize
                marks[start : start + item.size] += 1
        assert (marks == 1).all()


def test_the_packed_tube_step_is_tube_step_on_the_laws_buffers():
    """The QP's step on TubeStep's packed buffers (maths/step_qp.py) gives
    tube_step's bits on separate buffers (the law's before i27o): command, flag,
    solves, box; from held commands, from none, on a box left empty."""
    from drake_constrained.laws.qp import MAX_RELINEARISATIONS, SECOND_ORDER_TOLERANCE
    from drake_constrained.maths import daqp_native
    from drake_constrained.maths.step_qp import tube_step
    from drake_constrained.solvers import DAQP_PRIMAL_TOLERANCE
    from drake_constrained.systems.controllers import ControlProblem, make_controller

    scenario = load_scenario("case1").with_overrides({"duration": 0.5, "controller.kind": "qp"})
    arm = load_arm(scenario.robot)
    run = simulate(scenario=scenario, arm=arm)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    law = make_controller(problem, scenario.period, scenario.controller).law
    tube, terms = law._tube, law._terms
    n, m, k = tube.sizes
    sense = law._dense_sense.copy()  # daqp's senses carry: each path its own copy
    tube._sense[:] = sense
    separate = (
        SECOND_ORDER_TOLERANCE,
        MAX_RELINEARISATIONS,
        np.zeros(n),
        np.empty(n),
        np.empty(3 + m),
        np.empty((3 + m, n)),
        np.empty((m, k, k)),
        np.empty(n),
        np.empty(n + 3 + m),
        np.empty(n + 3 + m),
        np.empty(n),
        np.empty(n),
        daqp_native.DaqpBuffers(n, n + 3 + m, DAQP_PRIMAL_TOLERANCE).arguments,
    )
    rng = np.random.default_rng(5)
    outcomes = set()
    for i in range(len(run.t) - 1):
        theta = run.theta[i].copy()
        if i % 7 == 3:  # beyond a joint limit: the box may be empty
            theta[1] = arm.q_upper[1] + rng.uniform(0.0, 0.1)
        p_next = run.p_e[i] + rng.normal(0.0, 1e-4, 3)
        previous = None if i % 5 == 0 else run.theta_dot_d[i]
        ours = tube(theta, p_next, previous)
        theirs = tube_step(
            theta,
            p_next,
            terms.constants,
            arm.q_lower,
            arm.q_upper,
            law.speed_limit,
            law.period,
            law.delta,
            law._cost_scale,
            law._dense_hessian,
            sense,
            np.zeros(n) if previous is None else previous,
            previous is not None,
            *separate,
        )
        assert tuple(ours) == tuple(theirs), i
        outcomes.add((bool(theirs[2]), theirs[0] > 0))
        assert tube.box_lower.tobytes() == separate[9][:n].tobytes()
        assert tube.box_upper.tobytes() == separate[8][:n].tobytes()
        if theirs[0] > 0:
            assert tube.command.tobytes() == separate[11].tobytes(), i
        assert tube._sense.tobytes() == sense.tobytes()
    assert {(True, False), (False, True)} <= outcomes  # empty boxes and solves
