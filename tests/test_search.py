"""The global search of ``optimal`` (horizon/families.py, studies/search.py).

The planted case: the search is handed, as its reference, a feasible trajectory
that heads for a poor configuration (a family known to lose against the per-step
SQP run); it must find a family that beats it, and come back to at least the SQP's
J, which it never saw. Feasibility is checked on the replay's own logs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from drake_constrained.cli import run
from drake_constrained.horizon import families, starts
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies import bound, search


def _setup(duration: float = 1.0, alpha: float = 0.5):
    scenario = load_scenario(
        "case1", {"controller.kind": "sqp", "controller.alpha": alpha, "duration": duration}
    )
    return scenario, HorizonTask.from_scenario(scenario), simulate(scenario=scenario).theta


def _poor_reference(task, sqp):
    """A feasible trajectory towards the configuration of least g found among a few
    random slice points (the family the search is planted in)."""
    arm = task.problem.arm
    rng = np.random.default_rng(7)
    worst, worst_J = None, np.inf
    for _ in range(4):
        target = arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower)
        family = families.Family(
            "poor", np.array([1]), target[None, :], np.array([np.nan]), 0.0, []
        )
        theta = starts.reconfiguring_start(
            task, sqp, family, starts.Plan(0.0, task.period), stall_steps=10**6
        )
        J = objective(task, theta)
        if check_feasibility(task, theta).ok and J < worst_J:
            worst, worst_J = theta, J
    return worst


def test_search_leaves_a_planted_losing_family():
    _, task, sqp = _setup()
    poor = _poor_reference(task, sqp)
    J_poor, J_sqp = objective(task, poor), objective(task, sqp)
    assert J_poor < 0.97 * J_sqp  # the premise: the planted family loses
    found = search.global_search(task, poor, time_limit=60, bound_samples=2, bound_restarts=2)
    best = found.solution
    assert best.feasibility.ok
    assert best.objective > J_poor * 1.02
    assert best.objective >= J_sqp * (1 - 1e-6)
    assert not found.start.startswith("global (sqp")  # not the planted family
    labels = [f["label"] for f in found.families]
    assert labels[0] == "sqp" and len(labels) >= 2
    # The bound (with the reach box) is above the best found.
    assert found.bound.objective >= best.objective


def test_families_are_distinct_and_keep_the_reference_family():
    _, task, sqp = _setup(2.0)
    found = families.find_families(task, sqp, restarts=6)
    assert found[0].label == "sqp"
    active = families.active_joints(task, sqp[::50])
    for i, a in enumerate(found):
        for b in found[i + 1 :]:
            assert families.ridge_distance(a.ridge, b.ridge, active) >= 0.1
    # The reference's family's ridge is at least the reference at its grid knots.
    g = bound.slice_values(task, sqp)
    known = np.isfinite(found[0].values)
    assert np.all(found[0].values[known] >= g[found[0].knots[known]] * (1 - 1e-7))


def test_cheap_family_search_is_fast_and_keeps_the_sqp_family():
    import time

    _, task, sqp = _setup(2.0)
    started = time.perf_counter()
    found = families.find_families(task, sqp, cheap=True)
    assert time.perf_counter() - started < 60
    assert found[0].label == "sqp" and len(found) >= 2


def test_cheap_search_from_theta0_finds_the_reconfigured_targets_family():
    """Issue 22's initialisation: the whole of case I (alpha 0.5, 40 s), theta(0)
    held as the reference. The family the ``reconfigured`` start heads for (the
    best of 30 restarts in the slice at 1 s, found independently of the families)
    is among the cheap search's, and it is the best ridge."""
    scenario = load_scenario("case1", {"controller.kind": "sqp", "controller.alpha": 0.5})
    task = HorizonTask.from_scenario(scenario)
    held = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    # Its cost is benchmarks/family_search.py's to measure, not a timed assertion:
    # the same search took 0.7-0.9 s of CPU on one machine and 2.9 s on another.
    found = families.find_families(task, held, cheap=True)
    target = bound.best_in_slice(task, held, 100)
    on = [f for f in found if np.abs(f.at(100) - target)[f.active].max() < 0.1]
    assert len(on) == 1 and on[0].label != "sqp"
    assert on[0].ridge_objective == max(f.ridge_objective for f in found)
    # ... and it pays: its ridge is > 10 % above the reference family's.
    assert on[0].ridge_objective > 1.1 * found[0].ridge_objective


def test_cheap_search_on_a_one_family_task_returns_just_sqp():
    """Planted: the joint limits cut to the SQP run's range (+- 0.1 rad), where every
    slice has one maximum; both searches return the reference's family alone, and
    its ridge is at least the SQP run at every grid knot."""
    import dataclasses

    from drake_constrained.laws.problem import ControlProblem
    from drake_constrained.maths.robot import load_arm

    scenario, _, sqp = _setup(2.0)
    arm = load_arm(scenario.robot)
    narrow = dataclasses.replace(
        arm,
        q_lower=np.maximum(arm.q_lower, sqp.min(axis=0) - 0.1),
        q_upper=np.minimum(arm.q_upper, sqp.max(axis=0) + 0.1),
    )
    task = HorizonTask.from_scenario(
        scenario, ControlProblem.create(narrow, scenario.constraint, scenario.q0)
    )
    held = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    cheap = families.find_families(task, held, cheap=True)
    assert [f.label for f in cheap] == ["sqp"]
    assert len(cheap[0].found_at) == families.CHEAP_RESTARTS  # every restart landed there
    assert [f.label for f in families.find_families(task, held)] == ["sqp"]
    g = bound.slice_values(task, sqp)
    known = np.isfinite(cheap[0].values)
    assert known.all()
    assert np.all(cheap[0].values >= g[cheap[0].knots] * (1 - 1e-6))


def test_optimal_global_writes_families_bound_and_a_feasible_replay(tmp_path, capsys):
    out = tmp_path / "opt"
    argv = [
        "optimal",
        "--scenario",
        "case1",
        "--alpha",
        "0.5",
        "--duration",
        "0.5",
        "--cheap",
        "--workers",
        "1",
        "--out",
        str(out),
        "--no-plots",
        "--quiet",
    ]
    assert run(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["search"] == "global" and s["families"][0]["label"] == "sqp"
    assert s["upper_bound"] >= s["objective"]
    assert s["gap_to_bound"] == pytest.approx(1 - s["objective"] / s["upper_bound"])
    assert s["bound"]["sampled_knots"] > 0 and s["bound"]["restarts_per_knot"] > 0
    assert s["objective"] >= s["sqp_objective"] * (1 - 1e-9)
    assert s["feasibility"]["ok"]
    timeseries = np.load(out / "timeseries.npz")
    assert np.abs(timeseries["p_e"] - timeseries["p_d"]).max() <= 1e-3 * (1 + 1e-6)
    starts = sorted((out / "starts").glob("*.npz"))
    assert starts  # each start kept: a rerun reuses them
    stamps = {p: p.stat().st_mtime_ns for p in starts}
    assert run(argv) == 0
    assert all(p.stat().st_mtime_ns == stamps[p] for p in starts)


def test_optimal_local_has_the_bound_too(tmp_path):
    out = tmp_path / "opt"
    assert (
        run(
            [
                "optimal",
                "--scenario",
                "case2",
                "--alpha",
                "1",
                "--duration",
                "0.3",
                "--search",
                "local",
                "--start",
                "sqp",
                "--out",
                str(out),
                "--no-plots",
                "--quiet",
            ]
        )
        == 0
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["search"] == "local" and s["upper_bound"] >= s["objective"] > 0
    assert 0 <= s["gap_to_bound"] < 1


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--search", "nowhere"], "--search"),
        (["--search", "global", "--start", "sqp"], "--start"),
    ],
)
def test_bad_search_one_line_exit_2(tmp_path, capsys, argv, field):
    code = run(
        [
            "optimal",
            "--scenario",
            "case1",
            "--duration",
            "0.2",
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


@pytest.mark.parametrize("name", ["panda_case1", "panda_surgery_rcm"])
def test_global_search_on_the_panda(tmp_path, name):
    """Any arm, any holonomic kind: the same command, its bound above its result."""
    out = tmp_path / name
    assert (
        run(
            [
                "optimal",
                "--scenario",
                name,
                "--alpha",
                "0.5",
                "--duration",
                "0.3",
                "--cheap",
                "--workers",
                "1",
                "--out",
                str(out),
                "--no-plots",
                "--quiet",
            ]
        )
        == 0
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["feasibility"]["ok"] and s["upper_bound"] >= s["objective"]
    assert s["objective"] >= s["sqp_objective"] * (1 - 1e-9)


def test_pareto_optimal_start_means_the_local_search():
    import argparse

    from drake_constrained.commands.pareto import optimal_options

    args = argparse.Namespace(
        optimal_horizon=None,
        optimal_window=None,
        optimal_time_limit=None,
        optimal_start="reconfigured",
        optimal_alphas=None,
    )
    assert optimal_options(args)[1] == {"start": "reconfigured", "search": "local"}
    args.optimal_start = None
    assert "search" not in optimal_options(args)[1]  # the global search by default


def test_global_search_on_a_local_dask_cluster(tmp_path):
    """--scheduler: the starts on a dask LocalCluster (2 worker processes) give the
    same result as on the process pool."""
    distributed = pytest.importorskip("dask.distributed")
    base = [
        "optimal",
        "--scenario",
        "case1",
        "--alpha",
        "0.5",
        "--duration",
        "0.5",
        "--cheap",
        "--no-plots",
        "--quiet",
    ]
    assert run([*base, "--workers", "1", "--out", str(tmp_path / "pool")]) == 0
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        assert (
            run([*base, "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "dask")])
            == 0
        )
    pool, dask = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("pool", "dask"))
    # families besides the SQP's: their starts ran on the workers.
    assert len(dask["families"]) == len(pool["families"]) >= 2
    assert sum(len(f["starts"]) for f in dask["families"][1:]) >= 1
    assert [f["objective"] for f in dask["families"]] == [f["objective"] for f in pool["families"]]
    assert dask["objective"] == pytest.approx(pool["objective"], rel=1e-12)
    assert dask["start"] == pool["start"]
