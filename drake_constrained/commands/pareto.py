"""``drake-constrained pareto``: sweep alpha on one scenario, draw the Pareto front.

Runs the SQP controller for alpha = 0, 1/(n-1), ..., 1 and kinematic control for
the four Table 2 gain sets (``--methods`` adds the QP sweep and the diffik
baselines), in parallel (:mod:`~drake_constrained.studies.sweep`), then writes to ``--out``:

- ``runs/<id>.json`` (+ ``.npz``): one record per run, saved as it ends; running
  the same command again skips the runs already done with the same settings
  (verified by checksum; damaged ones are recomputed), and several processes
  running it on one ``--out`` (one machine or several) split the runs;
- ``pareto.json``: the alpha runs flagged non-dominated, the kinematic points
  flagged dominated, every run flagged ``degraded`` or not (``--exclude-degraded``
  leaves degraded runs out of the front), the counts and the settings
  (:func:`.front_summary.pareto_summary`);
- ``pareto.png``: the paper's Figure 8 / 10;
- ``comparison.json``, ``comparison.md``: one row per method
  (:func:`.front_summary.comparison_rows`).

Exit code 0, or 1 when some runs failed (their errors are in the records and in
``pareto.json``; every other output is still written, or a result could not be
written, or the dask scheduler went away), 2 for bad input (an unwritable
``--out`` included, refused before any run), 130 on Ctrl-C, 143 on SIGTERM and
129 on SIGHUP (the runs in flight are stopped, the finished ones kept: the same
command resumes).
"""

from __future__ import annotations

import argparse
import os
import sys

from drake_constrained.commands._scenario_args import (
    RESUMABLE_OUT,
    add_output_folder,
    add_scenario_arguments,
    alpha_count,
    check_memory,
    finite_number,
    number,
    positive_count,
    scenario_from_args,
)

_seconds = finite_number("number of seconds")
_positive = finite_number("number")


def _methods(text: str) -> tuple[str, ...]:
    from drake_constrained.errors import ValidationError
    from drake_constrained.studies.front import parse_methods

    try:  # names only: a user's module is imported (if allowed) by run()
        return parse_methods(text, load=False)
    except ValidationError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_execution_arguments(parser: argparse.ArgumentParser) -> None:
    """--workers, --scheduler, --claim-timeout, --quiet (shared with ``reproduce``)."""
    from drake_constrained.studies.claims import DEFAULT_STALE_AFTER_S

    parser.add_argument(
        "--workers",
        type=positive_count,
        metavar="N",
        help="local worker processes (default: all cores); with --scheduler, runs kept in flight",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on a dask.distributed scheduler, e.g. tcp://127.0.0.1:8786",
    )
    parser.add_argument(
        "--claim-timeout",
        type=_seconds,
        default=DEFAULT_STALE_AFTER_S,
        metavar="SECONDS",
        help="with several processes on one --out: take over a run "
        "whose claim another machine has not refreshed for this "
        f"long (default {DEFAULT_STALE_AFTER_S:g}; on this "
        "machine a dead owner's claims are taken over at once)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _alpha_list(text: str) -> tuple[float, ...]:
    try:
        values = tuple(number(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected alphas like 0,0.5,1, got {text!r}") from None
    if not values or not all(0.0 <= v <= 1.0 for v in values):
        raise argparse.ArgumentTypeError(f"expected alphas in [0, 1], got {text!r}")
    return values


def add_optimal_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``optimal`` runs of ``--methods optimal``."""
    from drake_constrained.studies.optimal import STARTS

    group = parser.add_argument_group("horizon optimum (--methods optimal)")
    group.add_argument(
        "--optimal-alphas",
        type=_alpha_list,
        metavar="LIST",
        help="alphas of the optimal runs (default 0,0.5,1)",
    )
    group.add_argument(
        "--optimal-horizon",
        type=_positive,
        metavar="S",
        help="optimise over [0, S] only (default the whole task; a "
        "shorter optimum is compared with the SQP over the same "
        "S and not drawn on the task's front)",
    )
    group.add_argument(
        "--optimal-window",
        type=positive_count,
        metavar="KNOTS",
        help="overlapping sub-horizons of KNOTS steps (default one program)",
    )
    group.add_argument(
        "--optimal-time-limit",
        type=_positive,
        metavar="S",
        help="wall-time limit of each optimal solve",
    )
    group.add_argument(
        "--optimal-start",
        metavar="START",
        choices=STARTS,
        help="solve the optimal runs from this one start (--search local: "
        "sqp, the optimum in the SQP's basin; reconfigured, into the "
        "best basin found at 1 s) instead of the global search "
        "(default, docs/optimal.md)",
    )


def optimal_options(args) -> tuple[tuple[float, ...], dict]:
    """(alphas, options of solve_scenario) from the ``--optimal-*`` arguments."""
    options = {
        key: value
        for key, value in (
            ("horizon", args.optimal_horizon),
            ("window", args.optimal_window),
            ("time_limit", args.optimal_time_limit),
            ("start", args.optimal_start),
        )
        if value is not None
    }
    if "start" in options:
        options["search"] = "local"  # one named start; the default is the global search
    return args.optimal_alphas or (0.0, 0.5, 1.0), options


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser, controller=False)
    parser.add_argument(
        "--alphas",
        type=alpha_count,
        default=101,
        metavar="N",
        help="number of alpha values in [0, 1] (default 101)",
    )
    parser.add_argument(
        "--methods",
        type=_methods,
        default=("sqp", "kinematic"),
        metavar="LIST",
        help="comma-separated of sqp, qp, kinematic, diffik, "
        "diffik-constrained, optimal (the horizon optimum, minutes "
        "per alpha) and importable package.module:Class "
        "controllers (default sqp,kinematic: the paper's figure)",
    )
    parser.add_argument(
        "--exclude-degraded",
        action="store_true",
        help="leave runs that used the fallback at some steps out of "
        "the front and of every dominance (they are still "
        "listed, marked degraded)",
    )
    add_optimal_arguments(parser)
    add_execution_arguments(parser)
    add_output_folder(parser, RESUMABLE_OUT)


def run(args) -> int:
    from drake_constrained.results import check_output_folder
    from drake_constrained.studies.front import (
        alpha_grid,
        parse_methods,
        study_runs,
        study_settings,
    )
    from drake_constrained.studies.front_files import describe, write_study
    from drake_constrained.studies.front_summary import optimal_gaps
    from drake_constrained.studies.sweep import run_sweep

    base = scenario_from_args(args)
    methods = parse_methods(args.methods)  # a user's controller loaded, if allowed
    check_output_folder(args.out)
    alphas = alpha_grid(args.alphas)
    optimal_alphas, options = optimal_options(args)
    runs = study_runs(base, alphas, methods, optimal_alphas=optimal_alphas, optimal_options=options)
    # Local workers each hold one run's logs; a cluster's workers are elsewhere.
    at_once = 1 if args.scheduler else min(len(runs), args.workers or os.cpu_count() or 1)
    check_memory(args, max((r.scenario for r in runs), key=lambda s: s.steps), at_once)
    outcome = run_sweep(
        runs,
        args.out,
        workers=args.workers,
        scheduler=args.scheduler,
        quiet=args.quiet,
        description=base.name,
        stale_after=args.claim_timeout,
    )
    settings = study_settings(base, alphas, methods)
    files = write_study(
        args.out, runs, outcome.records, settings, base.name, exclude_degraded=args.exclude_degraded
    )
    shared = f", {outcome.shared} by other processes" if outcome.shared else ""
    print(
        f"{base.name}: {outcome.computed} runs computed, {outcome.reused} reused{shared}, "
        f"{outcome.wall_time_s:.1f} s"
    )
    print(f"{base.name}: {describe(files.summary)}")
    for gap in optimal_gaps(files.summary):
        print(
            f"{base.name}: alpha = {gap['alpha']:g}: optimum J = "
            f"{gap['optimal_objective']:.9g}, SQP {gap['sqp_objective']:.9g}: gap "
            f"{gap['gap_percent']:.2e} % over {gap['horizon_s']:g} s"
        )
    for path in files.paths:
        print(f"wrote {path}")
    failed = [r for r in outcome.records.values() if r["status"] == "failed"]
    if failed:
        print(
            f"{base.name}: {len(failed)} runs failed (see their records under {args.out / 'runs'})",
            file=sys.stderr,
        )
        return 1
    return 0
