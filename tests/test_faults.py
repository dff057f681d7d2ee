"""Faults from outside the maths: numbers as researchers write them, output folders
that cannot be written, full disks, runs too large for the machine.

(Signals, a lost scheduler and a TLS cluster are in test_sweep.py; the import
gate of ``controller.kind`` in test_plugins.py.)
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import drake_constrained.results as results
import drake_constrained.studies.sweep as sweep
from drake_constrained.cli import build_parser
from drake_constrained.cli import run as cli_run
from drake_constrained.errors import OutputError, ValidationError
from drake_constrained.run_plan import check_plan, numbers_per_step, plan_run
from drake_constrained.scenario import load_scenario, parse_override, read_number
from drake_constrained.simulation import simulate
from drake_constrained.studies.records import make_run
from drake_constrained.studies.sweep import run_sweep

CLI = [sys.executable, "-m", "drake_constrained"]


def one_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    return lines[0]


# --- numbers --------------------------------------------------------------------


@pytest.mark.parametrize(
    "text", ["1e-5", "1E5", ".5", "-1e-3", "-.5", "1.0e5", "+2.", "2.5e+3", "0.3", "7"]
)
def test_numbers_are_read_as_yaml_1_2_writes_them(text):
    key, value = parse_override(f"controller.delta={text}")
    assert key == "controller.delta"
    assert value == float(text)  # Python's own reading, independent of YAML's
    assert read_number(text) == float(text)


def test_an_integer_stays_an_integer_and_a_word_stays_a_word():
    assert parse_override("controller.horizon=3") == ("controller.horizon", 3)
    assert isinstance(parse_override("controller.horizon=3")[1], int)
    assert parse_override("controller.solver=snopt") == ("controller.solver", "snopt")
    for text in ("abc", "1e", "e5", "1.2.3", "", ".nan", "true"):
        with pytest.raises(ValueError):
            read_number(text)


def test_scientific_notation_in_a_scenario_file_and_on_the_command_line(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(
        "period: 1e-2\nduration: 5E-1\ncontroller:\n  kind: sqp\n"
        "  delta: 1e-5\n  alpha: .25\n  velocity_bound: 5e-1\n"
        "q0: [0, -5.2359877559829887e-1, 1.5707963267948966, 7.853981633974483e-1,"
        " -1.0471975511965976, .7853981633974483, 0]\n"
    )
    scenario = load_scenario(path, {"constraint.gain": parse_override("x=1e1")[1]})
    assert (scenario.period, scenario.duration) == (0.01, 0.5)
    assert scenario.controller.delta == 1e-5 and scenario.controller.alpha == 0.25
    assert scenario.q0[1] == -np.pi / 6 and scenario.constraint.gain == 10.0
    args = build_parser().parse_args(
        [
            "simulate",
            "--scenario",
            "case1",
            "--duration",
            "2E-1",
            "--alpha",
            "5e-1",
            "--gains",
            "5e0,.5",
            "--out",
            "x",
        ]
    )
    assert (args.duration, args.alpha, args.gains) == (0.2, 0.5, (5.0, 0.5))
    args = build_parser().parse_args(
        [
            "pareto",
            "--scenario",
            "case1",
            "--claim-timeout",
            "1.2e2",
            "--optimal-alphas",
            "0,5e-1,1e0",
            "--out",
            "x",
        ]
    )
    assert args.claim_timeout == 120.0 and args.optimal_alphas == (0.0, 0.5, 1.0)


def test_set_with_scientific_notation_runs_and_a_word_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        cli_run(
            [
                "simulate",
                "--scenario",
                "case1",
                "--controller",
                "sqp",
                "--set",
                "controller.delta=1e-4",
                "--set",
                "period=2e-2",
                "--duration",
                "2e-1",
                "--no-plots",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 10  # 0.2 s at T = 0.02 s
    code = cli_run(
        [
            "simulate",
            "--scenario",
            "case1",
            "--set",
            "controller.delta=abc",
            "--out",
            str(tmp_path / "bad"),
        ]
    )
    assert code == 2
    assert one_line(capsys).endswith("error: controller.delta: got 'abc'; a number")


# --- the output folder, checked before any work ---------------------------------


@pytest.fixture
def no_work(monkeypatch):
    """Any simulation or sweep started fails the test."""

    def refuse(*args, **kwargs):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr("drake_constrained.simulation.simulate", refuse)
    monkeypatch.setattr("drake_constrained.studies.sweep.run_sweep", refuse)


@pytest.mark.parametrize(
    "command",
    [
        ["simulate", "--scenario", "case1", "--duration", "0.1"],
        ["pareto", "--scenario", "case1", "--alphas", "3", "--duration", "0.1"],
        ["optimal", "--scenario", "case1", "--duration", "0.1"],
        ["reproduce", "--quick"],
        ["maps", "--resolution", "3"],
    ],
)
def test_a_file_where_the_folder_should_be_is_refused_before_any_work(
    tmp_path, capsys, no_work, monkeypatch, command
):
    monkeypatch.setattr(
        "drake_constrained.studies.reproduction.reproduce",
        lambda *a, **k: pytest.fail("reproduce started"),
    )
    monkeypatch.setattr(
        "drake_constrained.maths.index_maps.paper_maps",
        lambda *a, **k: pytest.fail("maps computed"),
    )
    readme = tmp_path / "README.md"
    readme.write_text("a file\n")
    assert cli_run([*command, "--out", str(readme / "x")]) == 2
    line = one_line(capsys)
    assert f"--out: got '{readme / 'x'}'" in line and f"{readme} is a file" in line
    assert cli_run([*command, "--out", str(readme)]) == 2
    assert "a folder, not a file" in one_line(capsys)
    assert readme.read_text() == "a file\n"


def test_html_in_a_file_path_and_an_unwritable_folder_are_refused(
    tmp_path, capsys, no_work, monkeypatch
):
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    base = ["simulate", "--scenario", "case1", "--duration", "0.1"]
    assert (
        cli_run([*base, "--out", str(tmp_path / "ok"), "--html", str(blocker / "replay.html")]) == 2
    )
    assert "--html" in one_line(capsys)

    def denied(*args, **kwargs):  # EACCES as a non-root user would meet it
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(results.tempfile, "mkstemp", denied)
    assert cli_run([*base, "--out", str(tmp_path / "new" / "folder")]) == 2
    line = one_line(capsys)
    assert "a folder this process can write" in line and "Permission denied" in line
    assert not (tmp_path / "new").exists() and not (tmp_path / "ok").exists()


# --- OS errors while writing ----------------------------------------------------


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EFBIG, errno.EACCES, errno.EROFS, errno.EIO])
def test_an_os_error_while_writing_names_the_file_and_leaves_nothing(tmp_path, monkeypatch, code):
    def fails(fd):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(results.os, "fsync", fails)
    target = tmp_path / "summary.json"
    with pytest.raises(OutputError) as error:
        results.write_json(target, {"a": 1})
    assert str(error.value) == (
        f"cannot write {target}: {os.strerror(code)} ({errno.errorcode[code]})"
    )
    assert list(tmp_path.iterdir()) == []  # no partial file, no temporary one


def _limited(args: list[str], kib: int, cwd: Path) -> subprocess.CompletedProcess:
    """``args`` under ``ulimit -f KIB`` (a full disk's stand-in: EFBIG)."""
    command = " ".join(f"'{a}'" for a in args)
    return subprocess.run(
        ["sh", "-c", f"ulimit -f {kib} && exec {command}"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_simulate_on_a_full_disk_ends_in_one_line_exit_1_nothing_partial(tmp_path):
    out = tmp_path / "run"
    done = _limited(
        CLI + ["simulate", "--scenario", "case1", "--duration", "2", "--quiet", "--out", str(out)],
        20,
        tmp_path,
    )
    assert done.returncode == 1, done.stderr
    (line,) = done.stderr.splitlines()
    assert line == (
        f"drake-constrained simulate: error: cannot write "
        f"{out / 'timeseries.npz'}: File too large (EFBIG)"
    )
    assert list(out.iterdir()) == []


@pytest.mark.long  # ~40 s; the default suite has the mid-sweep failure below
def test_a_sweep_on_a_full_disk_keeps_its_runs_and_resumes(tmp_path):
    """Records (~6 KB) fit under ``ulimit -f 20``, pareto.png (~45 KB) does not."""
    out = tmp_path / "out"
    args = [
        "pareto",
        "--scenario",
        "case1",
        "--alphas",
        "3",
        "--duration",
        "0.3",
        "--workers",
        "2",
        "--quiet",
        "--out",
        str(out),
    ]
    # numba's cache files (up to ~1 MB) do not fit either: a kernel compiled under
    # the limit fails its run (OSError EFBIG when numba saves it), which the resume
    # then recomputes (3 of 7 runs, once, after the SQP kernels' source changed).
    # The same sweep elsewhere first leaves every kernel cached.
    warm = subprocess.run(
        CLI + args[:-1] + [str(tmp_path / "warm")], capture_output=True, text=True, timeout=600
    )
    assert warm.returncode == 0, warm.stderr
    done = _limited(CLI + args, 20, tmp_path)
    assert done.returncode == 1, done.stderr
    (line,) = done.stderr.splitlines()
    assert line == (
        f"drake-constrained pareto: error: cannot write {out / 'pareto.png'}: "
        "File too large (EFBIG)"
    )
    assert len(list((out / "runs").glob("*.json"))) == 7
    assert not list(out.rglob("*.tmp"))
    resumed = subprocess.run(CLI + args, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert "0 runs computed, 7 reused" in resumed.stdout


def test_a_write_failing_mid_sweep_stops_it_and_keeps_what_was_written(tmp_path, monkeypatch):
    base = load_scenario("case1", {"duration": 0.3, "controller.kind": "sqp"})
    runs = [
        make_run(base.with_overrides({"controller.alpha": a}), {"method": "sqp", "alpha": a})
        for a in (0.0, 0.5, 1.0)
    ]
    real, calls = sweep.write_npz, []

    def third_fails(path, arrays):
        calls.append(path)
        if len(calls) == 3:
            raise OutputError(path, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
        return real(path, arrays)

    monkeypatch.setattr(sweep, "write_npz", third_fails)
    with pytest.raises(OutputError, match="No space left on device") as error:
        run_sweep(runs, tmp_path, workers=1, quiet=True)
    assert error.value.saved == f"2 of 3 runs saved under {tmp_path / 'runs'}"
    assert len(list((tmp_path / "runs").glob("*.json"))) == 2
    assert list((tmp_path / "claims").iterdir()) == []  # released
    monkeypatch.setattr(sweep, "write_npz", real)
    again = run_sweep(runs, tmp_path, workers=1, quiet=True)
    assert (again.reused, again.computed) == (2, 1)


# --- the plan of a long run -----------------------------------------------------


def test_the_plan_counts_at_least_the_numbers_a_run_logs(arm):
    scenario = load_scenario("case1", {"duration": 0.2})
    result = simulate(scenario=scenario, arm=arm)
    logged = sum(1 if a.ndim == 1 else a.shape[1] for a in result.arrays().values())
    assert logged <= numbers_per_step(scenario) <= logged + 3
    plan = plan_run(scenario.with_overrides({"duration": 40.0}), runs_at_once=2)
    assert plan.steps == 4000
    assert plan.total_bytes == 2 * 4001 * numbers_per_step(scenario) * 24


def test_a_run_beyond_the_memory_is_refused_in_one_line_unless_asked(tmp_path, capsys, no_work):
    out = tmp_path / "run"
    assert cli_run(["simulate", "--scenario", "case1", "--duration", "1e7", "--out", str(out)]) == 2
    line = one_line(capsys)
    assert line.startswith(
        "drake-constrained simulate: error: duration: got 10000000.0; "
        "a run whose logs fit in memory: 1,000,000,000 control steps "
        "per run, logs ~720 GB"
    )
    assert "--no-memory-check" in line and not out.exists()
    # A sweep multiplies by the runs held at once.
    assert (
        cli_run(
            [
                "pareto",
                "--scenario",
                "case1",
                "--alphas",
                "3",
                "--duration",
                "1e6",
                "--workers",
                "2",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "x 2 runs at once" in one_line(capsys)
    with pytest.raises(AssertionError, match="work started"):  # let through: it starts
        cli_run(
            [
                "simulate",
                "--scenario",
                "case1",
                "--duration",
                "1e7",
                "--no-memory-check",
                "--quiet",
                "--out",
                str(out),
            ]
        )


def test_check_plan_passes_what_fits():
    plan = plan_run(load_scenario("case1"))
    check_plan(plan._replace(available_bytes=plan.total_bytes))
    with pytest.raises(ValidationError, match="0.0001 GB available"):
        check_plan(plan._replace(available_bytes=100_000), value=40.0)


# --- signals outside a sweep (the sweep's: test_sweep.py) -----------------------


@pytest.mark.parametrize("signum, code", [("SIGTERM", 143), ("SIGHUP", 129)])
def test_a_signal_stops_simulate_in_one_line_and_restores_the_handlers(
    tmp_path, capsys, monkeypatch, signum, code
):
    import signal
    import time

    number = getattr(signal, signum)
    before = signal.getsignal(number)

    def signalled(**kwargs):  # a real signal, delivered mid-run to this process
        os.kill(os.getpid(), number)
        time.sleep(5)
        pytest.fail("the signal did not stop the run")

    monkeypatch.setattr("drake_constrained.simulation.simulate", signalled)
    out = tmp_path / "run"
    assert (
        cli_run(
            ["simulate", "--scenario", "case1", "--duration", "0.1", "--quiet", "--out", str(out)]
        )
        == code
    )
    assert one_line(capsys) == f"drake-constrained simulate: stopped by {signum}"
    assert not out.exists()
    assert signal.getsignal(number) is before
