"""How far kinematic control reaches: the K_r sweep, and the SQP at equal tracking.

Two studies of issue 13 on one case (case I in ``reproduce``), both through
:func:`~drake_constrained.studies.sweep.run_sweep` (resumable):

``gains``
    kinematic control with K_k = 0 and K_r from 0.3 to 10^5 (log steps) and
    K_r = 0 as the reference, with the paper's null-space law (``gradient``) and
    the bounded one (``bounded``), on the ideal and the dynamic internal loop:
    W_k, W_r, tracking, constraint, speeds, torque saturation and a verdict
    (:func:`verdict`), and how close W_r gets to the SQP's alpha = 0 point and
    W_k to its alpha = 1 point.
``equal tracking``
    the SQP front (alpha sweep) for delta = 1e-5, 1e-4, 1e-3 m beside kinematic
    control with the bounded law at gains (K_k, K_r) = G (alpha, 1 - alpha), the
    same weighting of the two indices as the SQP's objective, which tracks to
    ~0.011 mm: does the SQP still dominate kinematic control when its tube is as
    tight as kinematic control's tracking?

:func:`study_runs` lists the runs, :func:`summarize` turns their records into
the content of ``kinematic_reach.json``, :func:`markdown` into the report's
section; only :func:`write_study` touches files.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from drake_constrained.run_summary import RunSummary
from drake_constrained.scenario_data import Scenario
from drake_constrained.studies.dominance import dominated_by
from drake_constrained.studies.records import Run, make_run, record_summary

#: K_r of the gain sweep (K_r = 0 is added as the reference).
GAINS = (0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1e3, 2e3, 3e3, 5e3, 1e4, 3e4, 1e5)
GAINS_QUICK = (0.3, 30.0, 3e3, 1e5)
LAWS = ("gradient", "bounded")
LOOPS = ("ideal", "dynamic")
#: Tube half-widths of the equal-tracking study [m].
DELTAS = (1e-5, 1e-4, 1e-3)
#: alpha of the equal-tracking fronts (the trade-off happens near alpha = 1).
ALPHAS = (0.0, 0.5, 0.8, 0.9, 0.95, 0.97, 0.98, 0.99, 0.995, 0.999, 1.0)
ALPHAS_QUICK = (0.0, 0.99, 1.0)
#: G of the kinematic front's gains (K_k, K_r) = G (alpha, 1 - alpha), high enough
#: that the bounded law's speed bound, not the gain, sets the pace.
FRONT_GAIN = 1e5
#: Longest run of the quick study [s] (the full study takes the case's duration).
QUICK_DURATION = 5.0

#: Verdict thresholds: issue 13's requirements and what counts as divergence.
TRACKING_LIMIT_M = 1e-3
CONSTRAINT_LIMIT_M = 1e-6
DIVERGED_M = 0.1


def study_runs(base: Scenario, *, quick: bool = False) -> list[Run]:
    """Every run of both studies on ``base`` (its controller and loop overridden)."""
    duration = min(QUICK_DURATION, base.duration) if quick else base.duration
    gains = (0.0, *(GAINS_QUICK if quick else GAINS))
    runs = []
    for loop in LOOPS:
        for law in LAWS:
            for K_r in gains:
                if K_r == 0.0 and law == "bounded":
                    continue  # nothing to bound: the reference is the paper's law
                scenario = base.with_overrides(
                    {
                        "duration": duration,
                        "controller.kind": "kinematic",
                        "controller.K_k": 0.0,
                        "controller.K_r": K_r,
                        "controller.null_space": law,
                        "internal_loop.kind": loop,
                    }
                )
                runs.append(
                    make_run(
                        scenario,
                        {
                            "study": "gains",
                            "method": "kinematic",
                            "law": law,
                            "loop": loop,
                            "K_r": K_r,
                        },
                    )
                )
    for alpha in ALPHAS_QUICK if quick else ALPHAS:
        for delta in DELTAS:
            scenario = base.with_overrides(
                {
                    "duration": duration,
                    "controller.kind": "sqp",
                    "controller.alpha": alpha,
                    "controller.delta": delta,
                }
            )
            runs.append(
                make_run(
                    scenario,
                    {"study": "equal_tracking", "method": "sqp", "alpha": alpha, "delta": delta},
                )
            )
        K_k, K_r = FRONT_GAIN * alpha, FRONT_GAIN * (1.0 - alpha)
        scenario = base.with_overrides(
            {
                "duration": duration,
                "controller.kind": "kinematic",
                "controller.K_k": K_k,
                "controller.K_r": K_r,
                "controller.null_space": "bounded",
            }
        )
        runs.append(
            make_run(
                scenario,
                {
                    "study": "equal_tracking",
                    "method": "kinematic",
                    "alpha": alpha,
                    "K_k": K_k,
                    "K_r": K_r,
                },
            )
        )
    return runs


def verdict(summary: RunSummary | None) -> str:
    """``meets`` issue 13's requirements (tracking <= 1 mm, constraint <= 1e-6 m,
    every joint within the speed bound) and stays within the joint limits (as the
    SQP does by construction), ``misses`` (stable, misses one),
    ``diverged`` (tracking error after 1 s > 0.1 m or not finite, or stopped by
    the simulator's divergence monitor), ``failed``."""
    if summary is None:
        return "failed"
    after = summary.tracking_error_max_after_1s_m
    if (
        not (np.isfinite(after) and np.isfinite(summary.W_r))
        or after > DIVERGED_M
        or (summary.stop is not None and summary.stop.reason)
    ):
        return "diverged"
    if (
        summary.tracking_error_max_m <= TRACKING_LIMIT_M
        and summary.constraint_violation_max <= CONSTRAINT_LIMIT_M
        and summary.joint_speed_max_over_bound <= 1.0 + 1e-9
        and summary.joint_limit_violations == 0
    ):
        return "meets"
    return "misses"


#: The row's figures, each read from a run's summary (``None``: not there).
_ROW_FIGURES = {
    "W_k": lambda s: s.W_k,
    "W_r": lambda s: s.W_r,
    "tracking_error_max_m": lambda s: s.tracking_error_max_m,
    "tracking_error_max_after_1s_m": lambda s: s.tracking_error_max_after_1s_m,
    "constraint_violation_max": lambda s: s.constraint_violation_max,
    "joint_speed_max": lambda s: s.joint_speed_max,
    "joint_speed_max_over_bound": lambda s: s.joint_speed_max_over_bound,
    "torque_saturation_fraction": lambda s: None if s.saturation is None else s.saturation.fraction,
    "solver_failures": lambda s: s.solver_failures,
    "joint_limit_violations": lambda s: s.joint_limit_violations,
}


def _row(run: Run, record: dict | None) -> dict:
    summary = record_summary(record)
    row = {**run.label, "id": run.id, "verdict": verdict(summary)}
    for key, read in _ROW_FIGURES.items():
        value = read(summary) if summary is not None else None
        row[key] = None if value is None or not np.isfinite(value) else float(value)
    return row


def summarize(runs: Sequence[Run], records: dict[str, dict]) -> dict:
    """The content of ``kinematic_reach.json`` (no I/O).

    ``gains``: one row per K_r run; ``sqp_ends``: the SQP's (W_k, W_r) at alpha = 0
    and 1 per delta; ``fronts``: per delta the SQP rows, and the kinematic front;
    ``dominance``: per delta which kinematic points the SQP runs dominate, and by
    how much at the same alpha (relative differences, SQP minus kinematic).
    """
    rows = [_row(run, records.get(run.id)) for run in runs]
    gains = [r for r in rows if r["study"] == "gains"]
    sqp = [r for r in rows if r["study"] == "equal_tracking" and r["method"] == "sqp"]
    kinematic = [r for r in rows if r["study"] == "equal_tracking" and r["method"] == "kinematic"]
    ends = {}
    for delta in DELTAS:
        by_alpha = {r["alpha"]: r for r in sqp if r["delta"] == delta}
        ends[f"{delta:g}"] = {
            f"alpha={a:g}": {"W_k": by_alpha[a]["W_k"], "W_r": by_alpha[a]["W_r"]}
            for a in (0.0, 1.0)
            if a in by_alpha
        }
    reference = {
        loop: next((r for r in gains if r["loop"] == loop and r["K_r"] == 0.0), None)
        for loop in LOOPS
    }
    for row in gains:
        ref = reference[row["loop"]]
        row["W_r_gain_over_K_r_0"] = (
            row["W_r"] - ref["W_r"]
            if row["W_r"] is not None and ref and ref["W_r"] is not None
            else None
        )
        for delta, end in ends.items():
            a0, a1 = end.get("alpha=0"), end.get("alpha=1")
            row[f"W_r_over_sqp_alpha0_delta{delta}"] = _ratio(row["W_r"], a0, "W_r")
            row[f"W_k_over_sqp_alpha1_delta{delta}"] = _ratio(row["W_k"], a1, "W_k")
    dominance = {}
    kin_points = _points(kinematic)
    gain_points = [r for r in gains if r["loop"] == "ideal" and r["verdict"] == "meets"]
    for delta in DELTAS:
        front = [r for r in sqp if r["delta"] == delta]
        reference_points = _points(front)
        same_alpha = []
        for k in kinematic:
            s = next((r for r in front if r["alpha"] == k["alpha"]), None)
            same_alpha.append(
                {"alpha": k["alpha"], "W_k": _relative(s, k, "W_k"), "W_r": _relative(s, k, "W_r")}
            )
        dominance[f"{delta:g}"] = {
            "kinematic_front_dominated": _flags(kin_points, reference_points),
            "gain_sweep_dominated": _flags(_points(gain_points), reference_points),
            "gain_sweep_K_r": [r["K_r"] for r in gain_points],
            "same_alpha_relative": same_alpha,
            "sqp_tracking_error_max_m": _max(r["tracking_error_max_m"] for r in front),
            "sqp_failed_steps": int(sum(r["solver_failures"] or 0 for r in front)),
        }
    return {
        "gains": gains,
        "sqp_ends": ends,
        "fronts": {
            "sqp": sqp,
            "kinematic": kinematic,
            "kinematic_tracking_error_max_m": _max(r["tracking_error_max_m"] for r in kinematic),
        },
        "dominance": dominance,
        "front_gain": FRONT_GAIN,
        "duration": runs[0].scenario.duration if runs else None,
    }


def _ratio(value, end, key):
    if value is None or not end or end[key] is None:
        return None
    return value / end[key]


def _relative(sqp_row, kin_row, key):
    if not sqp_row or sqp_row[key] is None or kin_row[key] is None:
        return None
    return (sqp_row[key] - kin_row[key]) / abs(kin_row[key])


def _max(values):
    values = [v for v in values if v is not None]
    return max(values) if values else None


def _points(rows) -> np.ndarray:
    return np.array(
        [
            (
                r["W_k"] if r["W_k"] is not None else np.nan,
                r["W_r"] if r["W_r"] is not None else np.nan,
            )
            for r in rows
        ]
    ).reshape(-1, 2)


def _flags(candidates: np.ndarray, reference: np.ndarray) -> list[bool | None]:
    finite = np.all(np.isfinite(reference), axis=1)
    if not len(candidates):
        return []
    flags = (
        dominated_by(candidates, reference[finite])
        if finite.any()
        else np.zeros(len(candidates), dtype=bool)
    )
    return [
        None if not np.all(np.isfinite(c)) else bool(f)
        for c, f in zip(candidates, flags, strict=True)
    ]


# --- the report's section ----------------------------------------------------------


def _num(value, fmt: str) -> str:
    return "—" if value is None else format(value, fmt)


def gains_table(summary: dict, delta: str = "0.001") -> list[str]:
    """Markdown table of the K_r sweep (W against the SQP's ends at ``delta``)."""
    lines = [
        "| loop | law | K_r | W_k [m^3 s] | W_r [m^3 s] | W_r - W_r(K_r=0) | "
        f"W_r / SQP alpha=0 | W_k / SQP alpha=1 (delta = {delta} m) | tracking max [mm] | "
        "constraint max [m] | max speed / bound | torque saturation | "
        "joint-limit violations | verdict |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in summary["gains"]:
        sat = r["torque_saturation_fraction"]
        lines.append(
            f"| {r['loop']} | {r['law']} | {r['K_r']:g} | {_num(r['W_k'], '.4e')} | "
            f"{_num(r['W_r'], '.4f')} | {_num(r['W_r_gain_over_K_r_0'], '+.4f')} | "
            f"{_num(r[f'W_r_over_sqp_alpha0_delta{delta}'], '.4f')} | "
            f"{_num(r[f'W_k_over_sqp_alpha1_delta{delta}'], '.3f')} | "
            f"{_num(r['tracking_error_max_m'] and 1e3 * r['tracking_error_max_m'], '.3g')} | "
            f"{_num(r['constraint_violation_max'], '.2g')} | "
            f"{_num(r['joint_speed_max_over_bound'], '.3g')} | "
            f"{'—' if sat is None else f'{100 * sat:.1f} %'} | "
            f"{_num(r['joint_limit_violations'], '.0f')} | {r['verdict']} |"
        )
    return lines


def fronts_table(summary: dict) -> list[str]:
    """Markdown table: per alpha the SQP at each delta and the kinematic front."""
    sqp, kin = summary["fronts"]["sqp"], summary["fronts"]["kinematic"]
    header = "| alpha | " + " | ".join(f"SQP delta = {d:g} m: W_k, W_r" for d in DELTAS)
    lines = [
        header + " | kinematic (bounded): W_k, W_r, verdict |",
        "|---:|" + "---|" * (len(DELTAS) + 1),
    ]
    for k in kin:
        cells = []
        for delta in DELTAS:
            s = next((r for r in sqp if r["delta"] == delta and r["alpha"] == k["alpha"]), None)
            cells.append("—" if not s or s["W_k"] is None else f"{s['W_k']:.4e}, {s['W_r']:.4f}")
        cells.append("—" if k["W_k"] is None else f"{k['W_k']:.4e}, {k['W_r']:.4f}, {k['verdict']}")
        lines.append(f"| {k['alpha']:g} | " + " | ".join(cells) + " |")
    return lines


def answer(summary: dict) -> list[str]:
    """Bullets answering the two questions, computed from the numbers."""
    notes = []
    gains = summary["gains"]
    for loop in LOOPS:
        for law in LAWS:
            chosen = [r for r in gains if r["loop"] == loop and r["law"] == law and r["K_r"] > 0]
            if not chosen:
                continue
            meets = [r["K_r"] for r in chosen if r["verdict"] == "meets"]
            diverged = [r["K_r"] for r in chosen if r["verdict"] == "diverged"]
            best = max(
                (r for r in chosen if r["verdict"] != "diverged" and r["W_r"]),
                key=lambda r: r["W_r"],
                default=None,
            )
            text = f"**{loop} loop, {law} law**: meets every requirement at " + (
                f"{len(meets)} of {len(chosen)} gains (K_r = "
                + ", ".join(f"{g:g}" for g in meets)
                + ")"
                if meets
                else "no gain"
            )
            text += (
                f"; diverges from K_r = {min(diverged):g}"
                if diverged
                else f"; diverges at no gain up to {max(r['K_r'] for r in chosen):g}"
            )
            if best is not None:
                text += (
                    f"; the highest W_r without diverging is {best['W_r']:.4f} m^3 s "
                    f"(K_r = {best['K_r']:g}, {best['verdict']})."
                )
            notes.append(text)
    ends = summary["sqp_ends"]
    bounded = [
        r
        for r in gains
        if r["loop"] == "ideal" and r["law"] == "bounded" and r["verdict"] == "meets" and r["W_r"]
    ]
    kin = [k for k in summary["fronts"]["kinematic"] if k["W_k"] is not None]
    if bounded and ends:
        best = max(bounded, key=lambda r: r["W_r"])
        parts = [
            f"{best['W_r'] / e['alpha=0']['W_r']:.4f} of the SQP's alpha = 0 W_r at delta = {d} m"
            for d, e in ends.items()
            if e.get("alpha=0") and e["alpha=0"]["W_r"]
        ]
        text = (
            f"**Reach (ideal loop, bounded law)**: W_r {best['W_r']:.4f} m^3 s at "
            f"K_r = {best['K_r']:g}: " + "; ".join(parts) + "."
        )
        top = max(kin, key=lambda k: k["W_k"], default=None)
        if top is not None:
            parts = [
                f"{top['W_k'] / e['alpha=1']['W_k']:.4f} at delta = {d} m"
                for d, e in ends.items()
                if e.get("alpha=1") and e["alpha=1"]["W_k"]
            ]
            text += (
                f" With K_k = {top['K_k']:g} (alpha = {top['alpha']:g} of the "
                f"kinematic front) W_k reaches {top['W_k']:.4e} m^3 s: "
                + "; ".join(parts)
                + " of the SQP's alpha = 1 W_k."
            )
        notes.append(text)
    kin_error = summary["fronts"]["kinematic_tracking_error_max_m"]
    for delta, d in summary["dominance"].items():
        flags = [f for f in d["kinematic_front_dominated"] if f is not None]
        sweep = [f for f in d["gain_sweep_dominated"] if f is not None]
        rel_k = [e["W_k"] for e in d["same_alpha_relative"] if e["W_k"] is not None]
        rel_r = [e["W_r"] for e in d["same_alpha_relative"] if e["W_r"] is not None]
        error = d["sqp_tracking_error_max_m"]
        text = (
            f"**delta = {delta} m** (SQP tracking max "
            f"{_num(error and 1e3 * error, '.4f')} mm, kinematic "
            f"{_num(kin_error and 1e3 * kin_error, '.4f')} mm; "
            f"{d['sqp_failed_steps']} failed SQP steps): the SQP runs dominate "
            f"{sum(flags)} of {len(flags)} kinematic-front points and {sum(sweep)} of "
            f"{len(sweep)} K_r-sweep points (ideal loop, meeting the requirements)"
        )
        free = [
            k
            for k, f in zip(
                summary["fronts"]["kinematic"], d["kinematic_front_dominated"], strict=True
            )
            if f is False
        ]
        if free:
            text += "; not dominated: the kinematic front at alpha = " + ", ".join(
                f"{k['alpha']:g}" for k in free
            )
            outside = [k["alpha"] for k in free if k["joint_limit_violations"]]
            if outside:
                text += (
                    " (of which alpha = "
                    + ", ".join(f"{a:g}" for a in outside)
                    + " leave the joint limits, which the SQP keeps: not a fair win)"
                )
        if rel_k and rel_r:
            text += (
                f"; at the same alpha the SQP's W_k differs by "
                f"{100 * min(rel_k):+.2f} .. {100 * max(rel_k):+.2f} % and its W_r by "
                f"{100 * min(rel_r):+.3f} .. {100 * max(rel_r):+.3f} %"
            )
        notes.append(text + ".")
    return notes


def markdown(summary: dict, figures: dict[str, str]) -> list[str]:
    """The report's section (``figures``: name -> path relative to the report)."""
    lines = [
        "## Kinematic control's reach: the K_r sweep and the SQP at equal tracking",
        "",
        "Case I, K_k = 0, both null-space laws (`controller.null_space`: the "
        "paper's `gradient`, and `bounded`: docs/kinematic_stability.md), the ideal "
        "and the dynamic internal loop (with the model's effort limits). Verdict "
        f"`meets`: tracking <= {1e3 * TRACKING_LIMIT_M:g} mm, constraint <= "
        f"{CONSTRAINT_LIMIT_M:g} m, every joint within the speed bound and its "
        "position limits; "
        f"`misses`: stable but misses one; "
        f"`diverged`: tracking error after 1 s > {DIVERGED_M:g} m. "
        f"{summary['duration']:g} s per run.",
        "",
    ]
    if "gains" in figures:
        lines += [f"![K_r sweep]({figures['gains']})", ""]
    lines += gains_table(summary) + [""]
    lines += [
        "SQP fronts at three tube widths beside kinematic control with the bounded "
        f"law at (K_k, K_r) = {summary['front_gain']:g} (alpha, 1 - alpha):",
        "",
    ]
    if "fronts" in figures:
        lines += [f"![Equal tracking]({figures['fronts']})", ""]
    lines += fronts_table(summary) + ["", "Answers:", ""]
    lines += [f"- {note}" for note in answer(summary)]
    return lines + [""]


def write_study(
    directory: Path, runs: Sequence[Run], records: dict[str, dict], report_dir: Path | None = None
) -> dict:
    """``kinematic_reach.json``, ``kinematic_reach.md`` and the two figures under
    ``directory``; returns the summary with ``figures`` and the report's lines
    (``markdown``, links relative to ``report_dir``, default ``directory``'s parent)."""
    from drake_constrained.figures.kinematic_reach import plot_fronts, plot_gains
    from drake_constrained.results import write_json, write_text

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    summary = summarize(runs, records)
    paths = {
        "gains": plot_gains(summary, directory / "kr_sweep.png"),
        "fronts": plot_fronts(summary, directory / "equal_tracking.png"),
    }
    base = Path(report_dir) if report_dir is not None else directory.parent
    relative = {name: str(path.relative_to(base)) for name, path in paths.items()}
    write_json(directory / "kinematic_reach.json", summary)
    own = {name: path.name for name, path in paths.items()}
    write_text(directory / "kinematic_reach.md", "\n".join(markdown(summary, own)))
    return {**summary, "figures": relative, "markdown": markdown(summary, relative)}
