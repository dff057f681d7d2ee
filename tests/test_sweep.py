"""The sweep: ids, resume, failures, kills, Ctrl-C, several processes on one
folder, and a real dask cluster that loses a worker.

Runs are short (0.3-4 s of simulated time) so the suite stays fast; the workers are
real processes throughout (a spawn process pool, or dask worker processes).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import drake_constrained.studies.claims as claims_module
from drake_constrained.cli import run as cli_run
from drake_constrained.scenario import load_scenario
from drake_constrained.studies.claims import Claims, Owner
from drake_constrained.studies.records import (
    arrays_path,
    load_record,
    make_run,
    record_path,
    run_id,
)
from drake_constrained.studies.sweep import run_sweep
from fault_injection import FAULT_ENV, fault_env

CLI = [sys.executable, "-m", "drake_constrained"]


def pareto_args(out: Path, *extra: str, duration: float = 1.0, alphas: int = 3) -> list[str]:
    return [
        "pareto",
        "--scenario",
        "case1",
        "--alphas",
        str(alphas),
        "--duration",
        str(duration),
        "--workers",
        "2",
        "--quiet",
        "--out",
        str(out),
        *extra,
    ]


def read_json(path: Path) -> dict:
    return json.loads(path.read_text())


def all_records_parse(out: Path) -> list[dict]:
    """Every record file under ``out/runs`` is complete JSON (atomic writes)."""
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def sqp_runs(alphas, duration=1.0):
    base = load_scenario("case1", {"duration": duration, "controller.kind": "sqp"})
    return [
        make_run(base.with_overrides({"controller.alpha": a}), {"method": "sqp", "alpha": a})
        for a in alphas
    ]


def test_run_id_is_a_hash_of_the_full_settings():
    a = load_scenario("case1")
    assert run_id(a) == run_id(load_scenario("case1"))
    assert len(run_id(a)) == 16
    changed = {
        run_id(a.with_overrides({key: value}))
        for key, value in [
            ("controller.alpha", 0.25),
            ("duration", 39.0),
            ("controller.delta", 0.002),
            ("trajectory.shape", "triangle"),
            ("constraint.gain", 5.0),
        ]
    }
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


def test_on_start_is_called_once_before_the_runs_and_not_when_all_are_done(tmp_path):
    runs = sqp_runs([0.0, 1.0], duration=0.05)
    calls = []

    def on_start():
        calls.append(len(list((tmp_path / "runs").glob("*.json"))))

    run_sweep(runs, tmp_path, workers=2, quiet=True, on_start=on_start)
    assert calls == [0]  # once, before any record was written
    run_sweep(runs, tmp_path, workers=2, quiet=True, on_start=on_start)
    assert calls == [0]


def test_on_record_gives_each_run_once_as_stored_the_reused_ones_too(tmp_path):
    runs = sqp_runs([0.0, 1.0], duration=0.05)
    seen = []

    def on_record(rid, record):
        # Called once the record is on disk: what a reader of the file gets.
        seen.append((rid, record, json.loads(record_path(tmp_path, rid).read_text())))

    run_sweep(runs + runs[:1], tmp_path, workers=2, quiet=True, on_record=on_record)
    assert sorted(rid for rid, _, _ in seen) == sorted(r.id for r in runs)
    assert all(record == on_disk for _, record, on_disk in seen)
    seen.clear()
    extra = sqp_runs([0.5], duration=0.05)
    outcome = run_sweep(runs + extra, tmp_path, workers=2, quiet=True, on_record=on_record)
    assert sorted(rid for rid, _, _ in seen) == sorted(r.id for r in runs + extra)
    assert {rid: record for rid, record, _ in seen} == outcome.records


def test_keep_logs_gives_on_record_the_runs_theta_and_never_saves_it(tmp_path):
    from drake_constrained.simulation import simulate

    runs = sqp_runs([0.0, 1.0], duration=0.05)
    seen = {}
    outcome = run_sweep(
        runs,
        tmp_path,
        workers=2,
        quiet=True,
        keep_logs={runs[1].id},
        on_record=lambda rid, record: seen.setdefault(rid, record),
    )
    assert "_logs" not in seen[runs[0].id]
    logs = seen[runs[1].id].pop("_logs")
    # The worker's logs are the run's: the same simulation here, bit for bit.
    result = simulate(scenario=runs[1].scenario)
    assert np.array_equal(logs["t"], result.t) and np.array_equal(logs["theta"], result.theta)
    assert logs["theta"].shape == (runs[1].scenario.steps + 1, 7)
    # Neither the file nor the returned records carry them.
    on_disk = json.loads(record_path(tmp_path, runs[1].id).read_text())
    assert "_logs" not in on_disk and seen[runs[1].id] == on_disk
    assert all("_logs" not in record for record in outcome.records.values())


def test_a_warm_up_leaves_a_stamp_and_the_next_sweep_skips_it(tmp_path, monkeypatch):
    from drake_constrained.studies.executors import Executors
    from drake_constrained.studies.warm_up import warm_stamp

    runs = sqp_runs([0.0, 1.0], duration=0.05)
    stamp = warm_stamp(runs)
    assert stamp is not None  # the kernels' cache folder exists (other tests ran)
    stamp.unlink(missing_ok=True)
    warms = []
    made = Executors.__init__

    def recording(self, workers, scheduler, robot_spec, warm=None):
        warms.append(warm)
        made(self, workers, scheduler, robot_spec, warm)

    monkeypatch.setattr(Executors, "__init__", recording)
    run_sweep(runs, tmp_path / "first", workers=2, quiet=True)
    assert warms[0] is not None and len(warms[0][0]) == 1  # one kind: the SQP
    assert stamp.exists()
    run_sweep(runs, tmp_path / "second", workers=2, quiet=True)
    assert warms[1] is None
    # Another kind of run is another stamp: warmed again.
    kinematic = [
        make_run(
            r.scenario.with_overrides({"controller.kind": "kinematic"}),
            {"method": "kinematic", "alpha": r.label["alpha"]},
        )
        for r in runs
    ]
    assert warm_stamp(kinematic) != stamp


@pytest.mark.long
def test_the_workers_compile_the_kernels_once_before_their_runs(tmp_path, monkeypatch):
    """In a fresh numba cache, the first worker compiles the SQP step's kernels in
    its warm-up while the other waits, then loads them: no run's own time holds a
    compilation (~30 s of CPU; the runs take well under a second)."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    runs = [
        make_run(r.scenario.with_overrides({"controller.solver": "sqp-daqp"}), r.label)
        for r in sqp_runs([0.0, 0.5, 1.0], duration=0.05)
    ]
    outcome = run_sweep(runs, tmp_path / "out", workers=2, quiet=True)
    assert outcome.computed == 3 and outcome.failed == 0
    cached = [p.name for p in (tmp_path / "cache").rglob("*.nbi")]
    assert any(name.startswith("step_sqp.") for name in cached), cached
    assert any(name.startswith("_compiled_indices.") for name in cached), cached
    walls = [r["summary"]["wall_time_s"] for r in outcome.records.values()]
    assert max(walls) < 0.2 * outcome.wall_time_s, (walls, outcome.wall_time_s)
    assert len({r["worker"]["pid"] for r in outcome.records.values()}) == 2


def test_a_record_with_other_settings_under_the_same_name_is_not_reused(tmp_path):
    (run,) = sqp_runs([1.0])
    record_path(tmp_path, run.id).parent.mkdir(parents=True)
    forged = {
        "id": run.id,
        "status": "ok",
        "settings": {"duration": 99},
        "summary": {"W_k": 1.0, "W_r": 1.0},
    }
    record_path(tmp_path, run.id).write_text(json.dumps(forged))
    outcome = run_sweep([run], tmp_path, workers=1, quiet=True)
    assert outcome.computed == 1
    assert outcome.records[run.id]["summary"]["W_k"] < 1e-2


def test_a_raising_run_and_a_killed_worker_are_recorded_as_failed(
    tmp_path, monkeypatch, inject_faults
):
    inject_faults("raise:alpha=0.25,kill:alpha=0.5")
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
    monkeypatch.delenv(FAULT_ENV)
    again = run_sweep(runs, tmp_path, workers=2, quiet=True)
    assert (again.reused, again.computed, again.failed) == (3, 2, 0)


def test_pareto_cli_records_failures_and_finishes_the_rest(tmp_path, inject_faults):
    inject_faults("kill:alpha=0.5")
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
    env = {**os.environ, **fault_env("slow:method=sqp", ctrl_c=True)}
    return subprocess.Popen(
        CLI + args,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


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
    resumed = subprocess.run(
        CLI + pareto_args(killed, **settings), capture_output=True, text=True, timeout=300
    )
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

    from drake_constrained.studies.executors import Executors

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

    monkeypatch.setattr(Executors, "new", new)
    runs = sqp_runs([0.0, 1.0], duration=0.2)
    outcome = run_sweep(runs, tmp_path, workers=2, quiet=True)
    assert BreaksOnce.broke
    assert sorted(outcome.records) == sorted(r.id for r in runs)
    assert all(r["status"] == "ok" for r in outcome.records.values())


# --- verified resume, shared folders, a cluster losing a worker ----------------------

#: Tiny sweeps: 3 SQP runs and 4 kinematic runs of 0.3 s.
TINY = {"duration": 0.3, "alphas": 3}
N_TINY = 7
#: Every run of the tiny sweep waits for the gate file (fault_injection.GATE_ENV).
HOLD_ALL = "hold:method=sqp,hold:method=kinematic"


@pytest.fixture(scope="module")
def tiny_folder(tmp_path_factory) -> Path:
    """The folder of the tiny sweep run once, uninterrupted, alone (do not modify)."""
    out = tmp_path_factory.mktemp("reference")
    assert cli_run(pareto_args(out, **TINY)) == 0
    return out


@pytest.fixture(scope="module")
def tiny_reference(tiny_folder) -> dict:
    """``pareto.json`` of the tiny sweep run once, uninterrupted, alone."""
    return read_json(tiny_folder / "pareto.json")


def computations(counter: Path) -> list[str]:
    """The run ids computed (one line per computation, fault_injection.COUNT_ENV)."""
    return (
        [line.split()[0] for line in counter.read_text().splitlines()] if counter.exists() else []
    )


def _wait_for(condition, process: subprocess.Popen | None = None, timeout=120.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if process is not None:
            assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.05)


def _claim_files(out: Path) -> list[Path]:
    folder = out / "claims"  # not the temporary files a claim is made from
    return (
        sorted(p for p in folder.glob("*.*") if not p.name.startswith("."))
        if folder.is_dir()
        else []
    )


def _start_pareto(out: Path, env: dict, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        CLI + pareto_args(out, *extra, **TINY),
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **env},
    )


def _kill_group(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
    process.communicate()


def test_a_damaged_record_or_npz_is_recomputed_and_said_so(
    tmp_path, inject_faults, capsys, tiny_folder, tiny_reference
):
    shutil.copytree(tiny_folder / "runs", tmp_path / "runs")
    summary = tiny_reference
    sqp = [e["id"] for e in summary["runs"]]
    kinematic = [e["id"] for e in summary["kinematic"]]
    # A truncated .npz, a missing .npz, a truncated .json, and a .json that still
    # parses but whose W_k was changed.
    npz = arrays_path(tmp_path, sqp[0])
    npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    arrays_path(tmp_path, sqp[1]).unlink()
    truncated = record_path(tmp_path, kinematic[0])
    truncated.write_text(truncated.read_text()[:200])
    edited = record_path(tmp_path, kinematic[1])
    record = read_json(edited)
    record["summary"]["W_k"] *= 2.0
    edited.write_text(json.dumps(record))
    damaged = {sqp[0], sqp[1], kinematic[0], kinematic[1]}
    capsys.readouterr()

    counter = tmp_path / "count"
    inject_faults(count=counter)
    assert cli_run(pareto_args(tmp_path, **TINY)) == 0
    out, err = capsys.readouterr()
    assert sorted(computations(counter)) == sorted(damaged)  # those, and once each
    assert f"4 runs computed, {N_TINY - 4} reused" in out
    lines = [line for line in err.splitlines() if "recomputing" in line]
    assert len(lines) == 4
    for rid, what in [
        (sqp[0], f"runs/{sqp[0]}.npz is damaged"),
        (sqp[1], f"runs/{sqp[1]}.npz is missing"),
        (kinematic[0], f"runs/{kinematic[0]}.json is damaged (not valid"),
        (kinematic[1], f"runs/{kinematic[1]}.json is damaged (does not"),
    ]:
        assert sum(rid in line and what in line for line in lines) == 1, (what, lines)
    assert read_json(tmp_path / "pareto.json") == tiny_reference
    for rid in sqp + kinematic:
        with np.load(arrays_path(tmp_path, rid)) as arrays:
            assert arrays["w_k"].size > 0
    # Healed: the next call reuses everything, silently.
    assert cli_run(pareto_args(tmp_path, **TINY)) == 0
    out, err = capsys.readouterr()
    assert f"0 runs computed, {N_TINY} reused" in out and "recomputing" not in err
    assert len(computations(counter)) == 4


def test_two_processes_on_one_folder_compute_each_run_once_and_agree(tmp_path, tiny_reference):
    """A holds its first two runs until B has finished the other five; each then
    waits for the other's runs and both write the same pareto.json."""
    out, counter, gate = tmp_path / "out", tmp_path / "count", tmp_path / "gate"
    common = fault_env(count=counter, gate=gate)
    first = _start_pareto(out, fault_env(HOLD_ALL, count=counter, gate=gate))
    second = None
    try:
        _wait_for(lambda: len(_claim_files(out)) == 2, first)  # both of A's slots
        second = _start_pareto(out, common)
        _wait_for(lambda: len(all_records_parse(out)) == N_TINY - 2, second)
        assert first.poll() is None and len(computations(counter)) == N_TINY - 2
        gate.touch()
        results = [p.communicate(timeout=300) for p in (first, second)]
    finally:
        for process in (first, second):
            if process is not None:
                _kill_group(process)
    assert [p.returncode for p in (first, second)] == [0, 0], results
    assert "2 runs computed, 0 reused, 5 by other processes" in results[0][0]
    assert "5 runs computed, 0 reused, 2 by other processes" in results[1][0]
    ids = computations(counter)
    assert len(ids) == N_TINY == len(set(ids))
    by = {r["claimed_by"]["pid"] for r in all_records_parse(out)}
    assert by == {first.pid, second.pid}
    assert read_json(out / "pareto.json") == tiny_reference
    assert not _claim_files(out)  # all released


def test_claims_of_a_sigkilled_process_are_taken_over(
    tmp_path, inject_faults, capsys, tiny_reference
):
    counter, gate = tmp_path / "count", tmp_path / "gate"
    killed = _start_pareto(tmp_path, fault_env(HOLD_ALL, count=counter, gate=gate))
    try:
        _wait_for(lambda: len(_claim_files(tmp_path)) == 2, killed)
    finally:
        _kill_group(killed)  # the CLI and its workers, no cleanup
    left = _claim_files(tmp_path)
    assert len(left) == 2 and all(read_json(p)["pid"] == killed.pid for p in left)
    inject_faults(count=counter)
    capsys.readouterr()
    assert cli_run(pareto_args(tmp_path, **TINY)) == 0  # the default, long, timeout
    out, err = capsys.readouterr()
    assert f"{N_TINY} runs computed, 0 reused" in out
    assert err.count(f"took over the stale claim of process {killed.pid}") == 2
    ids = computations(counter)
    assert len(ids) == N_TINY == len(set(ids))
    assert read_json(tmp_path / "pareto.json") == tiny_reference
    assert not _claim_files(tmp_path)


def test_a_silent_claim_from_another_machine_is_taken_over_after_the_timeout(tmp_path, capsys):
    (run,) = sqp_runs([1.0], duration=0.3)
    claims = tmp_path / "claims"
    claims.mkdir()
    lost = Owner("lost-machine", "some-boot", 4242, "f" * 32)
    (claims / f"{run.id}.0").write_text(json.dumps(lost._asdict()))
    outcome = run_sweep([run], tmp_path, workers=1, quiet=True, stale_after=1.0)
    assert (outcome.computed, outcome.failed) == (1, 0)
    assert "took over the stale claim of process 4242 on lost-machine" in capsys.readouterr().err
    assert outcome.records[run.id]["claimed_by"]["pid"] == os.getpid()
    assert not list(claims.iterdir())


def test_a_heartbeat_keeps_a_claim_and_silence_loses_it(tmp_path, monkeypatch):
    """The lease, on a clock of our own: an observer on another host takes a claim
    over only after ``stale_after`` seconds without a heartbeat."""
    clock = [1000.0]
    monkeypatch.setattr(claims_module.time, "monotonic", lambda: clock[0])
    owner, observer = Claims(tmp_path, 10.0), Claims(tmp_path, 10.0)
    owner.me = owner.me._replace(host="machine-a")
    observer.me = observer.me._replace(host="machine-b")
    assert owner.claim("r1") == (True, None)
    held = tmp_path / "claims" / "r1.0"
    ours, seen = observer.claim("r1")
    assert not ours and seen.host == "machine-a"
    owner.heartbeat()
    assert not owner.lost("r1")
    for _ in range(3):  # 24 s in all, a heartbeat every 8 s (a new mtime each time,
        clock[0] += 8.0  # whatever the file system's timestamp granularity)
        os.utime(held, ns=(0, held.stat().st_mtime_ns + 1_000_000))
        assert observer.claim("r1")[0] is False
    clock[0] += 10.5  # silent for longer than stale_after
    assert observer.claim("r1") == (True, seen)
    assert (tmp_path / "claims" / "r1.1").exists()
    owner.heartbeat()
    assert owner.lost("r1")  # and the owner knows
    observer.release("r1")
    owner.release("r1")
    assert not list((tmp_path / "claims").iterdir())


def test_the_heartbeat_thread_refreshes_held_claims(tmp_path):
    with Claims(tmp_path, 0.3) as claims:
        assert claims.claim("r1")[0]
        path = tmp_path / "claims" / "r1.0"
        before = path.stat().st_mtime_ns
        _wait_for(lambda: path.stat().st_mtime_ns != before)
    assert not path.exists()  # released on exit


def test_a_dask_cluster_losing_a_worker_mid_sweep_gives_the_same_result(tmp_path, tiny_reference):
    """The cluster started as its users do (``dask scheduler``, ``dask worker``);
    every run takes >= 1 s; the worker that wrote the first record is SIGKILLed
    (with its nanny) while the sweep goes on."""
    distributed = pytest.importorskip("dask.distributed")
    dask = Path(sys.executable).with_name("dask")  # the command dask[distributed] installs
    dask = str(dask) if dask.exists() else shutil.which("dask")
    if dask is None:
        pytest.skip("no `dask` command on PATH")
    scheduler_file = tmp_path / "scheduler.json"
    logs = tmp_path / "logs"
    logs.mkdir()
    processes: list[subprocess.Popen] = []

    def start(name: str, args: list[str], env: dict | None = None) -> subprocess.Popen:
        process = subprocess.Popen(
            args,
            start_new_session=True,
            cwd=tmp_path,
            stdout=open(logs / f"{name}.out", "w"),
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
        )
        processes.append(process)
        return process

    out = tmp_path / "out"
    try:
        start(
            "scheduler",
            [
                dask,
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(scheduler_file),
            ],
        )
        _wait_for(
            lambda: scheduler_file.exists() and scheduler_file.stat().st_size > 0, processes[0]
        )
        address = read_json(scheduler_file)["address"]
        slow = fault_env("slow:method=sqp,slow:method=kinematic")
        workers = [
            start(
                f"worker{i}",
                [
                    dask,
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--local-directory",
                    str(tmp_path / f"w{i}"),
                ],
                slow,
            )
            for i in range(2)
        ]
        with distributed.Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
            pids = set(client.run(os.getpid).values())
        sweep = _start_pareto(out, {}, "--scheduler", address)
        processes.append(sweep)
        _wait_for(lambda: all_records_parse(out), sweep)
        first = all_records_parse(out)[0]["worker"]["pid"]
        (victim,) = [w for w in workers if w.pid == os.getpgid(first)]
        os.killpg(victim.pid, signal.SIGKILL)
        victim.wait()
        done_at_kill = len(all_records_parse(out))
        stdout, stderr = sweep.communicate(timeout=300)
    finally:
        for process in processes:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert done_at_kill < N_TINY, "the kill must land mid-sweep"
    assert sweep.returncode == 0, stderr
    assert f"{N_TINY} runs computed, 0 reused" in stdout
    records = all_records_parse(out)
    ran_on = {r["worker"]["pid"] for r in records}
    assert len(ran_on) == 2 and ran_on <= pids and os.getpid() not in ran_on
    assert all(r["status"] == "ok" for r in records)
    assert read_json(out / "pareto.json") == tiny_reference


@pytest.mark.parametrize("value", ["0", "-5", "nan", "inf", "soon"])
def test_a_bad_claim_timeout_is_refused_in_one_line(tmp_path, capsys, value):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        cli_run(pareto_args(out, f"--claim-timeout={value}"))
    assert exit_.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "--claim-timeout" in line and value in line and "seconds" in line
    assert not out.exists()


# --- faults from outside: signals, a lost scheduler, TLS ---------------------------


def _sweep_processes(pid: int) -> list:
    """The process ``pid`` and every process under it (pool workers, the resource
    tracker), as psutil handles."""
    import psutil

    root = psutil.Process(pid)
    return [root, *root.children(recursive=True)]


def _gone_within(processes: list, seconds: float) -> list:
    """The processes still alive ``seconds`` from now (zombies count as gone)."""
    import psutil

    deadline = time.monotonic() + seconds
    alive = processes
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [p for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    return alive


def _held(gate: Path) -> int:
    """How many workers wait at ``gate`` now (the hold hook's ``<gate>.held.<pid>``)."""
    return len(list(gate.parent.glob(f"{gate.name}.held.*")))


@pytest.mark.parametrize(
    "signum, code",
    [
        (signal.SIGTERM, 143),
        # The same path (the CLI's handler): kept out of the default suite for time.
        pytest.param(signal.SIGHUP, 129, marks=pytest.mark.long),
    ],
)
def test_sigterm_or_sighup_stops_a_pool_sweep_like_ctrl_c(tmp_path, tiny_reference, signum, code):
    """What ``timeout``, a batch scheduler's cancel or a closed terminal send, to the
    command alone: the SQP runs finish, the kinematic ones are held in both workers
    when the signal comes."""
    out, gate = tmp_path / "out", tmp_path / "never"
    sweep = _start_pareto(out, fault_env("hold:method=kinematic", gate=gate))
    try:
        _wait_for(lambda: len(all_records_parse(out)) == 3, sweep)
        _wait_for(lambda: _held(gate) == 2, sweep)  # both workers in a held run
        processes = _sweep_processes(sweep.pid)
        assert len(processes) >= 3  # the CLI, its two workers (and the tracker)
        os.kill(sweep.pid, signum)  # the command only, not its process group
        _, stderr = sweep.communicate(timeout=60)
        alive = _gone_within(processes, 5.0)
    finally:
        _kill_group(sweep)
    assert sweep.returncode == code
    (line,) = stderr.splitlines()
    assert line == (
        f"drake-constrained pareto: stopped by {signal.Signals(signum).name}: "
        f"3 of {N_TINY} runs saved under {out / 'runs'}; run the same "
        "command again to resume"
    )
    assert alive == [], f"left behind: {alive}"
    assert _claim_files(out) == []
    resumed = subprocess.run(
        CLI + pareto_args(out, **TINY), capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"{N_TINY - 3} runs computed, 3 reused" in resumed.stdout
    assert read_json(out / "pareto.json") == tiny_reference


def test_pool_workers_die_with_a_sigkilled_coordinator(tmp_path):
    """The kernel kills a pool worker whose coordinator died without any clean-up
    (PR_SET_PDEATHSIG), so even SIGKILL leaves no worker computing for nobody."""
    out, gate = tmp_path / "out", tmp_path / "never"
    sweep = _start_pareto(out, fault_env(HOLD_ALL, gate=gate))
    workers: list = []
    try:
        _wait_for(lambda: _held(gate) == 2, sweep)
        # (The resource tracker leaves by itself once every end of its pipe closes.)
        workers = [
            p
            for p in _sweep_processes(sweep.pid)[1:]
            if "resource_tracker" not in " ".join(p.cmdline())
        ]
        assert len(workers) == 2
        os.kill(sweep.pid, signal.SIGKILL)
        sweep.wait()
        alive = _gone_within(workers, 5.0)
    finally:
        for worker in _gone_within(workers, 0.0):  # else they hold the pipes open
            worker.kill()
        _kill_group(sweep)
    assert alive == []


def _dask_command() -> str:
    pytest.importorskip("dask.distributed")
    dask = Path(sys.executable).with_name("dask")  # the command dask[distributed] installs
    dask = str(dask) if dask.exists() else shutil.which("dask")
    if dask is None:
        pytest.fail("no `dask` command beside the interpreter or on PATH")
    return dask


class _Cluster:
    """A dask scheduler and workers started by subprocess, as users start them
    (``dask scheduler``, ``dask worker``), each in its own process group."""

    def __init__(self, folder: Path, tls: dict | None = None):
        self.dask = _dask_command()
        self.folder = folder
        self.tls = tls  # {"ca": ..., "cert": ..., "key": ...} or None
        self.processes: list[subprocess.Popen] = []
        self.logs = folder / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)

    def _security(self) -> list[str]:
        if not self.tls:
            return []
        return [
            "--tls-ca-file",
            self.tls["ca"],
            "--tls-cert",
            self.tls["cert"],
            "--tls-key",
            self.tls["key"],
        ]

    def _start(self, name: str, args: list[str], env: dict | None = None):
        process = subprocess.Popen(
            args,
            start_new_session=True,
            cwd=self.folder,
            stdout=open(self.logs / f"{name}.out", "w"),
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
        )
        self.processes.append(process)
        return process

    def scheduler(self, name: str = "scheduler") -> tuple[subprocess.Popen, str]:
        info = self.folder / f"{name}.json"
        protocol = ["--protocol", "tls"] if self.tls else []
        process = self._start(
            name,
            [
                self.dask,
                "scheduler",
                *protocol,
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(info),
                *self._security(),
            ],
        )
        _wait_for(lambda: info.exists() and info.stat().st_size > 0, process)
        return process, read_json(info)["address"]

    def workers(self, address: str, count: int, env: dict | None = None, tag: str = "w"):
        return [
            self._start(
                f"{tag}{i}",
                [
                    self.dask,
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--local-directory",
                    str(self.folder / f"{tag}{i}"),
                    *self._security(),
                ],
                env,
            )
            for i in range(count)
        ]

    def client_env(self) -> dict:
        if not self.tls:
            return {}
        return {
            "DASK_DISTRIBUTED__COMM__TLS__CA_FILE": self.tls["ca"],
            "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT": self.tls["cert"],
            "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY": self.tls["key"],
            "DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True",
        }

    def wait_for_workers(self, address: str, count: int) -> None:
        import dask
        from dask.distributed import Client

        with (
            dask.config.set(_dask_config(self.client_env())),
            Client(address, timeout=60) as client,
        ):
            client.wait_for_workers(count, timeout=120)

    def stop(self) -> None:
        for process in self.processes:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def _dask_config(env: dict) -> dict:
    """The dask configuration the DASK_* variables ``env`` stand for."""
    keys = {
        "DASK_DISTRIBUTED__COMM__TLS__CA_FILE": "distributed.comm.tls.ca-file",
        "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT": "distributed.comm.tls.client.cert",
        "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY": "distributed.comm.tls.client.key",
        "DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "distributed.comm.require-encryption",
    }
    return {keys[k]: (v == "True" if k.endswith("ENCRYPTION") else v) for k, v in env.items()}


@pytest.mark.long  # ~45 s on a loaded machine; the lost scheduler below takes the same path
def test_sigterm_stops_a_dask_sweep_and_the_same_command_resumes(tmp_path, tiny_reference):
    cluster = _Cluster(tmp_path)
    out, gate = tmp_path / "out", tmp_path / "gate"
    try:
        _, address = cluster.scheduler()
        cluster.workers(address, 2, fault_env("hold:method=kinematic", gate=gate))
        cluster.wait_for_workers(address, 2)
        sweep = _start_pareto(out, {}, "--scheduler", address)
        cluster.processes.append(sweep)
        _wait_for(lambda: len(all_records_parse(out)) == 3, sweep)
        _wait_for(lambda: _held(gate) == 2, sweep)
        processes = _sweep_processes(sweep.pid)
        os.kill(sweep.pid, signal.SIGTERM)
        _, stderr = sweep.communicate(timeout=60)
        alive = _gone_within(processes, 5.0)
        assert sweep.returncode == 143, stderr
        assert "stopped by SIGTERM: 3 of 7 runs saved" in stderr.splitlines()[-1]
        assert alive == [] and _claim_files(out) == []
        gate.touch()  # the held runs end (a dask thread cannot be stopped), unread
        resumed = subprocess.run(
            CLI + pareto_args(out, "--scheduler", address, **TINY),
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        cluster.stop()
    assert resumed.returncode == 0, resumed.stderr
    assert f"{N_TINY - 3} runs computed, 3 reused" in resumed.stdout
    assert read_json(out / "pareto.json") == tiny_reference


def test_a_scheduler_killed_mid_sweep_ends_it_in_one_line_and_a_new_one_resumes(
    tmp_path, tiny_reference
):
    cluster = _Cluster(tmp_path)
    out, gate = tmp_path / "out", tmp_path / "never"
    try:
        scheduler, address = cluster.scheduler()
        cluster.workers(address, 2, fault_env("hold:method=kinematic", gate=gate))
        cluster.wait_for_workers(address, 2)
        sweep = _start_pareto(out, {}, "--scheduler", address)
        cluster.processes.append(sweep)
        _wait_for(lambda: len(all_records_parse(out)) == 3, sweep)
        _wait_for(lambda: _held(gate) == 2, sweep)
        os.killpg(scheduler.pid, signal.SIGKILL)
        _, stderr = sweep.communicate(timeout=120)
        assert sweep.returncode == 1, stderr
        lines = [line for line in stderr.splitlines() if line.startswith("drake-constrained")]
        assert lines == [
            f"drake-constrained pareto: error: the dask scheduler at {address} "
            "went away mid-sweep; start a scheduler and workers "
            "(docs/cluster.md) and give the same command its address "
            f"(3 of {N_TINY} runs saved under {out / 'runs'}; run the same "
            "command again to resume)"
        ]
        assert "Traceback" not in stderr
        assert _claim_files(out) == []
        records = all_records_parse(out)
        assert len(records) == 3 and all(r["status"] == "ok" for r in records)
        cluster.stop()  # the old workers too
        _, address = cluster.scheduler("scheduler2")
        cluster.workers(address, 2, tag="v")
        cluster.wait_for_workers(address, 2)
        resumed = subprocess.run(
            CLI + pareto_args(out, "--scheduler", address, **TINY),
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        cluster.stop()
    assert resumed.returncode == 0, resumed.stderr
    assert f"{N_TINY - 3} runs computed, 3 reused" in resumed.stdout
    assert read_json(out / "pareto.json") == tiny_reference


def test_a_tls_cluster_runs_the_sweep_and_refuses_plain_clients(tmp_path, tiny_reference):
    """Certificates made by tools/cluster_certificates.sh (docs/cluster.md), a TLS
    scheduler and worker, the client's certificates from the dask configuration."""
    if shutil.which("openssl") is None:
        pytest.fail("openssl is needed to make the test's certificates")
    certs = tmp_path / "certs"
    tool = Path(__file__).resolve().parents[1] / "tools" / "cluster_certificates.sh"
    subprocess.run(["sh", str(tool), str(certs)], check=True, capture_output=True)
    tls = {
        "ca": str(certs / "ca.pem"),
        "cert": str(certs / "node.pem"),
        "key": str(certs / "node.key"),
    }
    cluster = _Cluster(tmp_path, tls)
    out = tmp_path / "out"
    try:
        _, address = cluster.scheduler()
        assert address.startswith("tls://")
        cluster.workers(address, 1)
        cluster.wait_for_workers(address, 1)
        plain = subprocess.run(
            CLI + pareto_args(tmp_path / "plain", "--scheduler", address, **TINY),
            capture_output=True,
            text=True,
            timeout=120,
        )
        sweep = subprocess.run(
            CLI + pareto_args(out, "--scheduler", address, **TINY),
            capture_output=True,
            text=True,
            timeout=300,
            env={**os.environ, **cluster.client_env()},
        )
    finally:
        cluster.stop()
    # No certificates: one line saying what is missing, nothing run.
    assert plain.returncode == 2
    (line,) = plain.stderr.splitlines()
    assert "--scheduler" in line and "DASK_DISTRIBUTED__COMM__TLS__CA_FILE" in line
    assert not (tmp_path / "plain" / "runs").exists() or not list(
        (tmp_path / "plain" / "runs").glob("*.json")
    )
    assert sweep.returncode == 0, sweep.stderr
    assert f"{N_TINY} runs computed, 0 reused" in sweep.stdout
    assert read_json(out / "pareto.json") == tiny_reference


def test_the_warm_up_reads_a_users_controller_and_never_raises(tmp_path):
    """It runs in the workers' initializer: an exception there breaks the pool."""
    from drake_constrained.scenario_data import to_dict
    from drake_constrained.studies.warm_up import warm_up
    from drake_constrained.systems.controllers import importing_allowed

    with importing_allowed():
        users = load_scenario(
            "case1", {"controller.kind": "test_plugins:HoldStill", "duration": 0.05}
        )
    stamp = tmp_path / "stamp"
    warm_up([to_dict(users)], stamp)  # outside importing_allowed(), as in a worker
    assert stamp.exists()  # it went through
    broken = {**to_dict(users), "duration": -1.0}
    warm_up([broken], tmp_path / "not")
    assert not (tmp_path / "not").exists()
