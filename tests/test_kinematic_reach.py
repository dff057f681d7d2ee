"""The K_r sweep and the equal-tracking study: its runs, verdicts and answers,
from records made up so that each answer is known beforehand."""

from __future__ import annotations

import pytest

from drake_constrained.run_summary import RunSummary
from drake_constrained.scenario import load_scenario
from drake_constrained.studies import kinematic_reach as reach


@pytest.fixture(scope="module")
def runs():
    return reach.study_runs(load_scenario("case1", check_model=False), quick=True)


def summary_of(W_k=1e-4, W_r=0.7, error=1e-5, after=None, constraint=1e-9, speed=0.5, limits=0):
    """A run's record, made up: the figures the verdict reads, the rest neutral."""
    return RunSummary(
        scenario="case1",
        controller="kinematic",
        W_k=W_k,
        W_r=W_r,
        tracking_error_max_m=error,
        tracking_error_rms_m=error,
        tracking_error_max_after_1s_m=error if after is None else after,
        tracking_error_max_axis_m=error,
        constraint_violation_max=constraint,
        constraint_violation_kind="position [m]",
        steps=100,
        solver_failures=0,
        retried_steps=0,
        inaccurate_steps=0,
        failed_steps=(),
        degraded=False,
        joint_limit_violations=limits,
        solve_time_ms_median=0.1,
        solve_time_ms_p95=0.1,
        solve_time_ms_p99=0.1,
        deadline_miss_fraction=0.0,
        wall_time_s=1.0,
        kink_branch=1,
        theta_change_first_second=(0.0,) * 7,
        w_k_mean=W_k,
        w_r_mean=W_r,
        theta_final=(0.0,) * 7,
        joint_speed_max=speed,
        joint_speed_max_over_bound=speed / 0.5,
        settings={},
    )


def test_quick_runs_cover_both_laws_loops_and_deltas(runs):
    gains = [r for r in runs if r.label["study"] == "gains"]
    assert {(r.label["loop"], r.label["law"]) for r in gains} == {
        (loop, law) for loop in reach.LOOPS for law in reach.LAWS
    }
    # K_r = 0 once per loop, as the paper's law (nothing to bound).
    zero = [r for r in gains if r.label["K_r"] == 0.0]
    assert sorted(r.label["loop"] for r in zero) == ["dynamic", "ideal"]
    assert all(r.scenario.controller.null_space == "gradient" for r in zero)
    sqp = [r for r in runs if r.label["study"] == "equal_tracking" and r.label["method"] == "sqp"]
    assert {r.scenario.controller.delta for r in sqp} == set(reach.DELTAS)
    front = [
        r for r in runs if r.label["study"] == "equal_tracking" and r.label["method"] == "kinematic"
    ]
    for r in front:
        c = r.scenario.controller
        assert c.null_space == "bounded"
        assert c.K_k + c.K_r == pytest.approx(reach.FRONT_GAIN)
    assert all(r.scenario.duration <= reach.QUICK_DURATION for r in runs)
    # One run is shared: the front's alpha = 0 is the sweep's K_r = 1e5, bounded, ideal.
    assert len({r.id for r in runs}) == len(runs) - 1
    sweep_top = next(
        r
        for r in gains
        if r.label["K_r"] == reach.FRONT_GAIN
        and r.label["law"] == "bounded"
        and r.label["loop"] == "ideal"
    )
    assert next(r for r in front if r.label["alpha"] == 0.0).id == sweep_top.id


def test_verdicts():
    assert reach.verdict(summary_of()) == "meets"
    assert reach.verdict(summary_of(speed=0.6)) == "misses"
    assert reach.verdict(summary_of(constraint=2e-6)) == "misses"
    assert reach.verdict(summary_of(error=2e-3, after=5e-4)) == "misses"
    assert reach.verdict(summary_of(limits=3)) == "misses"
    assert reach.verdict(summary_of(error=1.0)) == "diverged"
    assert reach.verdict(summary_of(W_r=float("nan"))) == "diverged"
    assert reach.verdict(None) == "failed"


def test_dominance_and_answers_follow_the_numbers(runs):
    """The SQP beats the kinematic front at the wide tube and not at the tight one."""
    records = {}
    for run in runs:
        label = run.label
        if label["study"] == "gains":
            s = summary_of(W_r=0.70 + 0.01 * (label["K_r"] > 0))
        elif label["method"] == "sqp":
            wide = label["delta"] == 1e-3
            s = summary_of(
                W_k=1e-4 + 1e-3 * label["alpha"] + (1e-5 if wide else -1e-5),
                W_r=0.75 - 0.1 * label["alpha"] + (0.01 if wide else -0.01),
                error=1.7 * label["delta"],
            )
        else:
            s = summary_of(W_k=1e-4 + 1e-3 * label["alpha"], W_r=0.75 - 0.1 * label["alpha"])
        records[run.id] = {"status": "ok", "summary": s.to_json()}  # as read from disk
    summary = reach.summarize(runs, records)
    wide, tight = summary["dominance"]["0.001"], summary["dominance"]["1e-05"]
    assert all(wide["kinematic_front_dominated"])
    assert not any(tight["kinematic_front_dominated"])
    for entry in tight["same_alpha_relative"]:
        assert entry["W_r"] < 0 and entry["W_k"] < 0
    zero = next(r for r in summary["gains"] if r["K_r"] == 0 and r["loop"] == "ideal")
    gained = next(r for r in summary["gains"] if r["K_r"] > 0 and r["loop"] == "ideal")
    assert zero["W_r_gain_over_K_r_0"] == 0.0
    assert gained["W_r_gain_over_K_r_0"] == pytest.approx(0.01)
    text = "\n".join(reach.answer(summary))
    n = len(reach.ALPHAS_QUICK)
    assert f"dominate {n} of {n} kinematic-front points" in text
    assert f"dominate 0 of {n} kinematic-front points" in text
    assert "not dominated: the kinematic front at alpha = 0, 0.99, 1" in text
