"""``reproduce``: every output of the paper's section 7 and an honest report.

The default tests run it with 3 alphas and 1 s horizons (``--alphas``, ``--set``);
the real ``--quick`` run is marked ``long``.
"""

from __future__ import annotations

import json
import re
import sys

import numpy as np
import pytest

from drake_constrained.cli import run as cli_run
from drake_constrained.scenario import load_scenario
from drake_constrained.studies.report import report_markdown
from drake_constrained.studies.reproduction import PAPER

SMALL = ["--alphas", "3", "--set", "duration=1", "--workers", "2", "--quiet"]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    code = cli_run(["reproduce", *SMALL, "--out", str(out)])
    return out, code


def test_every_figure_and_table_is_written(reproduced):
    out, code = reproduced
    assert code == 0
    for name in (
        "fig5_w_k.png",
        "fig5_w_k.npz",
        "fig6_w_r.png",
        "fig6_w_r.npz",
        "report.md",
        "case1/fig7_desired_path.png",
        "case2/fig9_desired_path.png",
    ):
        assert (out / name).stat().st_size > 0, name
    for case in ("case1", "case2"):
        for name in ("pareto.json", "pareto.png", "comparison.json", "comparison.md"):
            assert (out / case / name).stat().st_size > 0, f"{case}/{name}"


@pytest.mark.parametrize("case, shape", [("case1", "smooth"), ("case2", "triangle")])
def test_each_case_has_sqp_qp_kinematic_and_baselines(reproduced, case, shape):
    out, _ = reproduced
    summary = json.loads((out / case / "pareto.json").read_text())
    assert summary["settings"]["scenario"]["trajectory"]["shape"] == shape
    assert summary["settings"]["scenario"]["duration"] == 1.0
    assert [e["alpha"] for e in summary["runs"]] == [0.0, 0.5, 1.0]
    assert [e["alpha"] for e in summary["qp"]] == [0.0, 0.5, 1.0]
    assert [e["experiment"] for e in summary["kinematic"]] == [1, 2, 3, 4]
    assert [e["method"] for e in summary["baselines"]] == ["diffik", "diffik-constrained"]
    assert summary["n_non_dominated"] + summary["n_dominated"] + summary["n_failed"] == 3
    rows = json.loads((out / case / "comparison.json").read_text())["rows"]
    assert {r["method"] for r in rows} == {"sqp", "qp", "kinematic", "diffik", "diffik-constrained"}
    sqp_alpha1 = next(r for r in rows if r["method"] == "sqp" and r["variant"] == "alpha = 1")
    entry = next(e for e in summary["runs"] if e["alpha"] == 1.0)
    assert sqp_alpha1["W_k"] == entry["W_k"] and sqp_alpha1["W_r"] == entry["W_r"]


def test_the_report_sets_the_papers_numbers_beside_ours(reproduced, kin):
    out, _ = reproduced
    report = (out / "report.md").read_text()
    assert "(960.0, -426.0, 595.0)" in report
    p0 = 1e3 * kin.at(np.asarray(load_scenario("case1").q0)).p_WE
    assert "(" + ", ".join(f"{v:.1f}" for v in p0) + ")" in report
    assert "`duration=1`" in report and "not the paper's experiment" in report
    for case in ("case1", "case2"):
        summary = json.loads((out / case / "pareto.json").read_text())
        section = report[report.index(f"({case}/pareto.png)") :].split("\n## ")[0]
        assert f"| non-dominated | 22 (22 %) | {summary['n_non_dominated']}" in section
        assert f"| dominated | 79 | {summary['n_dominated']} |" in section
        verdicts = re.search(
            r"\| kinematic control \(Table 2\) dominated \| all 4 \| (.*) \|", section
        ).group(1)
        expected = "; ".join(
            f"exp. {e['experiment']}: " + ("dominated" if e["dominated"] else "NOT dominated")
            for e in summary["kinematic"]
        )
        assert verdicts == expected
    peak = float(np.load(out / "fig5_w_k.npz")["w_k"].max())
    assert f"ours {peak:.4e} m^3" in report


def test_a_replay_is_written_per_case_when_visualization_exists(reproduced):
    pytest.importorskip("drake_constrained.systems.visualization")
    out, _ = reproduced
    for case in ("case1", "case2"):
        assert (out / case / "replay.html").stat().st_size > 1000
    assert "[replay](case1/replay.html)" in (out / "report.md").read_text()


def test_without_visualization_the_replay_is_skipped_with_a_note(reproduced, monkeypatch, capsys):
    out, _ = reproduced
    for case in ("case1", "case2"):
        (out / case / "replay.html").unlink(missing_ok=True)
    monkeypatch.setitem(sys.modules, "drake_constrained.systems.visualization", None)
    args = [a for a in SMALL if a != "--quiet"]
    assert cli_run(["reproduce", *args, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "visualization is absent" in captured.err
    # Resumed: nothing recomputed, every run on disk reused (24 of the paper's study
    # and those of the kinematic-reach study).
    records = len(list((out / "runs").glob("*.json")))
    assert records > 24
    assert f"0 runs computed, {records} reused" in captured.out
    assert "replay: skipped (visualization module absent)" in (out / "report.md").read_text()
    assert not (out / "case1" / "replay.html").exists()


def _case(front_alphas, kinematic_points, alphas=(0.0, 0.5, 1.0)):
    """A synthetic case for :func:`report_markdown`."""
    runs = [
        {
            "alpha": a,
            "W_k": 1e-4 * (1 + a),
            "W_r": 0.08 - 0.01 * a,
            "non_dominated": a in front_alphas,
            "status": "ok",
            "id": f"r{a}",
        }
        for a in alphas
    ]
    kinematic = [
        {
            "experiment": i + 1,
            "K_k": 0.0,
            "K_r": 0.0,
            "W_k": w_k,
            "W_r": w_r,
            "dominated": dominated,
            "status": "ok",
            "id": f"k{i}",
        }
        for i, (w_k, w_r, dominated) in enumerate(kinematic_points)
    ]
    summary = {
        "runs": runs,
        "kinematic": kinematic,
        "n_non_dominated": len(front_alphas),
        "n_dominated": len(alphas) - len(front_alphas),
        "n_failed": 0,
        "front_alphas": list(front_alphas),
        "front_alpha_range": [min(front_alphas), max(front_alphas)],
    }
    return {
        "title": "Case I",
        "summary": summary,
        "p0_mm": [966.4, -414.6, 602.1],
        "path_figure": "case1/fig7_desired_path.png",
        "shown": None,
        "replay": {"status": "skipped", "path": None},
        "scenario": load_scenario("case1"),
    }


def _report(case):
    maps = {
        "w_k_peak": 1.63e-4,
        "w_k_peak_theta3": 2.35,
        "w_r_max": 0.1,
        "w_r_min": 0.0,
        "resolution": 51,
    }
    return report_markdown(
        cases={"case1": case},
        maps=maps,
        paper=PAPER,
        quick=False,
        n_alphas=101,
        timing={"sweep_s": 1, "total_s": 2, "computed": 3, "reused": 0},
    )


def test_the_report_says_when_we_agree():
    text = _report(_case([0.5, 1.0], [(1e-4, 0.07, True)]))
    assert "agrees with the paper: the front is made of high alpha" in text
    assert "all 1 Table 2 points are dominated by SQP runs, as in the paper" in text
    assert "NOT dominated" not in text and "does **not** agree" not in text


def test_the_report_says_when_we_disagree_and_where():
    text = _report(_case([0.0, 0.5, 1.0], [(1e-4, 0.09, False), (1e-4, 0.07, True)]))
    assert "does **not** agree with the paper's 'high alpha'" in text
    assert "front points at alpha = 0." in text
    assert "not dominated, unlike the paper" in text
    assert "exp. 1: NOT dominated; exp. 2: dominated" in text
    assert "W_r 0.0900 > every SQP run's (0.0800)" in text


@pytest.mark.long
def test_reproduce_quick(tmp_path):
    """The README's main job: ``reproduce --quick`` (11 alphas, 40 s horizons)."""
    assert cli_run(["reproduce", "--quick", "--quiet", "--out", str(tmp_path)]) == 0
    for case in ("case1", "case2"):
        summary = json.loads((tmp_path / case / "pareto.json").read_text())
        assert len(summary["runs"]) == 11 and summary["n_failed"] == 0
        assert summary["settings"]["scenario"]["duration"] == 40.0
    assert "--quick" in (tmp_path / "report.md").read_text()


def test_the_report_explains_an_all_non_dominated_sweep_as_a_strict_trade_off():
    case = _case([0.0, 0.5, 1.0], [(1e-4, 0.07, True)])
    assert "**A strict trade-off**" in _report(case)
    # Break the monotony: alpha = 0.5 loses in both objectives to alpha = 0.
    runs = case["summary"]["runs"]
    runs[1].update(W_k=0.5e-4, W_r=0.07, non_dominated=False)
    text = _report(case)
    assert "**A strict trade-off**" not in text
    assert "W_k fails to rise in 1 and W_r fails to fall in 1 of the 2 steps" in text


def test_the_report_has_kinematic_controls_reach(reproduced):
    """Issue 13's studies: the K_r sweep and the SQP at equal tracking, in the report."""
    out, _ = reproduced
    summary = json.loads((out / "kinematic_reach" / "kinematic_reach.json").read_text())
    assert {(r["loop"], r["law"]) for r in summary["gains"]} == {
        (loop, law) for loop in ("ideal", "dynamic") for law in ("gradient", "bounded")
    }
    assert {r["delta"] for r in summary["fronts"]["sqp"]} == {1e-5, 1e-4, 1e-3}
    for name in ("kr_sweep.png", "equal_tracking.png"):
        assert (out / "kinematic_reach" / name).stat().st_size > 10_000
    report = (out / "report.md").read_text()
    assert "## Kinematic control's reach" in report
    assert "](kinematic_reach/kr_sweep.png)" in report


def _fake_replays(monkeypatch, written: list):
    """``_write_replay`` writing a stub file (no simulation), noting its scenario."""
    from drake_constrained.studies import reproduction

    def write(path, scenario):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"replay of {scenario}")
        written.append((path.name, scenario))
        return {"status": "written", "path": path}

    monkeypatch.setattr(reproduction, "_write_replay", write)
    return reproduction


@pytest.mark.parametrize("shown_id", ["likely", "other", None])
def test_the_early_replay_is_kept_only_when_it_is_of_the_run_shown(tmp_path, monkeypatch, shown_id):
    import concurrent.futures as cf
    from types import SimpleNamespace

    written = []
    reproduction = _fake_replays(monkeypatch, written)
    runs = [SimpleNamespace(id=i, scenario=f"scenario {i}") for i in ("likely", "other")]
    likely = runs[0]
    with cf.ThreadPoolExecutor(1) as pool:
        early = pool.submit(
            reproduction._write_replay,
            reproduction._early_replay_path(tmp_path, likely),
            likely.scenario,
        )
        shown = None if shown_id is None else {"id": shown_id}
        status = reproduction._case_replay(tmp_path, shown, runs, likely, early, pool, True)
    # No early file is left behind, whichever run is shown.
    assert not list(tmp_path.glob(".replay-*"))
    if shown_id is None:
        assert status == {"status": "no finished run to replay", "path": None}
        assert not (tmp_path / "replay.html").exists()
        return
    assert status == {"status": "written", "path": tmp_path / "replay.html"}
    assert (tmp_path / "replay.html").read_text() == f"replay of scenario {shown_id}"
    # The likely run's replay was simulated once; another run's only when shown.
    assert [s for _, s in written] == ["scenario likely"] + (
        ["scenario other"] if shown_id == "other" else []
    )


def test_a_likely_run_computed_here_is_replayed_from_its_logs_others_simulated(
    tmp_path, monkeypatch
):
    import concurrent.futures as cf
    from types import SimpleNamespace

    written = []
    reproduction = _fake_replays(monkeypatch, written)

    def logged(path, scenario, logs):
        written.append(("logged", scenario, logs))
        return {"status": "written", "path": path}

    monkeypatch.setattr(reproduction, "_write_logged_replay", logged)

    def run(rid, loop="ideal"):
        return SimpleNamespace(
            id=rid, scenario=SimpleNamespace(internal_loop=SimpleNamespace(kind=loop))
        )

    likely = {"a": run("ra"), "b": run("rb"), "c": run("rc"), "d": run("rd", "dynamic"), "e": None}
    ok, failed = {"status": "ok"}, {"status": "failed"}
    with cf.ThreadPoolExecutor(1) as pool:
        early = reproduction._EarlyReplays(tmp_path, pool, likely)
        # The dynamic loop's run is simulated again (its logs are not the view's).
        assert early.logged_ids() == {"ra", "rb", "rc"}
        early.settled("rb", dict(ok))  # found done on disk: no logs
        early.settled("other", {**ok, "_logs": {"t": 0}})
        assert written == [] and early.futures == {}  # nothing before the kernels are warm
        early.warmed()
        record = {**ok, "_logs": {"t": 1}}
        early.settled("ra", record)
        assert "_logs" not in record  # taken out: the record goes on as stored
        early.settled("rc", dict(failed))  # failed: not shown, not replayed
        early.settled("rd", dict(ok))
        for future in early.futures.values():
            future.result()
    assert sorted(early.futures) == ["a", "b", "d"]
    assert [w[0] for w in written] == [".replay-rb.html", "logged", ".replay-rd.html"]
    assert written[1][2] == {"t": 1}


@pytest.mark.parametrize("solver", ["snopt", "sqp-daqp"])
def test_the_runs_go_study_by_study_the_dearest_first(solver):
    from drake_constrained.studies import kinematic_reach
    from drake_constrained.studies.front import alpha_grid, study_runs
    from drake_constrained.studies.reproduction import ALL_METHODS, expected_cost, run_order

    bases = {n: load_scenario(n, {"controller.solver": solver}) for n in ("case1", "case2")}
    cases = [
        study_runs(
            base,
            alpha_grid(3),
            (*ALL_METHODS, "optimal"),
            optimal_alphas=(0.0, 1.0),
            optimal_options={"horizon": 1.0, "cheap": True},
        )
        for base in bases.values()
    ]
    studies = [kinematic_reach.study_runs(bases["case1"], quick=True), *cases]
    order = run_order(studies)
    assert sorted(r.id for r in order) == sorted(r.id for runs in studies for r in runs)
    n_optimal = sum(r.label["method"] == "optimal" for runs in studies for r in runs)
    assert n_optimal == 4
    assert all(r.label["method"] == "optimal" for r in order[:n_optimal])
    rest = order[n_optimal:]
    start = 0
    for runs in studies:  # contiguous, in the order given, each the dearest first
        mine = [r for r in runs if r.label["method"] != "optimal"]
        block = rest[start : start + len(mine)]
        assert {r.id for r in block} == {r.id for r in mine}
        costs = [expected_cost(r) for r in block]
        assert costs == sorted(costs, reverse=True)
        start += len(mine)
    # What the records say (benchmarks/README.md): the dynamic loop's runs are the
    # reach study's dearest, SNOPT's SQP the dearest of a case, with sqp-daqp the QP
    # runs the cheapest, so that they end the sweep.
    assert rest[0].scenario.internal_loop.kind != "ideal"
    case1 = rest[len(studies[0]) : len(studies[0]) + len(cases[0]) - 2]
    assert (case1[0].label["method"] == "sqp") == (solver == "snopt")
    assert rest[-1].label["method"] == "qp"


def test_the_cli_process_ends_without_teardown_once_every_file_is_written(tmp_path):
    """The console script's process skips the interpreter's teardown after
    ``reproduce`` (an exit handler registered before it never runs), with the
    command's exit code, every file written and no leaked-semaphore warning."""
    import subprocess

    out = tmp_path / "out"
    script = (
        "import atexit, sys\n"
        "atexit.register(lambda: print('TEARDOWN', flush=True))\n"
        "from drake_constrained.__main__ import main\n"
        f"sys.argv = ['drake-constrained', 'reproduce', *{SMALL!r}, '--out', {str(out)!r}]\n"
        "sys.exit(main())\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, done.stderr
    assert "TEARDOWN" not in done.stdout
    assert "leaked" not in done.stderr, done.stderr
    for name in ("report.md", "case2/pareto.json", "case2/comparison.md", "fig6_w_r.png"):
        assert (out / name).stat().st_size > 0
    # In-process (argv given, as the tests call it) the interpreter goes on.
    script = script.replace("sys.exit(main())", "sys.exit(main(sys.argv[1:]))")
    again = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=900
    )
    assert again.returncode == 0, again.stderr
    assert "TEARDOWN" in again.stdout
