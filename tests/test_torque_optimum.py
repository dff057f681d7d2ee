"""The torque-feasible horizon optimum (horizon/torque.py, ``optimal --torque``).

The rows are checked against Drake's double plant (``CalcGravityGeneralizedForces``,
``CalcInverseDynamics``) and the per-step code's own request
(:meth:`ServoTorque.request`), their gradients against central differences; the
optimum of a short window against the kinematic one on the same window.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.multibody.tree import MultibodyForces

from drake_constrained.cli import run
from drake_constrained.errors import ValidationError
from drake_constrained.horizon.optimiser import optimise
from drake_constrained.horizon.program import WindowProgram
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective
from drake_constrained.horizon.torque import KnotTorque, TorqueRows
from drake_constrained.laws.servo_torque import GRAVITY_MARGIN, TORQUE_MARGIN, ServoTorque
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies.search_polish import polish

GAIN, DT, T = 100.0, 0.001, 0.01


@pytest.fixture(scope="module")
def arm():
    return load_arm(load_scenario("case1").robot)


@pytest.fixture(scope="module")
def rows(arm):
    return TorqueRows(arm, KnotTorque("servo", GAIN, DT), T)


def _knots(arm, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(0.3 * arm.q_lower, 0.3 * arm.q_upper)
    return q - T * rng.uniform(-0.5, 0.5, q.size), q, q + T * rng.uniform(-0.5, 0.5, q.size)


def _drake(arm, q, v, vd):
    """(-B^+ tau_g, B^+ (ID(q, v, vd) - tau_g)) [N m] from Drake's double plant."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    plant.SetVelocities(context, v)
    tau_g = plant.CalcGravityGeneralizedForces(context)
    tau = plant.CalcInverseDynamics(context, vd, MultibodyForces(plant)) - tau_g
    B = np.linalg.pinv(plant.MakeActuationMatrix())
    return -(B @ tau_g), B @ tau


def test_rows_are_drakes_gravity_and_inverse_dynamics(arm, rows):
    r = (1 - GAIN * DT) ** (T / DT)
    for seed in range(3):
        before, q, after = _knots(arm, seed)
        u, u_prev = (after - q) / T, (q - before) / T
        vd = GAIN * (u - u_prev) / (1 - r)
        g, tau = _drake(arm, q, u_prev, vd)
        limits = rows.limits
        assert rows.gravity(q)[0] == pytest.approx(g / ((1 - GRAVITY_MARGIN) * limits), abs=1e-12)
        value = rows.request(before, q, after)[0]
        assert value == pytest.approx(tau / ((1 - TORQUE_MARGIN) * limits), rel=1e-9, abs=1e-12)
        # The per-step code's request for the same state and servo error (its tau_1).
        servo = ServoTorque(arm, GAIN, DT)
        assert servo.request(q, u_prev, u_prev + vd / GAIN) == pytest.approx(tau, rel=1e-9)
        # From rest: v = 0 and the error is the whole first command.
        _, tau0 = _drake(arm, q, np.zeros(arm.n), GAIN * u / (1 - r))
        assert rows.request(None, q, after)[0] * (1 - TORQUE_MARGIN) * limits == pytest.approx(
            tau0, rel=1e-9, abs=1e-9
        )


def _central(f, x, h=1e-6):
    return np.column_stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])


def test_row_gradients_match_finite_differences(arm, rows):
    n = arm.n
    before, q, after = _knots(arm, 5)
    _, dg = rows.gravity(q)
    assert dg == pytest.approx(_central(lambda x: rows.gravity(x)[0], q), rel=1e-6, abs=1e-8)
    x = np.concatenate([before, q, after])
    _, dr = rows.request(before, q, after)
    numeric = _central(lambda x: rows.request(x[:n], x[n : 2 * n], x[2 * n :])[0], x)
    assert dr == pytest.approx(numeric, rel=1e-6, abs=1e-6 * np.abs(numeric).max())
    _, dr0 = rows.request(None, q, after)
    numeric0 = _central(lambda y: rows.request(None, y[:n], y[n:])[0], np.concatenate([q, after]))
    assert not dr0[:, :n].any()
    assert dr0[:, n:] == pytest.approx(numeric0, rel=1e-6, abs=1e-6 * np.abs(numeric0).max())


def _task(duration, torque="servo", scale=1.0, alpha=0.5):
    scenario = load_scenario(
        "case1",
        {
            "controller.kind": "sqp",
            "controller.alpha": alpha,
            "duration": duration,
            "internal_loop.effort_limit_scale": scale,
        },
    )
    return scenario, HorizonTask.from_scenario(scenario, torque=torque)


def test_window_program_torque_gradients_match_finite_differences():
    """Every torque binding of a window with fixed knots on both sides."""
    scenario, task = _task(0.05)
    theta = simulate(scenario=scenario).theta.copy()
    theta[1:] += np.random.default_rng(2).uniform(-0.01, 0.01, theta[1:].shape)
    program = WindowProgram(task, theta, 2, 4)
    bindings = [
        b
        for b in program.program.generic_constraints()
        if b.evaluator().get_description().startswith(("gravity", "request"))
    ]
    # gravity at knots 2..4; requests of the commands 1..4 (each couples three knots)
    assert len(bindings) == 3 + 4
    values = {
        v.get_id(): q for v, q in zip(program.X.reshape(-1), theta[2:5].reshape(-1), strict=True)
    }
    for binding in bindings:
        x = np.array([values[v.get_id()] for v in binding.variables()])
        evaluator = binding.evaluator()
        ad = evaluator.Eval(InitializeAutoDiff(x))
        assert ExtractValue(ad).reshape(-1) == pytest.approx(evaluator.Eval(x), rel=1e-12)
        numeric = _central(lambda y, e=evaluator: np.asarray(e.Eval(y)), x)
        assert ExtractGradient(ad) == pytest.approx(
            numeric, rel=1e-5, abs=1e-7 * max(1.0, np.abs(numeric).max())
        )


def test_short_window_kinematic_optimum_breaks_gravity_torque_optimum_keeps_it():
    """0.3 s of case I at alpha = 1 (the optimum climbs w_k into more of gravity's
    load on s1): with the effort limits scaled so that gravity's bound lies between
    theta(0)'s load and the load on the kinematic optimum, that optimum breaks it and
    the torque-feasible one keeps it, every other row too."""
    duration = 0.3
    scenario, plain = _task(duration, torque="off", alpha=1.0)
    kinematic = optimise(plain, simulate(scenario=scenario).theta)
    assert kinematic.feasibility.ok
    one = TorqueRows(plain.problem.arm, KnotTorque("gravity", GAIN, DT), T)
    loads = np.array([np.abs(one.gravity(q)[0]).max() for q in kinematic.theta])
    assert loads.max() > loads[0]  # the optimum heads for more load
    scale = 0.5 * (loads[0] + loads.max())  # the gravity ratio at scale s is load / s
    _, task = _task(duration, torque="gravity", scale=scale, alpha=1.0)
    assert check_feasibility(task, kinematic.theta).gravity > 1.0
    assert not check_feasibility(task, kinematic.theta).ok
    solution = optimise(task, kinematic.theta)
    f = check_feasibility(task, solution.theta)
    assert f.ok and f.gravity <= 1 + 1e-6
    # Independently of the rows: Drake's gravity on the scaled limits, every knot.
    arm = task.problem.arm
    bound = (1 - GRAVITY_MARGIN) * scale * one.limits
    for q in solution.theta[1:]:
        g, _ = _drake(arm, q, np.zeros(arm.n), np.zeros(arm.n))
        assert np.all(np.abs(g) <= bound * (1 + 1e-6))
    assert objective(task, solution.theta) <= kinematic.objective * (1 + 1e-9)


def test_short_window_servo_rows_hold_the_request_where_the_sqp_breaks_it():
    """From rest the SQP's first command asks for more than s1's limit behind the
    servo; the torque-feasible optimum's requests stay within the limits (Drake's
    inverse dynamics on its knots), and its tube, plane, speeds and limits hold."""
    scenario, task = _task(0.2)
    sqp = simulate(scenario=scenario)
    assert check_feasibility(task, sqp.theta).request > 1.0
    solution = optimise(task, sqp.theta)
    assert solution.feasibility.ok
    arm, theta = task.problem.arm, solution.theta
    r = (1 - GAIN * DT) ** (T / DT)
    limits = TorqueRows(arm, task.torque, T).limits
    for k in range(len(theta) - 1):
        u = (theta[k + 1] - theta[k]) / T
        u_prev = (theta[k] - theta[k - 1]) / T if k else np.zeros(arm.n)
        _, tau = _drake(arm, theta[k], u_prev, GAIN * (u - u_prev) / (1 - r))
        assert np.all(np.abs(tau) <= (1 - TORQUE_MARGIN) * limits * (1 + 1e-6))
    assert objective(task, theta) <= objective(dataclasses.replace(task, torque=None), theta)


def test_polish_keeps_the_requests_at_its_windows_junctions():
    """A window's knots are read by the commands one knot outside it: the program
    holds the request of command last + 1 and the polish checks the junctions that
    far. 0.4 s of case I at alpha = 1, 16-knot windows: the polish used to accept a
    window whose next command asked 1.21 of its bound."""
    scenario, task = _task(0.4, alpha=1.0)
    start = optimise(task, simulate(scenario=scenario).theta, window=40)
    assert start.feasibility.ok
    program = WindowProgram(task, start.theta, 10, 20).program
    names = {c.evaluator().get_description() for c in program.GetAllConstraints()}
    assert {"request_9", "request_21"} <= names and "request_22" not in names
    solution = polish(task, start.theta, window=16, max_sweeps=3)
    assert check_feasibility(task, solution.theta).ok
    assert solution.objective >= start.objective


def test_without_gravity_rows_only_the_request_binds(arm):
    """``gravity_margin=None`` (experiments/torque_continuation.py's ``request``
    levels): no gravity rows in a window, gravity read against the limits themselves,
    the request's rows as with them; a margin of 0 reads gravity against the limits
    (Drake's double plant) and the bad margins are refused."""
    scenario, task = _task(0.05)
    theta = simulate(scenario=scenario).theta
    model = dataclasses.replace(task.torque, gravity_margin=None)
    bare = dataclasses.replace(task, torque=model)

    def rows_named(t, prefix):
        program = WindowProgram(t, theta, 1, t.N).program
        return sum(
            c.evaluator().get_description().startswith(prefix) for c in program.GetAllConstraints()
        )

    assert rows_named(task, "gravity_") == task.N and rows_named(bare, "gravity_") == 0
    assert rows_named(bare, "request_") == rows_named(task, "request_") > 0
    with_rows, without = check_feasibility(task, theta), check_feasibility(bare, theta)
    assert with_rows.gravity > 0 and without.gravity == 0.0
    assert without.request == with_rows.request
    at_limit = TorqueRows(arm, KnotTorque("servo", GAIN, DT, gravity_margin=0.0), T)
    for seed in range(2):
        q = _knots(arm, seed)[1]
        g, _ = _drake(arm, q, np.zeros(arm.n), np.zeros(arm.n))
        assert at_limit.gravity(q)[0] == pytest.approx(g / at_limit.limits, abs=1e-12)
    for kind, margin in (("gravity", None), ("servo", 1.0), ("servo", -0.1)):
        with pytest.raises(ValidationError, match="gravity_margin"):
            KnotTorque(kind, GAIN, DT, gravity_margin=margin)


def test_the_loops_gravity_margin_reaches_every_gravity_row(arm):
    """``internal_loop.gravity_margin``: the per-step SQP's gravity rows, its family
    search's slices and the horizon program's knots all read it (default 0.05)."""
    from drake_constrained.simulation import build_diagram
    from drake_constrained.systems.controllers.reconfigure_plan import gravity_load

    overrides = {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "internal_loop.kind": "dynamic",
        "duration": 0.1,
    }
    for margin in (0.05, 0.01):
        scenario = load_scenario("case1", {**overrides, "internal_loop.gravity_margin": margin})
        torque = build_diagram(scenario).wiring.controller.law.servo_torque
        assert torque.gravity_margin == margin
        assert gravity_load(torque).bound == pytest.approx((1 - margin) * torque.limits)
        model = HorizonTask.from_scenario(scenario, torque="servo").torque
        rows = TorqueRows(arm, model, T)
        assert rows.gravity_bound == pytest.approx((1 - margin) * rows.limits)


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--torque", "all"], "--torque"),
        (["--torque", "servo", "--internal-loop", "dynamic-python"], "internal_loop.kind"),
        (["--torque", "servo", "--set", "internal_loop.servo_gain=-1"], "servo_gain"),
        (["--torque", "servo", "--set", "internal_loop.gravity_margin=1"], "gravity_margin"),
    ],
)
def test_bad_torque_settings_one_line_exit_2(tmp_path, capsys, argv, field):
    code = run(
        ["optimal", "--scenario", "case1", "--duration", "0.2", "--search", "local"]
        + ["--out", str(tmp_path / "x"), "--no-plots", "--quiet", *argv]
    )
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err
    assert not (tmp_path / "x" / "summary.json").exists()


@pytest.mark.long
@pytest.mark.parametrize("case", ["case1", "case2"])
def test_ten_seconds_torque_optimum_keeps_every_row(case):
    """10 s from the SQP run (infeasible for the request rows from rest), windows of
    400 knots: feasible on the full grid, the rows checked again through Drake's
    double plant at every knot, J below the kinematic program's bound."""
    from drake_constrained.studies import optimal

    scenario = load_scenario(
        case, {"controller.kind": "sqp", "controller.alpha": 0.5, "duration": 10.0}
    )
    done = optimal.solve_scenario(scenario, window=400, time_limit=1800, torque="servo")
    s = done.result.summary
    assert s.study["feasibility"]["ok"] and s.study["torque"] == "servo"
    theta, arm = done.solution.theta, done.task.problem.arm
    limits = TorqueRows(arm, done.task.torque, T).limits
    r = (1 - GAIN * DT) ** (T / DT)
    for k in range(1, len(theta) - 1):
        u, u_prev = (theta[k + 1] - theta[k]) / T, (theta[k] - theta[k - 1]) / T
        g, tau = _drake(arm, theta[k], u_prev, GAIN * (u - u_prev) / (1 - r))
        assert np.all(np.abs(g) <= (1 - GRAVITY_MARGIN) * limits * (1 + 1e-6))
        assert np.all(np.abs(tau) <= (1 - TORQUE_MARGIN) * limits * (1 + 1e-6))
