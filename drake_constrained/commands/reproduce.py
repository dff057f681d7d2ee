"""``drake-constrained reproduce``: the paper's section 7, both cases, with a report.

The work and the files it writes are
:func:`drake_constrained.studies.reproduction.reproduce`'s. ``--quick`` uses 11 alpha
values and 51 x 51 map grids; the full run 101 and 101. Exit code 0, 1 when some
runs or a replay failed (everything else is written), 130 on Ctrl-C (rerun the same
command to resume).
"""

from __future__ import annotations

import argparse

from drake_constrained.commands._scenario_args import (
    RESUMABLE_OUT,
    add_allow_import,
    add_output_folder,
    alpha_count,
)
from drake_constrained.commands.pareto import add_execution_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quick",
        action="store_true",
        help="11 alpha values and coarser maps (a few minutes on 2 cores)",
    )
    parser.add_argument(
        "--alphas",
        type=alpha_count,
        metavar="N",
        help="number of alpha values (default 101, or 11 with --quick)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a scenario setting for both cases by dotted path, e.g. "
        "controller.delta=0.002 (repeatable; the report lists them)",
    )
    parser.add_argument(
        "--optimal",
        action="store_true",
        help="add the horizon optimum (alpha 0, 0.25, ..., 1 over the "
        "whole task, minutes per run; with --quick alpha 0, 0.5, 1 "
        "over the first 4 s) with its gap table",
    )
    parser.add_argument(
        "--reconfigure",
        action="store_true",
        help="add the SQP with controller.reconfigure=auto at every alpha (the row "
        "'sqp-reconfigure'; docs/reconfigure.md)",
    )
    add_allow_import(parser)
    add_execution_arguments(parser)
    add_output_folder(parser, RESUMABLE_OUT)


def run(args) -> int:
    from drake_constrained.results import check_output_folder
    from drake_constrained.scenario import parse_override
    from drake_constrained.studies.front_files import describe
    from drake_constrained.studies.reproduction import reproduce

    overrides = dict(parse_override(text) for text in args.set)
    check_output_folder(args.out)
    done = reproduce(
        args.out,
        quick=args.quick,
        alphas=args.alphas,
        overrides=overrides,
        workers=args.workers,
        scheduler=args.scheduler,
        quiet=args.quiet,
        stale_after=args.claim_timeout,
        optimal=args.optimal,
        reconfigure=args.reconfigure,
    )
    for name, case in done.cases.items():
        print(f"{name}: {describe(case['summary'])}")
    print(
        f"reproduce: {done.computed} runs computed, {done.reused} reused, {done.wall_time_s:.1f} s"
    )
    print(f"wrote {done.report}")
    return 1 if done.failed else 0
