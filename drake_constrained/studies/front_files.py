"""The files of one front's study and its table: ``pareto.json``, ``pareto.png``,
``comparison.json`` and ``comparison.md``.

Only :func:`write_study` touches files; :func:`comparison_markdown` is the rows of
:func:`~.front_summary.comparison_rows` as a Markdown table (and the SQP against
the QP and the horizon optimum); :func:`describe` one line of counts.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from drake_constrained.studies.front_summary import (
    COMPARISON_FIELDS,
    comparison_rows,
    optimal_gaps,
    paired_by_alpha,
    pareto_summary,
)


class StudyFiles(NamedTuple):
    summary: dict  # the content of pareto.json
    rows: list[dict]  # the content of comparison.json's "rows"
    paths: list[Path]


def write_study(
    out: Path, runs, records: dict, settings: dict, title: str, exclude_degraded: bool = False
) -> StudyFiles:
    """Write pareto.json, pareto.png, comparison.json and comparison.md to ``out``
    (``exclude_degraded``: see :func:`pareto_summary`)."""
    from drake_constrained.figures.front import plot_front
    from drake_constrained.results import write_json

    out.mkdir(parents=True, exist_ok=True)
    summary = pareto_summary(runs, records, settings, exclude_degraded)
    rows = comparison_rows(runs, records)
    pairs = paired_by_alpha(runs, records)
    gaps = optimal_gaps(summary)
    contents = {"rows": rows, "units": COMPARISON_FIELDS, "sqp_vs_qp": pairs, "settings": settings}
    if gaps:
        contents["sqp_vs_optimal"] = gaps
    paths = [
        write_json(out / "pareto.json", summary),
        plot_front(summary, out / "pareto.png", title),
        write_json(out / "comparison.json", contents),
    ]
    paths.append(_write_markdown(out / "comparison.md", rows, title, pairs, gaps))
    return StudyFiles(summary, rows, paths)


def _steps_cell(row: dict) -> str:
    """Failed steps, and the accepted inaccurate ones (SNOPT info 3) when any."""
    cell = _fmt(row["solver_failures"], 1, ".0f")
    if row.get("inaccurate_steps"):
        cell += f" (+{row['inaccurate_steps']:.0f} inaccurate)"
    return cell


def _fmt(value, scale: float = 1.0, spec: str = ".3f") -> str:
    return "—" if value is None else format(value * scale, spec)


def optimal_gap_markdown(gaps: list[dict]) -> list[str]:
    """The SQP against the horizon optimum, one line per alpha (Markdown lines)."""
    if not gaps:
        return []
    lines = [
        "| alpha | horizon [s] | SQP W_k | optimum W_k | SQP W_r | optimum W_r | "
        "SQP J | optimum J | gap [%] | bound J | gap to bound [%] | found by | "
        "dominates | solver | solve [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for g in gaps:
        bound = "—" if g.get("upper_bound") is None else f"{g['upper_bound']:.9g}"
        to_bound = (
            "—" if g.get("gap_to_bound_percent") is None else f"{g['gap_to_bound_percent']:.2f}"
        )
        dominated = ", ".join(g.get("dominates") or []) or "—"
        lines.append(
            f"| {g['alpha']:g} | {g['horizon_s']:g} | {g['sqp_W_k']:.6e} | "
            f"{g['optimal_W_k']:.6e} | {g['sqp_W_r']:.7f} | {g['optimal_W_r']:.7f} | "
            f"{g['sqp_objective']:.9g} | {g['optimal_objective']:.9g} | "
            f"{g['gap_percent']:+.2e} | {bound} | {to_bound} | {g.get('start') or '—'} | "
            f"{dominated} | {g['solver_status']} | {g['wall_time_s']:.0f} |"
        )
    return lines


def comparison_markdown(
    rows: list[dict], title: str, pairs: list[dict] = (), gaps: list[dict] = ()
) -> str:
    """``comparison.md``: the rows as a Markdown table, then SQP and QP at equal alpha."""
    lines = [
        f"# Comparison of methods: {title}",
        "",
        "W in m^3 s; tracking error |p_d - p_e| in mm; constraint violation max "
        "|f| in mm (plane/point/rcm kinds) or, for body, m/s of A x at the "
        "configuration the controller holds it (theta_n, or the predicted "
        "theta~ = theta_n + T x of the SQP's eq. 40); solve time per control step "
        "in ms. Rows over all alphas: median of W_k, W_r, RMS error and median "
        "solve time; maximum of the maxima and of p95; sum of failed steps.",
        "",
        "| method | variant | W_k | W_r | error max | error RMS | violation max | "
        "solve median | solve p95 | failed steps | failed runs |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        kind = row.get("constraint_violation_kind") or ""
        body = kind.startswith("velocity")
        violation = _fmt(row["constraint_violation_max"], 1.0 if body else 1e3, ".2e")
        if body and row["constraint_violation_max"] is not None:
            # Which residual: at theta_n, or at the predicted theta_n + T theta_dot.
            violation += " at theta~" if "eq. 40" in kind else " at theta_n"
        lines.append(
            f"| {row['method']} | {row['variant']} | {_fmt(row['W_k'], 1, '.4e')} | "
            f"{_fmt(row['W_r'], 1, '.4f')} | {_fmt(row['tracking_error_max_m'], 1e3)} | "
            f"{_fmt(row['tracking_error_rms_m'], 1e3)} | {violation} | "
            f"{_fmt(row['solve_time_ms_median'], 1, '.2f')} | "
            f"{_fmt(row['solve_time_ms_p95'], 1, '.2f')} | "
            f"{_steps_cell(row)} | {row['runs_failed']}/{row['runs']} |"
        )
    if pairs:
        lines += [
            "",
            "## SQP and QP at equal alpha (the same run of the sweep)",
            "",
            "| alpha | SQP W_k | QP W_k | QP/SQP - 1 | SQP W_r | QP W_r | QP/SQP - 1 | "
            "SQP step median [ms] | QP step median [ms] |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for p in pairs:
            lines.append(
                f"| {p['alpha']:g} | {p['sqp_W_k']:.4e} | {p['qp_W_k']:.4e} | "
                f"{_fmt(p['dW_k'], 1, '+.2e')} | {p['sqp_W_r']:.4f} | {p['qp_W_r']:.4f} | "
                f"{_fmt(p['dW_r'], 1, '+.2e')} | {p['sqp_step_ms_median']:.2f} | "
                f"{p['qp_step_ms_median']:.2f} |"
            )
    if gaps:
        lines += [
            "",
            "## SQP against the horizon optimum (`optimal`)",
            "",
            "J = a_k W_k + a_r W_r with the SQP program's weights (alpha, 1 - alpha "
            "for the paper's problem) over the horizon; gap = J_optimum / J_SQP - 1; "
            "bound: the reach-limited decoupled upper bound (studies/bound.py), "
            "gap to bound = 1 - J_optimum / J_bound; dominates: the per-step points "
            "the optimum beats in both W_k and W_r.",
            "",
        ]
        lines += optimal_gap_markdown(gaps)
    errors = [row for row in rows if row.get("error")]
    if errors:
        lines += ["", "Failed runs (first error per row):", ""]
        lines += [f"- {row['method']} {row['variant']}: {row['error']}" for row in errors]
    return "\n".join(lines) + "\n"


def _write_markdown(
    path: Path, rows: list[dict], title: str, pairs: list[dict] = (), gaps: list[dict] = ()
) -> Path:
    from drake_constrained.results import write_text

    return write_text(path, comparison_markdown(rows, title, pairs, gaps))


def describe(summary: dict) -> str:
    """One line of counts for the terminal and the report."""
    kinematic = summary.get("kinematic", [])
    dominated = sum(1 for e in kinematic if e["dominated"])
    span = summary.get("front_alpha_range")
    span_text = f", front alpha in [{span[0]:g}, {span[1]:g}]" if span else ""
    failed = f", {summary['n_failed']} failed" if summary.get("n_failed") else ""
    if summary.get("n_degraded"):
        left_out = " (left out of the front)" if summary.get("exclude_degraded") else ""
        failed += f", {summary['n_degraded']} degraded{left_out}"
    return (
        f"{summary['n_non_dominated']} non-dominated, {summary['n_dominated']} "
        f"dominated of {len(summary['runs'])} SQP alpha runs{failed}{span_text}; "
        f"kinematic control dominated: {dominated} of {len(kinematic)}"
    )
