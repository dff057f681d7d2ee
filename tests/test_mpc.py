"""The receding-horizon law (laws/mpc.py) and its Drake shell (systems/controllers/mpc.py).

The law is called without Drake's systems framework; its steps are checked against
an independent statement of the same program (the horizon program of
``horizon/program.py`` built here from the scenario's task) and against the shell.
Feasibility and the comparison with the horizon optimum are in test_optimal.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.program import WindowProgram
from drake_constrained.horizon.task import HorizonTask
from drake_constrained.laws.mpc import MpcLaw, preview
from drake_constrained.laws.problem import ControlProblem, StepStatus
from drake_constrained.maths.path import PaperPath
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario
from drake_constrained.systems.controllers import make_controller


def _controller(alpha: float = 0.5, horizon: int = 3):
    scenario = load_scenario(
        "case1",
        {"controller.kind": "mpc", "controller.alpha": alpha, "controller.horizon": horizon},
    )
    problem = ControlProblem.create(load_arm(scenario.robot), scenario.constraint, scenario.q0)
    return scenario, make_controller(problem, scenario.period, scenario.controller)


def _inputs(scenario, controller, t: float = 0.0):
    path = PaperPath.from_settings(
        scenario.trajectory, controller.problem.kinematics.at(scenario.q0).p_WE
    )
    p_d, p_d_dot = path.evaluate(t)
    return p_d, p_d_dot, path.evaluate(t + scenario.period)[0]


def test_the_shell_runs_the_law_and_the_law_solves_the_horizon_program():
    scenario, controller = _controller()
    assert isinstance(controller.law, MpcLaw)
    theta = np.array(scenario.q0, dtype=float)
    p_d, p_d_dot, p_d_next = _inputs(scenario, controller)
    result = controller.compute(0.0, theta, p_d, p_d_dot, p_d_next)
    assert result.status == StepStatus.OK
    same = controller.law.step(theta, p_d, p_d_dot, p_d_next)
    assert np.array_equal(result.theta_dot, same.theta_dot)
    # The same program stated from the scenario's task (not from the step problem).
    T, H = scenario.period, 3
    task = HorizonTask.from_scenario(scenario)
    task = HorizonTask(
        task.problem,
        T,
        preview(p_d, p_d_dot, p_d_next, T, H),
        task.alpha,
        task.weights,
        task.delta,
        task.speed,
        task.kink_branch,
        task.objective_scale,
    )
    guess = np.repeat(theta[None, :], H + 1, axis=0)
    x, _ = WindowProgram(task, guess, 1, H).solve("snopt")
    assert np.array_equal(result.theta_dot, (x[0] - theta) / T)


def test_set_gain_moves_alpha_as_a_controller_built_with_it():
    """OptimiserSystem.set_gain (the tuning sliders) reaches the law: the next step
    equals that of a controller built at the new alpha, bit for bit, and differs
    from the old alpha's."""
    scenario, controller = _controller(alpha=0.5)
    _, other = _controller(alpha=0.1)
    theta = np.array(scenario.q0, dtype=float)
    inputs = _inputs(scenario, controller)
    before = controller.compute(0.0, theta, *inputs).theta_dot
    controller.set_gain("alpha", 0.1)
    assert controller.alpha == 0.1 and controller.weights == other.weights
    after = controller.compute(0.0, theta, *inputs).theta_dot
    assert np.array_equal(after, other.compute(0.0, theta, *inputs).theta_dot)
    assert not np.array_equal(after, before)
    with pytest.raises(ValidationError, match="alpha"):
        controller.set_gain("alpha", 1.5)


def test_predict_servo_reaches_the_law():
    _, controller = _controller()
    controller.predict_servo(100.0, 1e-3)
    assert controller.law.step_problem.box.lead == pytest.approx(controller.servo_lag.lead)
    assert controller.law.step_problem.box.lead > 0


def test_a_theta_outside_its_limits_falls_back_inside_the_box():
    scenario, controller = _controller()
    arm = controller.problem.arm
    theta = np.array(scenario.q0, dtype=float)
    theta[0] = arm.q_upper[0] + 1.0  # the joint-limit box is empty there
    result = controller.compute(0.0, theta, *_inputs(scenario, controller))
    assert result.status == StepStatus.FALLBACK and result.solver_code == 0
    lower, upper, empty = controller.step_problem.box.bounds(theta)
    assert empty
    assert np.all(result.theta_dot >= lower) and np.all(result.theta_dot <= upper)


@pytest.mark.parametrize(
    "settings, field",
    [({"horizon": 0}, "controller.horizon"), ({"solver": "osqp"}, "solver")],
)
def test_bad_settings_name_their_field(settings, field):
    scenario, controller = _controller()
    with pytest.raises(ValidationError, match=field):
        MpcLaw(
            controller.step_problem,
            horizon=settings.get("horizon", 2),
            solver=settings.get("solver", "snopt"),
            K_p=controller.K_p,
            first_step=controller.law._first_step,
        )
