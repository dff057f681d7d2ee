"""The horizon-optimal trajectory (studies/optimal.py), its replay and the command.

Feasibility is checked on the replay's own logs (the monitor's p_e and f, the
commands the loop applied), not on the optimiser's report; optimality against the
SQP run and against a second solver; gradients against finite differences.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from drake_constrained.cli import run
from drake_constrained.errors import ValidationError
from drake_constrained.horizon.optimiser import optimise
from drake_constrained.horizon.program import WindowProgram, window_bounds
from drake_constrained.horizon.starts import reconfigured_start
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies import optimal
from drake_constrained.studies.bound import best_in_slice, decoupled_bound
from drake_constrained.systems.replay import TrajectoryReplay


def _scenario(case: str = "case1", alpha: float = 0.5, duration: float = 0.3, **more):
    return load_scenario(
        case, {"controller.kind": "sqp", "controller.alpha": alpha, "duration": duration, **more}
    )


@pytest.fixture(scope="module")
def solved():
    """case II (corners) at alpha = 0.5 over 0.4 s, from the SQP run."""
    return optimal.solve_scenario(_scenario("case2", 0.5, 0.4))


def test_replay_is_feasible_on_the_full_grid(solved):
    r, s = solved.result, solved.result.summary
    delta = r.scenario.controller.delta
    assert np.abs(r.p_e - r.p_d).max() <= delta * (1 + 1e-6)
    assert np.abs(r.f).max() <= 1e-6
    bound = r.scenario.controller.velocity_bound
    assert np.abs(r.theta_dot_d).max() <= bound * (1 + 1e-6)
    arm = solved.task.problem.arm
    assert np.all(r.theta >= arm.q_lower) and np.all(r.theta <= arm.q_upper)
    # The replay reproduces the optimiser's trajectory, so its W is the objective.
    assert np.abs(r.theta - solved.solution.theta).max() < 1e-12
    J = 0.5 * s.W_k + 0.5 * s.W_r
    assert J == pytest.approx(s.study["objective"], rel=1e-12)
    assert s.study["feasibility"]["ok"] and s.study["solver_status"] == "converged"


def test_optimum_is_at_least_the_sqp(solved):
    s = solved.result.summary
    sqp = solved.sqp.summary
    # The SQP's own J from its own logs (the monitor's w_k, w_r).
    J_sqp = 0.5 * sqp.W_k + 0.5 * sqp.W_r
    assert s.study["sqp_objective"] == pytest.approx(J_sqp, rel=1e-12)
    assert s.study["objective"] >= J_sqp * (1 - 1e-9)
    assert s.study["gain_over_sqp"] == pytest.approx((s.study["objective"] - J_sqp) / J_sqp)


def test_snopt_and_ipopt_reach_the_same_optimum():
    """An independent check of optimality: two solvers, two starts."""
    scenario = _scenario("case1", 0.5, 0.2)
    task = HorizonTask.from_scenario(scenario)
    sqp = simulate(scenario=scenario)
    kinematic = simulate(scenario=scenario.with_overrides({"controller.kind": "kinematic"}))
    by_ipopt = optimise(task, kinematic.theta, solver="ipopt")
    by_snopt = optimise(task, sqp.theta, solver="snopt")
    assert by_ipopt.feasibility.ok and by_snopt.feasibility.ok
    assert by_snopt.objective == pytest.approx(by_ipopt.objective, rel=1e-8)
    assert by_ipopt.objective >= objective(task, sqp.theta) * (1 - 1e-9)


def test_windows_reach_the_full_horizon_optimum():
    scenario = _scenario("case1", 1.0, 0.3)
    task = HorizonTask.from_scenario(scenario)
    start = simulate(scenario=scenario).theta
    full = optimise(task, start)
    windows = optimise(task, start, window=12, overlap=4)
    assert windows.windows > 3 and windows.feasibility.ok
    assert windows.objective == pytest.approx(full.objective, rel=1e-7)


def test_window_bounds_cover_every_knot_once_at_least():
    bounds = window_bounds(100, 30, 10)
    covered = set()
    for first, last in bounds:
        assert last - first + 1 <= 30
        covered |= set(range(first, last + 1))
    assert covered == set(range(1, 101)) and bounds[-1][1] == 100
    assert window_bounds(100, 200, 10) == [(1, 100)]


@pytest.mark.parametrize(
    "case, kind, load",
    [("case1", "plane", False), ("case1", "body", False), ("case1", "plane", True)],
)
def test_program_gradients_match_finite_differences(case, kind, load):
    """Every binding's AutoDiff gradient against central differences of its values
    (with ``load``: gravity's torque on the limited actuators in each knot's rows,
    as the families' slices behind the servo have it)."""
    scenario = _scenario(case, 0.7, 0.05, **{"constraint.kind": kind})
    task = HorizonTask.from_scenario(scenario)
    theta = simulate(scenario=scenario).theta.copy()
    rng = np.random.default_rng(1)
    theta[1:] += rng.uniform(-0.05, 0.05, theta[1:].shape)
    slice_load = None
    if load:
        from drake_constrained.horizon.families import SliceLoad
        from drake_constrained.laws.servo_torque import ServoTorque

        torque = ServoTorque(task.problem.arm, 100.0, 1e-3)
        bound = 0.95 * torque.limits
        slice_load = SliceLoad(torque.gravity_and_derivative, bound)
    program = WindowProgram(task, theta, 2, 4, load=slice_load)  # fixed knots on both sides
    prog = program.program
    if load:
        rows = [
            b for b in prog.generic_constraints() if "tube_f" in b.evaluator().get_description()
        ]
        r, m = slice_load.bound.size, task.problem.constraint.m
        assert rows and all(b.evaluator().num_constraints() == 3 + m + r for b in rows)
        np.testing.assert_array_equal(rows[0].evaluator().upper_bound()[3 + m :], bound)
    bindings = list(prog.GetAllCosts()) + list(prog.generic_constraints())
    assert len(bindings) >= 6
    # Variable id -> its value in the window (knots 2..4, row-major like X).
    values = {
        v.get_id(): q for v, q in zip(program.X.reshape(-1), theta[2:5].reshape(-1), strict=True)
    }
    for binding in bindings:
        x = np.array([values[v.get_id()] for v in binding.variables()])
        evaluator = binding.evaluator()
        ad = np.atleast_1d(evaluator.Eval(InitializeAutoDiff(x)))
        gradient = ExtractGradient(ad)
        value = ExtractValue(ad).reshape(-1)
        assert value == pytest.approx(np.atleast_1d(evaluator.Eval(x)), rel=1e-12, abs=1e-15)
        h = 1e-6
        numeric = np.column_stack(
            [
                (
                    np.atleast_1d(evaluator.Eval(x + h * e))
                    - np.atleast_1d(evaluator.Eval(x - h * e))
                )
                / (2 * h)
                for e in np.eye(x.size)
            ]
        )
        scale = max(1.0, np.abs(numeric).max())
        assert gradient == pytest.approx(numeric, rel=1e-5, abs=1e-7 * scale)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_compiled_knots_are_drakes_kinematics_and_the_numpy_indices(alpha):
    """The horizon program's compiled knot evaluation (the chain's, for ``plane``
    and ``point``) against Drake's kinematics and evaluate_indices on random
    configurations; a constraint whose directions are not fixed in W keeps Drake's."""
    from drake_constrained.horizon.program import _KnotCache, knot_terms

    task = HorizonTask.from_scenario(_scenario("case1", alpha, 0.05))
    compiled, drake = _KnotCache(knot_terms(task)), _KnotCache()
    assert compiled.terms is not None
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = task.q0 + rng.normal(0.0, 0.6, task.q0.size)
        a, b = compiled.at(task, 1, q), drake.at(task, 1, q)
        assert a.cfg is None and b.cfg is not None
        np.testing.assert_allclose(a.p_WE, b.p_WE, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.Jv_WE, b.Jv_WE, rtol=0, atol=1e-13)
        np.testing.assert_allclose(a.f, b.f, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.A, b.A, rtol=0, atol=1e-13)
        assert a.value == pytest.approx(b.value, rel=1e-11, abs=1e-16)
        np.testing.assert_allclose(a.grad, b.grad, rtol=1e-9, atol=1e-12 * np.abs(b.grad).max())
    rcm = HorizonTask.from_scenario(_scenario("case1", alpha, 0.05, **{"constraint.kind": "rcm"}))
    assert knot_terms(rcm) is None


def test_replay_of_an_sqp_run_gives_its_summary():
    """The replay source through the same diagram: an SQP run replayed has the SQP's W."""
    scenario = _scenario("case2", 0.3, 0.3)
    sqp = simulate(scenario=scenario)
    replay = simulate(
        scenario=scenario,
        controller_factory=lambda problem, T: TrajectoryReplay(problem, T, sqp.theta),
    )
    assert np.abs(replay.theta - sqp.theta).max() < 1e-13
    for key in ("W_k", "W_r", "tracking_error_max_m", "constraint_violation_max"):
        ours, theirs = getattr(replay.summary, key), getattr(sqp.summary, key)
        assert ours == pytest.approx(theirs, rel=1e-9, abs=1e-15)


def test_checkpoint_is_written_atomically_and_resumed(tmp_path, capsys, monkeypatch):
    out = tmp_path / "opt"
    argv = [
        "optimal",
        "--scenario",
        "case1",
        "--alpha",
        "1",
        "--duration",
        "0.3",
        "--search",
        "local",
        "--window",
        "10",
        "--out",
        str(out),
        "--no-plots",
    ]
    seen = []

    # Interrupt the first solve after its second checkpoint.
    import drake_constrained.results as results

    original = results.write_npz

    def interrupting(path, arrays):
        written = original(path, arrays)
        seen.append(float(arrays["objective"]))
        if len(seen) == 2:
            raise KeyboardInterrupt
        return written

    monkeypatch.setattr(results, "write_npz", interrupting)
    assert run(argv) == 130
    monkeypatch.setattr(results, "write_npz", original)
    with np.load(out / "checkpoint.npz") as saved:
        theta, J = saved["theta"], float(saved["objective"])
    assert J == seen[-1] and seen[1] >= seen[0]
    scenario = _scenario("case1", 1.0, 0.3)
    task = HorizonTask.from_scenario(scenario)
    assert check_feasibility(task, theta).ok  # the best so far is feasible
    assert objective(task, theta) == pytest.approx(J, rel=1e-12)
    assert not list(out.glob(".*.tmp"))  # no half-written file left behind
    capsys.readouterr()
    assert run(argv) == 0
    assert "resuming from" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["objective"] >= J


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--alpha", "1.5"], "controller.alpha"),
        (["--alpha", "-0.1"], "controller.alpha"),
        (["--duration", "1", "--horizon", "2"], "horizon"),
        (
            [
                "--duration",
                "0.2",
                "--set",
                "controller.delta=0.000001",
                "--set",
                "controller.velocity_bound=0.001",
            ],
            "controller.delta",
        ),
        (["--duration", "0.2", "--internal-loop", "dynamic"], "internal_loop.kind"),
    ],
)
def test_bad_input_one_line_exit_2(tmp_path, capsys, argv, field):
    code = run(
        [
            "optimal",
            "--scenario",
            "case1",
            "--out",
            str(tmp_path / "x"),
            "--no-plots",
            "--quiet",
            *argv,
        ]
    )
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err
    assert not (tmp_path / "x" / "summary.json").exists()


@pytest.mark.long
@pytest.mark.parametrize("case", ["case1", "case2"])
def test_forty_seconds_optimum_is_feasible_and_at_least_the_sqp(case):
    done = optimal.solve_scenario(_scenario(case, 0.5, 40.0), window=400, time_limit=1800)
    s = done.result.summary
    assert s.study["feasibility"]["ok"]
    assert s.study["objective"] >= s.study["sqp_objective"] * (1 - 1e-9)


def test_pareto_methods_optimal_adds_the_optimum_and_its_gap(tmp_path, capsys):
    from drake_constrained.studies.report import _optimal_section

    out = tmp_path / "front"
    code = run(
        [
            "pareto",
            "--scenario",
            "case1",
            "--duration",
            "0.3",
            "--alphas",
            "2",
            "--methods",
            "sqp,kinematic,optimal",
            "--optimal-alphas",
            "0,1",
            "--workers",
            "1",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    summary = json.loads((out / "pareto.json").read_text())
    sqp = {e["alpha"]: e for e in summary["runs"]}
    optimum = summary["optimal"]
    assert [e["alpha"] for e in optimum] == [0.0, 1.0]
    for entry in optimum:
        # The SQP inside the optimal run is the sweep's SQP run of the same alpha.
        assert entry["sqp_W_k"] == pytest.approx(sqp[entry["alpha"]]["W_k"], rel=1e-12)
        assert entry["gain_over_sqp"] >= -1e-9 and entry["same_task"]
        J = entry["alpha"] * entry["W_k"] + (1 - entry["alpha"]) * entry["W_r"]
        assert J == pytest.approx(entry["objective"], rel=1e-12)
        # The global search by default, with its bound above what it found.
        assert entry["search"] == "global"
        assert entry["upper_bound"] >= entry["objective"]
        assert entry["gap_to_bound"] == pytest.approx(1 - J / entry["upper_bound"])
    gaps = json.loads((out / "comparison.json").read_text())["sqp_vs_optimal"]
    assert len(gaps) == 2
    for gap in gaps:
        # Which greedy points the optimum dominates, checked here from the points.
        point = np.array([gap["optimal_W_k"], gap["optimal_W_r"]])
        beaten = [
            e["alpha"]
            for e in summary["runs"]
            if np.all(point >= [e["W_k"], e["W_r"]]) and np.any(point > [e["W_k"], e["W_r"]])
        ]
        listed = any(d.startswith("SQP") for d in gap["dominates"])
        assert listed == bool(beaten)
    markdown = (out / "comparison.md").read_text()
    assert "SQP against the horizon optimum" in markdown and "gap to bound" in markdown
    scenario = load_scenario("case1", {"duration": 0.3})
    section = "\n".join(_optimal_section({"summary": summary, "scenario": scenario}))
    assert "Share of the achievable" in section
    # No per-step method beats the optimum: every share <= 1 (to solver tolerance).
    table = section.split("Share of the achievable")[1].splitlines()[4:]
    rows = [[cell.strip() for cell in line.split("|")[1:-1]] for line in table if line]
    assert [row[0] for row in rows] == ["0", "1"]
    for row in rows:
        sqp_share, kinematic_share = float(row[1]), float(row[3])
        assert 1 - 1e-5 <= sqp_share <= 1 + 1e-9
        assert kinematic_share <= 1 + 1e-9


def test_decoupled_bound_is_above_the_optimum():
    """Dropping the speed rows relaxes the program: its value bounds the optimum."""
    scenario = _scenario("case1", 0.5, 0.2)
    task = HorizonTask.from_scenario(scenario)
    sqp = simulate(scenario=scenario).theta
    best = optimise(task, sqp)
    bound = decoupled_bound(task, sqp, samples=2, restarts=3)
    assert bound.objective >= best.objective * (1 - 1e-9)
    # Every knot's slice maximum is at least the SQP's value there.
    assert np.all(bound.per_knot >= bound.reference_per_knot * (1 - 1e-9))


def test_reconfigured_start_is_feasible_and_heads_for_its_target():
    scenario = _scenario("case1", 0.5, 0.3)
    task = HorizonTask.from_scenario(scenario)
    sqp = simulate(scenario=scenario).theta
    target = best_in_slice(task, sqp, 30, restarts=8)
    start = reconfigured_start(task, target)
    assert check_feasibility(task, start).ok
    before = np.linalg.norm(task.q0 - target)
    after = np.linalg.norm(start[-1] - target)
    assert after < before - 0.9 * 0.3 * 0.5  # most of 0.3 s at 0.5 rad/s on some joint


def test_reproduce_optimal_adds_the_gap_table_to_the_report(tmp_path):
    out = tmp_path / "reproduce"
    code = run(
        [
            "reproduce",
            "--alphas",
            "2",
            "--set",
            "duration=0.3",
            "--optimal",
            "--workers",
            "2",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    report = (out / "report.md").read_text()
    assert report.count("### The horizon optimum") == 2
    assert report.count("Share of the achievable") == 2
    for case in ("case1", "case2"):
        summary = json.loads((out / case / "pareto.json").read_text())
        # The paper's grid, 0, 0.1, ..., 1 (issue 21), to the digit.
        assert [e["alpha"] for e in summary["optimal"]] == [i / 10 for i in range(11)]
        assert all(e["gain_over_sqp"] >= -1e-9 for e in summary["optimal"])


@pytest.mark.parametrize("horizon", [1, 4])
def test_mpc_is_feasible_and_below_the_horizon_optimum(horizon):
    scenario = _scenario("case1", 0.5, 0.2)
    mpc = simulate(
        scenario=scenario.with_overrides({"controller.kind": "mpc", "controller.horizon": horizon})
    )
    delta = scenario.controller.delta
    assert np.abs(mpc.p_e - mpc.p_d).max() <= delta * (1 + 1e-6)
    assert np.abs(mpc.f).max() <= 1e-6
    assert np.abs(mpc.theta_dot_d).max() <= scenario.controller.velocity_bound * (1 + 1e-6)
    assert mpc.summary.solver_failures == 0
    task = HorizonTask.from_scenario(scenario)
    best = optimise(task, simulate(scenario=scenario).theta)
    J = 0.5 * mpc.summary.W_k + 0.5 * mpc.summary.W_r
    assert J <= best.objective * (1 + 1e-9)  # a per-step method never beats the optimum
    sqp = simulate(scenario=scenario).summary
    assert J >= (0.5 * sqp.W_k + 0.5 * sqp.W_r) * (1 - 1e-5)


def test_mpc_horizon_is_validated():
    with pytest.raises(ValidationError, match="controller.horizon"):
        load_scenario("case1", {"controller.horizon": 0})
