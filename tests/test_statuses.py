"""Step statuses that say what happened: SNOPT's inaccurate steps, degraded runs in
the front, and the body kind's residual at the configuration each controller holds.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from drake_constrained import solvers
from drake_constrained.cli import build_parser
from drake_constrained.laws.problem import StepStatus
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import BODY_VIOLATION_KINDS, simulate
from drake_constrained.studies.front import study_runs
from drake_constrained.studies.front_files import comparison_markdown, describe, write_study
from drake_constrained.studies.front_summary import comparison_rows, pareto_summary
from drake_constrained.studies.records import STATUS_DEGRADED, STATUS_OK


def test_snopt_info_3_is_accepted_and_counted_as_inaccurate(monkeypatch, arm):
    # Tolerances below what double precision gives: SNOPT then stops some steps
    # with info 3 ("requested accuracy could not be achieved"), which Drake calls a
    # success (measured: 1 of 30 steps over 0.3 s of case I).
    monkeypatch.setitem(solvers.STEP_SNOPT_OPTIONS, "Major feasibility tolerance", 1e-13)
    monkeypatch.setitem(solvers.STEP_SNOPT_OPTIONS, "Major optimality tolerance", 1e-12)
    result = simulate(
        scenario=load_scenario("case1", {"duration": 0.3, "controller.kind": "sqp"}), arm=arm
    )
    status, code = result.status[:, 0].astype(int), result.status[:, 1].astype(int)
    inaccurate = status == StepStatus.INACCURATE
    assert inaccurate.any()
    # Exactly the steps whose SNOPT info is 3, and only those.
    np.testing.assert_array_equal(inaccurate, code == solvers.SNOPT_INACCURATE)
    s = result.summary
    assert s.inaccurate_steps == int(inaccurate.sum())
    assert s.solver_failures == int(np.count_nonzero(status == StepStatus.FALLBACK))
    from drake_constrained.figures.simulation import _title

    assert f"{s.inaccurate_steps} inaccurate" in _title(result)


def test_the_default_snopt_options_give_plain_successes(arm):
    result = simulate(
        scenario=load_scenario("case1", {"duration": 0.2, "controller.kind": "sqp"}), arm=arm
    )
    assert result.summary.inaccurate_steps == 0
    assert set(result.status[:, 1].astype(int)) == {1}


@pytest.fixture(scope="module")
def body_runs(arm):
    return {
        kind: simulate(
            scenario=load_scenario(
                "case1", {"duration": 1.0, "controller.kind": kind, "constraint.kind": "body"}
            ),
            arm=arm,
        )
        for kind in ("sqp", "qp")
    }


def test_body_kind_reports_what_each_controller_enforces(arm, body_runs):
    kinematics = Kinematics(arm)
    for kind, result in body_runs.items():
        s = result.summary
        # Both residuals, recomputed here from the logs.
        T = result.scenario.period
        from drake_constrained.systems.controllers import ControlProblem

        problem = ControlProblem.create(arm, result.scenario.constraint, result.scenario.q0)
        at_start, at_predicted = [], []
        for q, qd in zip(result.theta[:-1], result.theta_dot_d, strict=True):
            at_start.append(problem.constraint.jacobian(kinematics.at(q)) @ qd[: arm.k])
            at_predicted.append(
                problem.constraint.jacobian(kinematics.at(q + T * qd)) @ qd[: arm.k]
            )
        assert s.body.at_theta_n_max == pytest.approx(np.abs(at_start).max(), rel=1e-9, abs=1e-15)
        assert s.body.at_predicted_max == pytest.approx(
            np.abs(at_predicted).max(), rel=1e-9, abs=1e-15
        )
        enforced = "predicted" if kind == "sqp" else "theta_n"
        assert s.body.constraint_enforced_at == enforced
        assert s.constraint_violation_kind == BODY_VIOLATION_KINDS[enforced]
        # What the controller holds is held; the other point is the evaluation gap
        # (measured 5.2e-4 m/s for the SQP at theta_n over 2 s).
        held, other = (s.body.at_predicted_max, s.body.at_theta_n_max)
        if enforced == "theta_n":
            held, other = other, held
        assert s.constraint_violation_max == held < 1e-8
        assert other > 1e-4
    assert (
        body_runs["sqp"].summary.constraint_violation_kind
        != body_runs["qp"].summary.constraint_violation_kind
    )


def test_comparison_names_the_body_residual(body_runs):
    scenario = body_runs["sqp"].scenario
    runs = study_runs(scenario, [0.5], ["sqp", "qp"])
    records = {
        run.id: {"status": STATUS_OK, "summary": body_runs[run.label["method"]].summary}
        for run in runs
    }
    text = comparison_markdown(comparison_rows(runs, records), "body")
    assert "at theta~" in text and "at theta_n" in text


@functools.cache
def _template_summary():
    """A real run's summary (every key), the fake records' values set on it."""
    return simulate(scenario=load_scenario("case1", {"duration": 0.05})).summary


def fake_records(runs, points: dict, degraded: set) -> dict:
    """Records with the given (W_k, W_r) per (method, alpha or experiment), their
    summaries as a record read from disk holds them (JSON data)."""
    records = {}
    for run in runs:
        key = (run.label["method"], run.label.get("alpha", run.label.get("experiment")))
        W_k, W_r = points[key]
        bad = key in degraded
        summary = _template_summary().updated({"W_k": W_k, "W_r": W_r, "degraded": bad})
        records[run.id] = {
            "status": STATUS_DEGRADED if bad else STATUS_OK,
            "summary": summary.to_json(),
        }
    return records


@pytest.fixture
def study():
    base = load_scenario("case1", {"duration": 1.0})
    runs = study_runs(base, [0.0, 0.5, 1.0], ["sqp", "kinematic"])
    # alpha 0.5 would dominate alpha 0 and every kinematic point, but it is degraded.
    points = {("sqp", 0.0): (1.0, 3.0), ("sqp", 0.5): (2.0, 3.5), ("sqp", 1.0): (3.0, 1.0)}
    points.update({("kinematic", e): (1.5, 3.2) for e in (1, 2, 3, 4)})
    return runs, fake_records(runs, points, degraded={("sqp", 0.5)})


def test_pareto_marks_degraded_runs_and_keeps_them_by_default(study):
    runs, records = study
    summary = pareto_summary(runs, records, {})
    by_alpha = {e["alpha"]: e for e in summary["runs"]}
    assert by_alpha[0.5]["degraded"] and not by_alpha[0.0]["degraded"]
    assert summary["n_degraded"] == 1 and not summary["exclude_degraded"]
    assert summary["front_alphas"] == [0.5, 1.0]
    assert all(e["dominated"] for e in summary["kinematic"])
    assert "1 degraded" in describe(summary)


def test_pareto_can_leave_degraded_runs_out(study, tmp_path):
    runs, records = study
    files = write_study(tmp_path, runs, records, {}, "test", exclude_degraded=True)
    summary = json.loads((tmp_path / "pareto.json").read_text())
    assert summary == json.loads(json.dumps(files.summary))
    by_alpha = {e["alpha"]: e for e in summary["runs"]}
    # Still listed with its values, but on no front and dominating nothing.
    assert by_alpha[0.5]["W_k"] == 2.0 and by_alpha[0.5]["degraded"]
    assert summary["front_alphas"] == [0.0, 1.0]
    assert summary["n_excluded_degraded"] == 1
    assert summary["n_non_dominated"] + summary["n_dominated"] == 2
    assert not any(e["dominated"] for e in summary["kinematic"])
    assert (tmp_path / "pareto.png").stat().st_size > 0
    assert "left out of the front" in describe(summary)


def test_pareto_command_has_the_flag():
    parser = build_parser()
    args = parser.parse_args(["pareto", "--scenario", "case1", "--out", "x", "--exclude-degraded"])
    assert args.exclude_degraded
    assert not parser.parse_args(["pareto", "--scenario", "case1", "--out", "x"]).exclude_degraded
