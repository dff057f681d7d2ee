"""The QP controller's direct dense call (qp_solver = daqp) against Clarabel and OSQP
on the same per-step programs (the states an OSQP closed loop visited)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import StepStatus
from drake_constrained.laws.qp import SECOND_ORDER_TOLERANCE
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import make_path, simulate
from drake_constrained.systems.controllers import ControlProblem, make_controller
from drake_constrained.systems.controllers.qp import QpController


def objective(controller, theta, x):
    """-s T g . x + rho |x|^2 of the QP at theta (numpy indices, Drake kinematics)."""
    from drake_constrained.maths.indices import evaluate_indices

    cfg = controller.problem.kinematics.at(theta)
    ind = evaluate_indices(cfg, controller.problem.constraint)
    g = controller.alpha * ind.grad_w_k + (1 - controller.alpha) * ind.grad_w_r
    return (
        -controller.objective_scale * controller.period * g @ x + controller.regularization * x @ x
    )


@pytest.mark.parametrize("case", ["case1", "case2"])
@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("level", ["velocity", "position"])
def test_daqp_solves_the_qp_clarabel_and_osqp_solve(case, alpha, level):
    """At velocity level the three solve one program: the objectives agree. At
    position level each re-linearises the second-order row at its own guesses, so
    the programs differ slightly: there, each answer holds the rows and daqp is
    never the worse one."""
    scenario = load_scenario(case).with_overrides(
        {
            "duration": 0.5,
            "controller.kind": "qp",
            "controller.alpha": alpha,
            "controller.qp_constraint": level,
        }
    )
    arm = load_arm(scenario.robot)
    run = simulate(scenario=scenario, arm=arm)
    controllers = {}
    for name in ("daqp", "clarabel", "osqp"):
        settings = dataclasses.replace(scenario.controller, qp_solver=name)
        problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
        controllers[name] = make_controller(problem, scenario.period, settings)
    path, T = make_path(scenario, controllers["daqp"].problem), scenario.period
    for i in range(scenario.steps):
        t, theta = float(run.t[i]), run.theta[i]
        p_d, p_d_dot = path.evaluate(t)
        p_next = path.evaluate(t + T)[0]
        previous = run.theta_dot_d[i - 1] if i else np.zeros(arm.n)
        results = {
            name: c.compute(t, theta, p_d, p_d_dot, p_next, previous)
            for name, c in controllers.items()
        }
        for result in results.values():
            assert result.status != StepStatus.FALLBACK
        daqp = controllers["daqp"]
        x = results["daqp"].theta_dot
        cfg = daqp.problem.kinematics.at(theta)
        lo, hi = daqp.step_bounds(theta)
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        e_next = (p_next - cfg.p_WE) / T
        assert np.all(np.abs(cfg.Jv_WE @ x - e_next) <= daqp.delta / T + 1e-9)
        constraint = daqp.problem.constraint
        k = constraint.k
        A, f = constraint.jacobian(cfg), constraint.residual(cfg)
        if level == "velocity":
            np.testing.assert_allclose(A @ x[:k], -constraint.gain * f, atol=1e-9)
        else:  # f + T A x + (T^2 / 2) x' F x = 0 to the row's tolerance
            dA = constraint.jacobian_derivative(cfg)[:, :, :k]
            F = 0.5 * (dA + dA.transpose(0, 2, 1))
            xk = x[:k]
            model = f + T * A @ xk + 0.5 * T * T * ((F @ xk) @ xk)
            assert np.all(np.abs(model) <= SECOND_ORDER_TOLERANCE + 1e-12)
        # Clarabel (interior point, 1e-8 gaps) is the tight reference; daqp (an
        # active set, exact at its vertex) may beat it by Clarabel's gap.
        f_daqp = objective(daqp, theta, x)
        f_clarabel = objective(daqp, theta, results["clarabel"].theta_dot)
        f_osqp = objective(daqp, theta, results["osqp"].theta_dot)
        assert f_daqp <= f_clarabel + 1e-6 * abs(f_clarabel) + 1e-9
        assert f_daqp <= f_osqp + 1e-6 * abs(f_osqp) + 1e-9
        if level == "velocity":
            assert f_daqp == pytest.approx(f_clarabel, rel=1e-5, abs=1e-7)


def test_daqp_needs_a_positive_regulariser(problem):
    assert QpController(problem, 0.01, qp_solver="daqp").qp_solver == "daqp"
    with pytest.raises(ValidationError, match="regularization"):
        QpController(problem, 0.01, qp_solver="daqp", regularization=0.0)
