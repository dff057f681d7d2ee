"""The QP controller's compiled fast path (plane and point on daqp) against Drake's
kinematics, finite differences and the MathematicalProgram path it replaces.

WorldQpTerms must give Drake's p_WE, Jv_WE, f and A and the numpy path's weighted
index gradient to round-off, and an F that matches second differences of f and
Constraint.jacobian_derivative; the controller's command must be the one the
MathematicalProgram + daqp path gives on the same states (the states a closed loop
of the fast path visited), with the same statuses, codes and number of solves.
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.problem import StepStatus
from drake_constrained.laws.qp import DAQP_INFEASIBLE, SECOND_ORDER_TOLERANCE
from drake_constrained.maths import daqp_native
from drake_constrained.maths.chain import chain_data
from drake_constrained.maths.constraint import Constraint, ConstraintSpec
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.maths.robot import load_arm
from drake_constrained.maths.step_qp import WorldQpTerms
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import make_path, simulate
from drake_constrained.systems.controllers import ControlProblem
from drake_constrained.systems.controllers.qp import QpController

#: Per-step agreement of the two paths' commands [rad/s]: both solve the same
#: program, whose terms differ by the chain's ~1e-15 against Drake's kinematics,
#: amplified by the QP's sensitivity (measured <= 4e-11).
COMMAND_AGREEMENT = 1e-9
#: Three-row point constraint on Baxter (m = 3): the widest F.
POINT_H = ((1, 0, 0, 0, 0, 0), (0, 1, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0))


def constraint_for(kin, kind, q0):
    H = POINT_H if kind == "point" else None
    return Constraint(ConstraintSpec(kind=kind, H=H), kin.at(q0))


def terms_for(arm, constraint, weight_k=-0.3, weight_r=-0.7):
    return WorldQpTerms(chain_data(arm), constraint.D_W, constraint.p_WC0, weight_k, weight_r, 1)


def configurations(arm, q0, seed):
    rng = np.random.default_rng(seed)
    return [rng.uniform(arm.q_lower, arm.q_upper) for _ in range(10)] + [
        q0 + rng.normal(scale=1e-2, size=q0.size) for _ in range(5)
    ]


@pytest.mark.parametrize("kind", ["plane", "point"])
def test_terms_equal_drake_and_the_numpy_path(arm, kin, q0, kind):
    constraint = constraint_for(kin, kind, q0)
    terms = terms_for(arm, constraint)
    k = constraint.k
    for q in configurations(arm, q0, seed=3):
        phi = terms.evaluate(q)
        cfg = kin.at(q)
        ind = evaluate_indices(cfg, constraint)
        np.testing.assert_allclose(terms.p_WE, cfg.p_WE, rtol=0, atol=1e-13)
        np.testing.assert_allclose(terms.rows[:3], cfg.Jv_WE, rtol=0, atol=1e-13)
        np.testing.assert_allclose(terms.rows[3:, :k], constraint.jacobian(cfg), rtol=0, atol=1e-13)
        assert not terms.rows[3:, k:].any()
        np.testing.assert_allclose(terms.f, constraint.residual(cfg), rtol=0, atol=1e-13)
        dA = constraint.jacobian_derivative(cfg)
        np.testing.assert_allclose(terms.F, dA[:, :, :k], rtol=0, atol=1e-13)
        assert phi == pytest.approx(-0.3 * ind.w_k - 0.7 * ind.w_r, rel=1e-12, abs=1e-15)
        g = -0.3 * ind.grad_w_k - 0.7 * ind.grad_w_r
        assert np.max(np.abs(terms.gradient - g)) <= 1e-11 * np.max(np.abs(g))


@pytest.mark.parametrize("kind", ["plane", "point"])
def test_curvature_is_the_second_difference_of_f(arm, kin, q0, kind):
    """F_i[j, l] against central second differences of Drake's f, and A against
    first differences (h = 1e-4 rad: truncation ~h^2 |f''''|, round-off ~1e-16 / h^2)."""
    constraint = constraint_for(kin, kind, q0)
    terms = terms_for(arm, constraint)
    k, h = constraint.k, 1e-4

    def f(q):
        return constraint.residual(kin.at(q))

    for q in configurations(arm, q0, seed=5)[::3]:
        terms.evaluate(q)
        e = np.eye(q.size) * h
        for j in range(k):
            np.testing.assert_allclose(
                terms.rows[3:, j], (f(q + e[j]) - f(q - e[j])) / (2 * h), rtol=0, atol=1e-8
            )
            for l in range(k):  # noqa: E741
                second = (
                    f(q + e[j] + e[l])
                    - f(q + e[j] - e[l])
                    - f(q - e[j] + e[l])
                    + f(q - e[j] - e[l])
                ) / (4 * h * h)
                np.testing.assert_allclose(terms.F[:, j, l], second, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(terms.F, terms.F.transpose(0, 2, 1))


def replay(scenario, steps=None):
    """Per step (fast command, program command, their statuses agree) on the states
    a closed loop of the fast path visited; and the fast controller."""
    arm = load_arm(scenario.robot)
    run = simulate(scenario=scenario, arm=arm)

    def controller(fast_path):
        # fast_path=False: the MathematicalProgram + daqp path the fast one replaced.
        problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
        return QpController.from_settings(
            problem, scenario.period, scenario.controller, fast_path=fast_path
        )

    fast, reference = controller(True), controller(False)
    assert fast.fast_path and not reference.fast_path
    path, T = make_path(scenario, fast.problem), scenario.period
    for i in range(steps or scenario.steps):
        t, theta = float(run.t[i]), run.theta[i]
        p_d, p_d_dot = path.evaluate(t)
        p_next = path.evaluate(t + T)[0]
        previous = run.theta_dot_d[i - 1] if i else np.zeros(arm.n)
        a = fast.compute(t, theta, p_d, p_d_dot, p_next, previous)
        b = reference.compute(t, theta, p_d, p_d_dot, p_next, previous)
        assert (a.status, a.solver_code) == (b.status, b.solver_code)
        assert a.solves == b.solves
        np.testing.assert_allclose(a.theta_dot, b.theta_dot, rtol=0, atol=COMMAND_AGREEMENT)
        yield fast, theta, a.theta_dot


@pytest.mark.parametrize("case", ["case1", "case2"])
@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_fast_path_gives_the_program_paths_command(case, alpha):
    """And the plane is held as on the program path: the second-order model of f
    (Drake's f, A and F) at the fast command is within the row's tolerance."""
    scenario = load_scenario(case).with_overrides(
        {"duration": 0.5, "controller.kind": "qp", "controller.alpha": alpha}
    )
    T = scenario.period
    for controller, theta, x in replay(scenario):
        constraint = controller.problem.constraint
        cfg = controller.problem.kinematics.at(theta)
        k = constraint.k
        xk = x[:k]
        F = constraint.jacobian_derivative(cfg)[:, :, :k]
        model = (
            constraint.residual(cfg)
            + T * constraint.jacobian(cfg) @ xk
            + 0.5 * T * T * ((F @ xk) @ xk)
        )
        assert np.max(np.abs(model)) <= SECOND_ORDER_TOLERANCE + 1e-12


@pytest.mark.parametrize(
    "scenario_name, overrides",
    [
        ("case1", {"controller.qp_constraint": "velocity"}),
        ("case2", {"controller.qp_tracking": "feedback"}),
        ("case1", {"controller.normalize_indices": True, "controller.kink_branch": -1}),
        ("case1", {"constraint.kind": "point", "constraint.H": [list(r) for r in POINT_H]}),
        ("panda_surgery", {}),  # point, m = 2, k = n = 7
    ],
    ids=["velocity-level", "feedback", "normalised", "point-m3", "panda-point"],
)
def test_fast_path_variants_give_the_program_paths_command(scenario_name, overrides):
    scenario = load_scenario(scenario_name).with_overrides(
        {"duration": 0.2, "controller.kind": "qp", **overrides}
    )
    assert len(list(replay(scenario))) == scenario.steps


@pytest.mark.parametrize(
    "kind, solver, fast",
    [
        ("plane", "daqp", True),
        ("point", "daqp", True),
        ("body", "daqp", False),
        ("plane", "osqp", False),
        ("plane", "clarabel", False),
    ],
)
def test_which_controllers_take_the_fast_path(arm, q0, kind, solver, fast):
    problem = ControlProblem.create(arm, ConstraintSpec(kind=kind), q0)
    assert QpController(problem, 0.01, qp_solver=solver).fast_path is fast


def test_rcm_keeps_the_program_path():
    scenario = load_scenario("panda_surgery_rcm")
    arm = load_arm(scenario.robot)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    assert not QpController(problem, scenario.period, qp_solver="daqp").fast_path


@pytest.mark.skipif(not daqp_native.AVAILABLE, reason="no daqp C interface")
@pytest.mark.parametrize(
    "scenario_name, overrides",
    [
        ("case1", {"controller.alpha": 0.5}),
        ("case2", {"controller.alpha": 0.0}),
        ("case1", {"controller.alpha": 1.0, "controller.normalize_indices": True}),
        ("case1", {"constraint.kind": "point", "constraint.H": [list(r) for r in POINT_H]}),
        ("panda_surgery", {}),
        # 1 mrad/s cannot follow p_d: infeasible steps, daqp's -1 and the fallback.
        ("case1", {"controller.velocity_bound": 0.001}),
    ],
    ids=["case1", "case2", "normalised", "point-m3", "panda-point", "infeasible"],
)
def test_the_compiled_step_is_the_python_fast_path_bit_for_bit(scenario_name, overrides):
    """On every state of a closed loop, the compiled step (tube_step: daqp's C call
    from numba) and the fast path's Python loop (daqp.solve) give the same bits:
    command, status, daqp's flag, solves; the fallback's too."""
    scenario = load_scenario(scenario_name).with_overrides(
        {"duration": 0.5, "controller.kind": "qp", **overrides}
    )
    arm = load_arm(scenario.robot)
    run = simulate(scenario=scenario, arm=arm)

    def controller(compiled):
        problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
        return QpController.from_settings(
            problem, scenario.period, scenario.controller, compiled=compiled
        )

    compiled, python = controller(True), controller(False)
    assert compiled.compiled_step and not python.compiled_step and python.fast_path
    path, T = make_path(scenario, compiled.problem), scenario.period
    solves, statuses = 0, set()
    for i in range(scenario.steps):
        t, theta = float(run.t[i]), run.theta[i]
        p_d, p_d_dot = path.evaluate(t)
        p_next = path.evaluate(t + T)[0]
        previous = run.theta_dot_d[i - 1] if i else None
        a = compiled.compute(t, theta, p_d, p_d_dot, p_next, previous)
        b = python.compute(t, theta, p_d, p_d_dot, p_next, previous)
        assert (a.status, a.solver_code) == (b.status, b.solver_code)
        assert a.solves == b.solves
        assert a.theta_dot.tobytes() == b.theta_dot.tobytes(), i
        assert a.theta_dot.tobytes() == run.theta_dot_d[i].tobytes(), i
        solves += a.solves
        statuses.add((a.status, a.solver_code))
    if "controller.velocity_bound" in overrides:
        assert (StepStatus.FALLBACK, DAQP_INFEASIBLE) in statuses
    else:
        assert statuses == {(StepStatus.OK, 1)}
        assert solves > scenario.steps  # re-linearised solves ran


def test_the_compiled_step_takes_the_tube_and_the_position_row_only(arm, q0):
    problem = ControlProblem.create(arm, ConstraintSpec(kind="plane"), q0)
    assert QpController(problem, 0.01).compiled_step == daqp_native.AVAILABLE
    for options in (
        {"compiled": False},
        {"tracking": "feedback"},
        {"constraint_level": "velocity"},
        {"qp_solver": "osqp"},
    ):
        assert not QpController(problem, 0.01, **options).compiled_step, options
