"""The same scenario and settings give bit-identical summary figures.

Twice in one process (:func:`simulate`) and in two separate processes (the CLI
through ``python -m drake_constrained``, with different hash seeds), compared
after dropping the timings (``wall_time_s``, ``solve_time_ms_*``). The figures
go through JSON, whose float repr round-trips exactly, so equality is bitwise.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

#: (id, CLI arguments, same as overrides); sqp is skipped until its module lands.
CASES = [
    (
        "kinematic",
        ["--controller", "kinematic", "--gains", "5,0.5", "--duration", "1"],
        {
            "controller.kind": "kinematic",
            "controller.K_k": 5.0,
            "controller.K_r": 0.5,
            "duration": 1.0,
        },
    ),
    (
        "sqp",
        ["--controller", "sqp", "--alpha", "0.9", "--duration", "0.5"],
        {"controller.kind": "sqp", "controller.alpha": 0.9, "duration": 0.5},
    ),
]


def figures(summary: dict) -> dict:
    """The summary (the keys of summary.json) without its timings."""
    return {
        key: value
        for key, value in summary.items()
        if key not in ("wall_time_s", "deadline_miss_fraction")
        and not key.startswith("solve_time_ms_")
    }


def require_controller(kind: str):
    if kind == "sqp":
        pytest.importorskip("drake_constrained.systems.controllers.sqp")


@pytest.mark.parametrize("argv, overrides", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_same_figures_twice_in_one_process(tmp_path, argv, overrides):
    require_controller(overrides["controller.kind"])
    scenario = load_scenario("case1", overrides)
    first = simulate(scenario=scenario).summary.to_json()
    second = simulate(scenario=scenario).summary.to_json()
    assert figures(first) == figures(second)
    # Through JSON as summary.json stores them, text equal too.
    texts = []
    for i, summary in enumerate((first, second)):
        path = write_json(tmp_path / f"{i}.json", figures(summary))
        texts.append(path.read_text())
    assert texts[0] == texts[1]
    # The timings were really dropped, and are not what makes the runs equal.
    assert "wall_time_s" in first and "wall_time_s" not in figures(first)


@pytest.mark.parametrize("argv, overrides", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_same_figures_in_two_processes(tmp_path, argv, overrides):
    require_controller(overrides["controller.kind"])
    results = []
    for seed in ("1", "2"):
        out = tmp_path / f"run{seed}"
        env = {**os.environ, "PYTHONHASHSEED": seed}
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "drake_constrained",
                "simulate",
                "--scenario",
                "case1",
                *argv,
                "--out",
                str(out),
                "--no-plots",
                "--quiet",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
            check=False,
        )
        assert done.returncode == 0, done.stderr
        results.append(json.loads(Path(out / "summary.json").read_text()))
    assert figures(results[0]) == figures(results[1])
    # And the same as this process's run of the same scenario.
    here = simulate(scenario=load_scenario("case1", overrides)).summary
    assert figures(json.loads(json.dumps(here.to_json()))) == figures(results[0])
