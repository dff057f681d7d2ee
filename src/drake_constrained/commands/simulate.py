"""``drake-constrained simulate``: one closed-loop run, written to ``--out``."""

from __future__ import annotations

import sys
from pathlib import Path

from drake_constrained.commands._scenario_args import (
    add_scenario_arguments,
    scenario_from_args,
)


def add_arguments(parser):
    add_scenario_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def run(args) -> int:
    from drake_constrained.errors import ValidationError
    from drake_constrained.results import write_simulation
    from drake_constrained.scenario import check_scenario
    from drake_constrained.simulation import simulate

    scenario = scenario_from_args(args)
    arm = check_scenario(scenario)  # model, names, q0 limits, H: before simulating
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValidationError("--out", str(args.out), "a folder, not a file")
    show = not args.quiet and sys.stderr.isatty()

    def progress(fraction: float):
        print(f"\r{scenario.name}: {100 * fraction:5.1f} %", end="", file=sys.stderr)

    result = simulate(scenario=scenario, arm=arm, progress=progress if show else None)
    if show:
        print(file=sys.stderr)
    written = write_simulation(result, args.out, q_lower=arm.q_lower, q_upper=arm.q_upper,
                               plots=not args.no_plots)
    s = result.summary
    print(f"{scenario.name} [{s['controller']}]: W_k = {s['W_k']:.4e} m^3 s, "
          f"W_r = {s['W_r']:.4f} m^3 s, tracking error max "
          f"{1e3 * s['tracking_error_max_m']:.3f} mm, constraint violation max "
          f"{s['constraint_violation_max']:.2e} ({s['constraint_violation_kind']}), "
          f"{s['solver_failures']} failed steps of {s['steps']}")
    print(f"wrote {written['summary'].parent}")
    return 0
