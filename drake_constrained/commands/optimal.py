"""``drake-constrained optimal``: the horizon-optimal trajectory of a scenario, replayed.

The work is :func:`drake_constrained.studies.optimal.solve_scenario`'s. Writes to
``--out`` what ``simulate`` writes (``summary.json`` with the optimum's keys added,
``timeseries.npz``, figures) and ``checkpoint.npz``: the best feasible trajectory
so far, written atomically whenever it improves, so an interrupted solve loses
nothing; the same command run again resumes from it (same settings only).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from drake_constrained.commands._scenario_args import (
    _number,
    add_scenario_arguments,
    check_memory,
    scenario_from_args,
)
from drake_constrained.commands.pareto import _count


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from drake_constrained.studies.optimal import SOLVERS, STARTS

    add_scenario_arguments(parser, controller=False)
    parser.add_argument("--alpha", type=_number, help="weight of w_k, in [0, 1]")
    parser.add_argument("--horizon", type=_number, metavar="S",
                        help="optimise over [0, S] (default: the task's duration)")
    parser.add_argument("--start", choices=STARTS, default="sqp",
                        help="the warm start (default: the per-step SQP run)")
    parser.add_argument("--solver", choices=SOLVERS, default="ipopt")
    parser.add_argument("--window", type=_count, metavar="KNOTS",
                        help="overlapping sub-horizons of KNOTS steps swept to "
                             "convergence (default: one program over the horizon)")
    parser.add_argument("--time-limit", type=_number, metavar="S",
                        help="stop the solve after S seconds (the best feasible "
                             "trajectory so far is kept)")
    parser.add_argument("--seed", type=int, default=0,
                        help="of the perturbed and reconfigured starts")
    parser.add_argument("--target-time", type=_number, default=1.0, metavar="S",
                        help="the reconfigured start heads for the best configuration "
                             "found at t = S (default 1 s)")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR",
                        help="output folder (a checkpoint there is resumed)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def run(args) -> int:
    import numpy as np

    from drake_constrained.errors import ValidationError
    from drake_constrained.results import check_output_folder, write_npz, write_simulation
    from drake_constrained.scenario import check_scenario, to_dict
    from drake_constrained.studies.optimal import solve_scenario

    if args.alpha is not None:
        args.set = [*args.set, f"controller.alpha={args.alpha!r}"]
    scenario = scenario_from_args(args)
    arm = check_scenario(scenario)
    check_output_folder(args.out)
    check_memory(args, scenario)  # the SQP warm start's logs, at least
    if args.time_limit is not None and not args.time_limit > 0:
        raise ValidationError("--time-limit", args.time_limit, "a time > 0 [s]")
    identity = json.dumps({"scenario": to_dict(scenario), "horizon": args.horizon,
                           "start": args.start, "seed": args.seed,
                           "target_time": args.target_time}, sort_keys=True)
    path = args.out / "checkpoint.npz"
    resume = None
    if path.is_file():
        with np.load(path) as saved:
            if str(saved["identity"]) == identity:
                resume = saved["theta"]
                if not args.quiet:
                    print(f"resuming from {path} (J = {float(saved['objective']):.10g})",
                          file=sys.stderr)

    def checkpoint(theta, info):
        write_npz(path, {"theta": theta, "objective": info["objective"],
                         "identity": identity})

    def progress(info):
        if args.quiet:
            return
        if "start" in info:
            print(f"optimal: the {info['start']} start: knot {info['knot']}",
                  file=sys.stderr)
            return
        where = (f"sweep {info['sweep']} knots {info['window'][0]}-{info['window'][1]}"
                 if "sweep" in info else f"{info['iterates']} evaluations")
        value = info.get("objective")
        shown = f"J = {value:.10g}" if value is not None else "not yet feasible"
        print(f"optimal: {where}: {shown} ({info['wall_time_s']:.0f} s)", file=sys.stderr)

    done = solve_scenario(scenario, start=args.start, horizon=args.horizon,
                          window=args.window, solver=args.solver,
                          time_limit=args.time_limit, seed=args.seed,
                          target_time=args.target_time, resume=resume,
                          checkpoint=checkpoint, progress=progress, arm=arm)
    written = write_simulation(done.result, args.out, q_lower=arm.q_lower,
                               q_upper=arm.q_upper, plots=not args.no_plots)
    s = done.result.summary
    print(f"{scenario.name} [optimal, alpha = {s['alpha']:g}]: J = {s['objective']:.10g} "
          f"(SQP {s['sqp_objective']:.10g}, gain {s['gain_over_sqp']:+.3e}), W_k = "
          f"{s['W_k']:.4e} m^3 s, W_r = {s['W_r']:.4f} m^3 s, {s['solver']} "
          f"{s['solver_status']}, {s['optimal_wall_time_s']:.1f} s")
    print(f"wrote {written['summary'].parent}")
    return 0
