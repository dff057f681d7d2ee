"""The comparison a study writes: SQP and QP point by point at equal alpha."""

from __future__ import annotations

import json

import pytest

from drake_constrained.cli import run as cli_run


def test_sqp_and_qp_are_paired_at_equal_alpha(tmp_path):
    args = [
        "pareto",
        "--scenario",
        "case2",
        "--alphas",
        "3",
        "--duration",
        "1",
        "--methods",
        "sqp,qp",
        "--workers",
        "2",
        "--quiet",
        "--out",
        str(tmp_path),
    ]
    assert cli_run(args) == 0
    front = json.loads((tmp_path / "pareto.json").read_text())
    pairs = json.loads((tmp_path / "comparison.json").read_text())["sqp_vs_qp"]
    sqp = {e["alpha"]: e for e in front["runs"]}
    qp = {e["alpha"]: e for e in front["qp"]}
    assert [p["alpha"] for p in pairs] == sorted(sqp) == [0.0, 0.5, 1.0]
    for p in pairs:
        a = p["alpha"]
        assert p["sqp_W_k"] == sqp[a]["W_k"] and p["qp_W_r"] == qp[a]["W_r"]
        assert p["dW_r"] == pytest.approx(qp[a]["W_r"] / sqp[a]["W_r"] - 1)
        assert p["sqp_step_ms_median"] > 0 and p["qp_step_ms_median"] > 0
    table = (tmp_path / "comparison.md").read_text()
    assert "SQP and QP at equal alpha" in table
    assert table.count("\n| 0.5 |") == 1
