"""The sweep: ids, resume, failures, kills, Ctrl-C and a real dask cluster.

Runs are short (1-4 s of simulated time) so the suite stays fast; the workers are
real processes throughout (a spawn process pool, or dask worker processes).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drake_constrained.cli import run as cli_run
from drake_constrained.scenario import load_scenario
from drake_constrained.studies.sweep import (
    TEST_FAULT_ENV,
    load_record,
    make_run,
    record_path,
    run_id,
    run_sweep,
)

CLI = [sys.executable, "-m", "drake_constrained"]


def pareto_args(out: Path, *extra: str, duration: float = 1.0, alphas: int = 3) -> list[str]:
    return ["pareto", "--scenario", "case1", "--alphas", str(alphas), "--duration",
            str(duration), "--workers", "2", "--quiet", "--out", str(out), *extra]


def read_json(path: Path) -> dict:
    return json.loads(path.read_text())


def all_records_parse(out: Path) -> list[dict]:
    """Every record file under ``out/runs`` is complete JSON (atomic writes)."""
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def sqp_runs(alphas, duration=1.0):
    base = load_scenario("case1", {"duration": duration, "controller.kind": "sqp"})
    return [make_run(base.with_overrides({"controller.alpha": a}),
                     {"method": "sqp", "alpha": a}) for a in alphas]


def test_run_id_is_a_hash_of_the_full_settings():
    a = load_scenario("case1")
    assert run_id(a) == run_id(load_scenario("case1"))
    assert len(run_id(a)) == 16
    changed = {run_id(a.with_overrides({key: value})) for key, value in [
        ("controller.alpha", 0.25), ("duration", 39.0), ("controller.delta", 0.002),
        ("trajectory.shape", "triangle"), ("constraint.gain", 5.0)]}
    assert len(changed) == 5 and run_id(a) not in changed


def test_sweep_writes_each_run_and_reuses_finished_ones(tmp_path):
    runs = sqp_runs([0.0, 1.0])
    first = run_sweep(runs, tmp_path, workers=2, quiet=True)
    assert (first.reused, first.computed, first.failed) == (0, 2, 0)
    for run in runs:
        record = load_record(tmp_path, run)
        assert record["status"] == "ok" and record["label"] == run.label
        assert record["summary"]["W_k"] > 0
        assert (tmp_path / "runs" / f"{run.id}.npz").is_file()
    mtimes = [record_path(tmp_path, r.id).stat().st_mtime_ns for r in runs]
    extra = sqp_runs([0.5])
    second = run_sweep(runs + extra, tmp_path, workers=2, quiet=True)
    assert (second.reused, second.computed) == (2, 1)
    assert [record_path(tmp_path, r.id).stat().st_mtime_ns for r in runs] == mtimes
    assert second.records[runs[0].id]["summary"] == first.records[runs[0].id]["summary"]


def test_a_record_with_other_settings_under_the_same_name_is_not_reused(tmp_path):
    (run,) = sqp_runs([1.0])
    record_path(tmp_path, run.id).parent.mkdir(parents=True)
    forged = {"id": run.id, "status": "ok", "settings": {"duration": 99},
              "summary": {"W_k": 1.0, "W_r": 1.0}}
    record_path(tmp_path, run.id).write_text(json.dumps(forged))
    outcome = run_sweep([run], tmp_path, workers=1, quiet=True)
    assert outcome.computed == 1
    assert outcome.records[run.id]["summary"]["W_k"] < 1e-2


def test_a_raising_run_and_a_killed_worker_are_recorded_as_failed(tmp_path, monkeypatch):
    monkeypatch.setenv(TEST_FAULT_ENV, "raise:alpha=0.25,kill:alpha=0.5")
    runs = sqp_runs([0.0, 0.25, 0.5, 0.75, 1.0])
    outcome = run_sweep(runs, tmp_path, workers=2, quiet=True)
    status = {r.label["alpha"]: outcome.records[r.id]["status"] for r in runs}
    assert status == {0.0: "ok", 0.25: "failed", 0.5: "failed", 0.75: "ok", 1.0: "ok"}
    assert outcome.failed == 2
    raised = outcome.records[runs[1].id]
    assert "RuntimeError: test fault" in raised["error"] and "Traceback" in raised["traceback"]
    assert "BrokenProcessPool" in outcome.records[runs[2].id]["error"]
    assert all_records_parse(tmp_path)  # every file complete
    # Failed runs are retried by the next sweep (here without the fault).
    monkeypatch.delenv(TEST_FAULT_ENV)
    again = run_sweep(runs, tmp_path, workers=2, quiet=True)
    assert (again.reused, again.computed, again.failed) == (3, 2, 0)


def test_pareto_cli_records_failures_and_finishes_the_rest(tmp_path, monkeypatch):
    monkeypatch.setenv(TEST_FAULT_ENV, "kill:alpha=0.5")
    assert cli_run(pareto_args(tmp_path)) == 1
    summary = read_json(tmp_path / "pareto.json")
    assert [e["status"] for e in summary["runs"]] == ["ok", "failed", "ok"]
    assert summary["n_failed"] == 1 and not summary["runs"][1]["non_dominated"]
    assert summary["n_non_dominated"] + summary["n_dominated"] == 2
    assert [e["status"] for e in summary["kinematic"]] == ["ok"] * 4
    assert (tmp_path / "pareto.png").stat().st_size > 0


def test_a_changed_setting_is_not_mixed_with_old_results(tmp_path):
    assert cli_run(pareto_args(tmp_path, duration=1.0)) == 0
    old = read_json(tmp_path / "pareto.json")
    assert cli_run(pareto_args(tmp_path, duration=1.5)) == 0
    new = read_json(tmp_path / "pareto.json")
    assert new["settings"]["scenario"]["duration"] == 1.5
    old_ids = {e["id"] for e in old["runs"] + old["kinematic"]}
    new_ids = {e["id"] for e in new["runs"] + new["kinematic"]}
    assert not old_ids & new_ids
    assert all(e["W_r"] > o["W_r"] for e, o in zip(new["runs"], old["runs"], strict=True))
    for e in new["runs"]:
        assert read_json(tmp_path / "runs" / f"{e['id']}.json")["settings"]["duration"] == 1.5
    # The old records are still on disk, and going back reuses them.
    assert len(all_records_parse(tmp_path)) == 14
    assert cli_run(pareto_args(tmp_path, duration=1.0)) == 0
    assert read_json(tmp_path / "pareto.json") == old


def _start_cli(out: Path, **kwargs) -> subprocess.Popen:
    """The sweep in its own process group; every SQP run made 1 s slower, so that a
    signal sent after the first records lands before the last (on any machine)."""
    args = pareto_args(out, **kwargs)
    env = {**os.environ, TEST_FAULT_ENV: "slow:method=sqp"}
    return subprocess.Popen(CLI + args, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _wait_for_records(out: Path, count: int, process: subprocess.Popen, timeout=120.0):
    deadline = time.monotonic() + timeout
    while len(list((out / "runs").glob("*.json"))) < count:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no records written"
        time.sleep(0.05)


def test_a_sweep_killed_mid_way_resumes_to_the_same_result(tmp_path):
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    settings = {"duration": 2.0, "alphas": 6}
    assert cli_run(pareto_args(reference, **settings)) == 0
    total = len(all_records_parse(reference))
    process = _start_cli(killed, **settings)
    try:
        _wait_for_records(killed, 2, process)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the CLI and its workers, no cleanup
        process.communicate()
    done_before = len(all_records_parse(killed))  # complete JSON only, or this raises
    assert 2 <= done_before < total, "the kill must land mid-sweep"
    assert not (killed / "pareto.json").exists()
    resumed = subprocess.run(CLI + pareto_args(killed, **settings), capture_output=True,
                             text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{total - done_before} runs computed, {done_before} reused" in resumed.stdout
    assert read_json(killed / "pareto.json") == read_json(reference / "pareto.json")


def test_ctrl_c_stops_cleanly_with_130_and_the_next_run_resumes(tmp_path):
    process = _start_cli(tmp_path, duration=2.0, alphas=6)
    try:
        _wait_for_records(tmp_path, 1, process)
        os.killpg(process.pid, signal.SIGINT)
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 130
    assert "run the same command again to resume" in stderr
    assert "Traceback" not in stderr
    done_before = len(all_records_parse(tmp_path))
    assert cli_run(pareto_args(tmp_path, duration=2.0, alphas=6)) == 0
    summary = read_json(tmp_path / "pareto.json")
    assert all(e["status"] == "ok" for e in summary["runs"] + summary["kinematic"])
    assert len(all_records_parse(tmp_path)) == 10 >= done_before


def test_a_real_dask_cluster_runs_the_sweep_through_scheduler(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    local = tmp_path / "local"
    assert cli_run(pareto_args(local)) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote = tmp_path / "dask"
        args = pareto_args(remote, "--scheduler", cluster.scheduler_address)
        assert cli_run(args) == 0
        with distributed.Client(cluster) as client:
            pids = client.run(os.getpid)
    assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()
    ran_on = {record["worker"]["pid"] for record in all_records_parse(remote)}
    assert ran_on <= set(pids.values())
    summary = read_json(remote / "pareto.json")
    assert [e["status"] for e in summary["runs"]] == ["ok"] * 3
    assert summary == read_json(local / "pareto.json")


def test_the_result_does_not_depend_on_the_number_of_workers(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    assert cli_run(pareto_args(one, "--workers", "1")) == 0  # the last --workers wins
    assert cli_run(pareto_args(two, "--workers", "2")) == 0
    assert read_json(one / "pareto.json") == read_json(two / "pareto.json")
    # And the two sweeps really ran on one and on two worker processes.
    assert len({r["worker"]["pid"] for r in all_records_parse(one)}) == 1
    assert len({r["worker"]["pid"] for r in all_records_parse(two)}) == 2


def test_a_pool_broken_at_submit_loses_no_run(tmp_path, monkeypatch):
    """The pool can break between a wait and the next submit (a worker dying then):
    the run must stay queued and run on the next pool."""
    import concurrent.futures as cf
    from concurrent.futures.process import BrokenProcessPool

    import drake_constrained.studies.sweep as sweep

    class BreaksOnce(cf.ThreadPoolExecutor):
        broke = False

        def submit(self, *args, **kwargs):
            if not BreaksOnce.broke:
                BreaksOnce.broke = True
                raise BrokenProcessPool("broken before this submit")
            return super().submit(*args, **kwargs)

    def new(self):
        self.executor = BreaksOnce(max_workers=self.workers)
        return self.executor

    monkeypatch.setattr(sweep._Executors, "new", new)
    runs = sqp_runs([0.0, 1.0], duration=0.2)
    outcome = run_sweep(runs, tmp_path, workers=2, quiet=True)
    assert BreaksOnce.broke
    assert sorted(outcome.records) == sorted(r.id for r in runs)
    assert all(r["status"] == "ok" for r in outcome.records.values())
