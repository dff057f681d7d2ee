"""``drake-constrained simulate``: files written, figures in them, options applied."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drake_constrained.cli import run

SUMMARY_KEYS = {
    "W_k",
    "W_r",
    "tracking_error_max_m",
    "tracking_error_rms_m",
    "constraint_violation_max",
    "steps",
    "solver_failures",
    "solve_time_ms_median",
    "solve_time_ms_p95",
    "wall_time_s",
    "settings",
}


def test_simulate_writes_summary_timeseries_and_figures(tmp_path, capsys):
    out = tmp_path / "run"
    code = run(
        [
            "simulate",
            "--scenario",
            "case2",
            "--controller",
            "kinematic",
            "--table2",
            "3",
            "--duration",
            "2",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= summary.keys()
    assert summary["steps"] == 200
    settings = summary["settings"]
    assert settings["controller"]["K_r"] == 0.3
    assert settings["trajectory"]["shape"] == "triangle"
    series = np.load(out / "timeseries.npz")
    assert series["theta"].shape == (201, 7)
    assert series["theta_dot_d"].shape == (200, 7)
    # The summary's integral is the logged w_k's, so the two files agree.
    assert summary["W_k"] == pytest.approx(np.trapezoid(series["w_k"], series["t"]))
    for name in ("path_3d.png", "time_series.png", "joint_limits.png"):
        assert (out / name).stat().st_size > 10_000
    assert "W_k" in capsys.readouterr().out


def test_gains_and_table2_are_exclusive(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        run(
            [
                "simulate",
                "--scenario",
                "case1",
                "--gains",
                "1,0",
                "--table2",
                "2",
                "--out",
                str(tmp_path),
            ]
        )
    assert exit_info.value.code == 2
    assert "not allowed with" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--gains", "1"], "K_k,K_r"),
        (["--alpha", "1.5", "--controller", "sqp"], "controller.alpha"),
        (["--duration", "-1"], "duration"),
        (["--set", "controller.nonsense=1"], "controller.nonsense"),
    ],
)
def test_bad_options_give_one_line_and_exit_2(tmp_path, capsys, argv, field):
    try:
        code = run(["simulate", "--scenario", "case1", "--out", str(tmp_path), *argv])
    except SystemExit as exit_info:
        code = exit_info.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err
