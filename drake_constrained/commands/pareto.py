"""``drake-constrained pareto``: sweep alpha on one scenario, draw the Pareto front.

Runs the SQP controller for alpha = 0, 1/(n-1), ..., 1 and kinematic control for
the four Table 2 gain sets (``--methods`` adds the QP sweep and the diffik
baselines), in parallel (:mod:`~drake_constrained.studies.sweep`), then writes to ``--out``:

- ``runs/<id>.json`` (+ ``.npz``): one record per run, saved as it ends; running
  the same command again skips the runs already done with the same settings;
- ``pareto.json``: the alpha runs flagged non-dominated, the kinematic points
  flagged dominated, the counts and the settings (:func:`.front.pareto_summary`);
- ``pareto.png``: the paper's Figure 8 / 10;
- ``comparison.json``, ``comparison.md``: one row per method (:func:`.front.comparison_rows`).

Exit code 0, or 1 when some runs failed (their errors are in the records and in
``pareto.json``; every other output is still written), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NamedTuple

from drake_constrained.commands._scenario_args import (
    add_scenario_arguments,
    scenario_from_args,
)


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _alphas(text: str) -> int:
    value = _count(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"expected at least 2 alpha values, got {value}")
    return value


def _methods(text: str) -> tuple[str, ...]:
    from drake_constrained.errors import ValidationError
    from drake_constrained.studies.front import parse_methods

    try:
        return parse_methods(text)
    except ValidationError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_execution_arguments(parser: argparse.ArgumentParser) -> None:
    """--workers, --scheduler, --quiet (shared with ``reproduce``)."""
    parser.add_argument("--workers", type=_count, metavar="N",
                        help="local worker processes (default: all cores); with "
                             "--scheduler, runs kept in flight")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run on a dask.distributed scheduler, e.g. "
                             "tcp://127.0.0.1:8786")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser, controller=False)
    parser.add_argument("--alphas", type=_alphas, default=101, metavar="N",
                        help="number of alpha values in [0, 1] (default 101)")
    parser.add_argument("--methods", type=_methods, default=("sqp", "kinematic"),
                        metavar="LIST",
                        help="comma-separated of sqp, qp, kinematic, diffik, "
                             "diffik-constrained (default sqp,kinematic: the paper's "
                             "figure)")
    add_execution_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="output folder (created if missing; reused to resume)")


class StudyFiles(NamedTuple):
    summary: dict  # the content of pareto.json
    rows: list[dict]  # the content of comparison.json's "rows"
    paths: list[Path]


def write_study(out: Path, runs, records: dict, settings: dict, title: str) -> StudyFiles:
    """Write pareto.json, pareto.png, comparison.json and comparison.md to ``out``."""
    from drake_constrained.figures.front import plot_front
    from drake_constrained.results import write_json
    from drake_constrained.studies.front import (
        COMPARISON_FIELDS,
        comparison_rows,
        paired_by_alpha,
        pareto_summary,
    )

    out.mkdir(parents=True, exist_ok=True)
    summary = pareto_summary(runs, records, settings)
    rows = comparison_rows(runs, records)
    pairs = paired_by_alpha(runs, records)
    paths = [write_json(out / "pareto.json", summary),
             plot_front(summary, out / "pareto.png", title),
             write_json(out / "comparison.json", {"rows": rows, "units": COMPARISON_FIELDS,
                                                  "sqp_vs_qp": pairs, "settings": settings})]
    paths.append(_write_markdown(out / "comparison.md", rows, title, pairs))
    return StudyFiles(summary, rows, paths)


def _fmt(value, scale: float = 1.0, spec: str = ".3f") -> str:
    return "—" if value is None else format(value * scale, spec)


def comparison_markdown(rows: list[dict], title: str, pairs: list[dict] = ()) -> str:
    """``comparison.md``: the rows as a Markdown table, then SQP and QP at equal alpha."""
    lines = [f"# Comparison of methods: {title}", "",
             "W in m^3 s; tracking error |p_d - p_e| in mm; constraint violation max "
             "|f| in mm (plane/point kinds) or m/s (body); solve time per control step "
             "in ms. Rows over all alphas: median of W_k, W_r, RMS error and median "
             "solve time; maximum of the maxima and of p95; sum of failed steps.", "",
             "| method | variant | W_k | W_r | error max | error RMS | violation max | "
             "solve median | solve p95 | failed steps | failed runs |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        body = row.get("constraint_violation_kind") == "velocity [m/s]"
        violation = _fmt(row["constraint_violation_max"], 1.0 if body else 1e3, ".2e")
        lines.append(
            f"| {row['method']} | {row['variant']} | {_fmt(row['W_k'], 1, '.4e')} | "
            f"{_fmt(row['W_r'], 1, '.4f')} | {_fmt(row['tracking_error_max_m'], 1e3)} | "
            f"{_fmt(row['tracking_error_rms_m'], 1e3)} | {violation} | "
            f"{_fmt(row['solve_time_ms_median'], 1, '.2f')} | "
            f"{_fmt(row['solve_time_ms_p95'], 1, '.2f')} | "
            f"{_fmt(row['solver_failures'], 1, '.0f')} | {row['runs_failed']}/{row['runs']} |")
    if pairs:
        lines += ["", "## SQP and QP at equal alpha (the same run of the sweep)", "",
                  "| alpha | SQP W_k | QP W_k | QP/SQP - 1 | SQP W_r | QP W_r | QP/SQP - 1 | "
                  "SQP step median [ms] | QP step median [ms] |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for p in pairs:
            lines.append(
                f"| {p['alpha']:g} | {p['sqp_W_k']:.4e} | {p['qp_W_k']:.4e} | "
                f"{_fmt(p['dW_k'], 1, '+.2e')} | {p['sqp_W_r']:.4f} | {p['qp_W_r']:.4f} | "
                f"{_fmt(p['dW_r'], 1, '+.2e')} | {p['sqp_step_ms_median']:.2f} | "
                f"{p['qp_step_ms_median']:.2f} |")
    errors = [row for row in rows if row.get("error")]
    if errors:
        lines += ["", "Failed runs (first error per row):", ""]
        lines += [f"- {row['method']} {row['variant']}: {row['error']}" for row in errors]
    return "\n".join(lines) + "\n"


def _write_markdown(path: Path, rows: list[dict], title: str, pairs: list[dict] = ()
                    ) -> Path:
    from drake_constrained.results import write_text

    return write_text(path, comparison_markdown(rows, title, pairs))


def describe(summary: dict) -> str:
    """One line of counts for the terminal and the report."""
    kinematic = summary.get("kinematic", [])
    dominated = sum(1 for e in kinematic if e["dominated"])
    span = summary.get("front_alpha_range")
    span_text = f", front alpha in [{span[0]:g}, {span[1]:g}]" if span else ""
    failed = f", {summary['n_failed']} failed" if summary.get("n_failed") else ""
    return (f"{summary['n_non_dominated']} non-dominated, {summary['n_dominated']} "
            f"dominated of {len(summary['runs'])} SQP alpha runs{failed}{span_text}; "
            f"kinematic control dominated: {dominated} of {len(kinematic)}")


def run(args) -> int:
    from drake_constrained.studies.front import alpha_grid, study_runs, study_settings
    from drake_constrained.studies.sweep import run_sweep

    base = scenario_from_args(args)
    alphas = alpha_grid(args.alphas)
    runs = study_runs(base, alphas, args.methods)
    outcome = run_sweep(runs, args.out, workers=args.workers, scheduler=args.scheduler,
                        quiet=args.quiet, description=base.name)
    settings = study_settings(base, alphas, args.methods)
    files = write_study(args.out, runs, outcome.records, settings, base.name)
    print(f"{base.name}: {outcome.computed} runs computed, {outcome.reused} reused, "
          f"{outcome.wall_time_s:.1f} s")
    print(f"{base.name}: {describe(files.summary)}")
    for path in files.paths:
        print(f"wrote {path}")
    failed = [r for r in outcome.records.values() if r["status"] == "failed"]
    if failed:
        print(f"{base.name}: {len(failed)} runs failed (see their records under "
              f"{args.out / 'runs'})", file=sys.stderr)
        return 1
    return 0
