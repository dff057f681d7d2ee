"""``drake-constrained optimal``: the horizon-optimal trajectory of a scenario, replayed.

The work is :func:`drake_constrained.studies.search.solve`'s: ``--search global``
(the default) searches the configuration families and their starts (on
``--workers`` processes or ``--scheduler``), ``--search local --start NAME`` solves
from one start; both add the upper bound (``upper_bound``, ``gap_to_bound``,
``bound``). Writes to ``--out`` what ``simulate`` writes (``summary.json`` with the
optimum's keys added, ``timeseries.npz``, figures), ``checkpoint.npz``: the best
feasible trajectory so far, written atomically whenever it improves, and (global)
``starts/``: each start's outcome, so an interrupted search loses nothing; the
same command run again resumes from them (same settings only).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from drake_constrained.commands._scenario_args import (
    add_output_folder,
    add_scenario_arguments,
    any_number,
    check_memory,
    positive_count,
    scenario_from_args,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from drake_constrained.solvers import HORIZON_SOLVERS
    from drake_constrained.studies.optimal import STARTS

    add_scenario_arguments(parser, controller=False)
    parser.add_argument("--alpha", type=any_number, help="weight of w_k, in [0, 1]")
    parser.add_argument(
        "--horizon",
        type=any_number,
        metavar="S",
        help="optimise over [0, S] (default: the task's duration)",
    )
    parser.add_argument(
        "--search",
        metavar="KIND",
        help="global (default: the configuration families and their starts) or local (one --start)",
    )
    parser.add_argument(
        "--start",
        choices=STARTS,
        help="the warm start of --search local (default: the per-step SQP run)",
    )
    parser.add_argument(
        "--cheap",
        action="store_true",
        help="global: two sample times, few restarts, one plan per family",
    )
    parser.add_argument(
        "--workers",
        type=positive_count,
        metavar="N",
        help="global: local processes for the starts (default 2)",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="global: run the starts on a dask.distributed scheduler",
    )
    parser.add_argument("--solver", choices=HORIZON_SOLVERS, default="ipopt")
    parser.add_argument(
        "--window",
        type=positive_count,
        metavar="KNOTS",
        help="overlapping sub-horizons of KNOTS steps swept to "
        "convergence (default: local one program over the horizon, "
        "global 300)",
    )
    parser.add_argument(
        "--time-limit",
        type=any_number,
        metavar="S",
        help="stop the solve (global: the polish, default 300 s) "
        "after S seconds (the best feasible trajectory so far is "
        "kept)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="of the perturbed and reconfigured starts"
    )
    parser.add_argument(
        "--target-time",
        type=any_number,
        default=1.0,
        metavar="S",
        help="the reconfigured start heads for the best configuration found at t = S (default 1 s)",
    )
    parser.add_argument(
        "--torque",
        metavar="KIND",
        help="off (default: the kinematic program), gravity (gravity's load within "
        "0.95 of each effort limit at every knot) or servo (gravity and the servo's "
        "request within 0.995 of them): the optimum the dynamic loop can follow; "
        "with servo or gravity --internal-loop dynamic replays it behind the servo",
    )
    add_output_folder(parser, "output folder (a checkpoint there is resumed)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def _resume(path, identity: str, quiet: bool):
    """The checkpoint's trajectory when ``path`` holds one of the same command
    (``identity``), else None."""
    import numpy as np

    if not path.is_file():
        return None
    with np.load(path) as saved:
        if str(saved["identity"]) != identity:
            return None
        if not quiet:
            print(f"resuming from {path} (J = {float(saved['objective']):.10g})", file=sys.stderr)
        return saved["theta"]


def _show_progress(info: dict) -> None:
    """One stderr line per progress report of the search (families, bound, starts,
    windows or iterates)."""
    if "families" in info:
        print(
            f"optimal: {info['families']} maxima after the slice at knot {info['knot']}",
            file=sys.stderr,
        )
        return
    if "bound" in info:
        where = {
            "track": f"track {info.get('track')}",
            "branch": f"split {info.get('split')}, {info.get('leaves')} parts",
        }.get(info["bound"], f"knot {info.get('knot')}")
        print(
            f"optimal: bound, {info['bound']} {where}: {info['objective']:.10g} "
            f"({info['wall_time_s']:.0f} s)",
            file=sys.stderr,
        )
        return
    if "start" in info and "plan" in info and "knot" not in info:
        value = info["objective"] if info["objective"] is not None else info["estimate"]
        what = "estimate" if info["objective"] is None else "J"
        shown = f"{what} = {value:.10g}" if value is not None else "failed"
        if info.get("note"):
            shown += f" ({info['note']}: optimistic)"
        print(
            f"optimal: start {info['start']} ({info['plan']}): {shown} "
            f"({info['wall_time_s']:.0f} s)",
            file=sys.stderr,
        )
        return
    if "start" in info:
        print(f"optimal: the {info['start']} start: knot {info['knot']}", file=sys.stderr)
        return
    where = (
        f"sweep {info['sweep']} knots {info['window'][0]}-{info['window'][1]}"
        if "sweep" in info
        else f"{info['iterates']} evaluations"
    )
    value = info.get("objective")
    shown = f"J = {value:.10g}" if value is not None else "not yet feasible"
    print(f"optimal: {where}: {shown} ({info['wall_time_s']:.0f} s)", file=sys.stderr)


def run(args) -> int:
    from drake_constrained.commands.simulate import figure_writer
    from drake_constrained.errors import ValidationError
    from drake_constrained.horizon.torque import TORQUE_KINDS
    from drake_constrained.results import check_output_folder, write_npz, write_simulation
    from drake_constrained.scenario import check_scenario
    from drake_constrained.scenario_data import to_dict
    from drake_constrained.studies.search import SEARCHES, solve

    if args.alpha is not None:
        args.set = [*args.set, f"controller.alpha={args.alpha!r}"]
    scenario = scenario_from_args(args)
    arm = check_scenario(scenario)
    check_output_folder(args.out)
    check_memory(args, scenario)  # the SQP warm start's logs, at least
    if args.time_limit is not None and not args.time_limit > 0:
        raise ValidationError("--time-limit", args.time_limit, "a time > 0 [s]")
    torque = args.torque or "off"
    if torque not in TORQUE_KINDS:
        raise ValidationError("--torque", torque, f"one of {', '.join(TORQUE_KINDS)}")
    search = args.search or ("local" if args.start else "global")
    if search not in SEARCHES:
        raise ValidationError("--search", search, f"one of {', '.join(SEARCHES)}")
    if search == "global" and args.start:
        raise ValidationError(
            "--start",
            args.start,
            "only with --search local (the global search tries its own starts)",
        )
    identity = json.dumps(
        {
            "scenario": to_dict(scenario),
            "horizon": args.horizon,
            "search": search,
            "cheap": args.cheap,
            "start": args.start,
            "seed": args.seed,
            "target_time": args.target_time,
            **({} if torque == "off" else {"torque": torque}),
        },
        sort_keys=True,
    )
    path = args.out / "checkpoint.npz"
    resume = _resume(path, identity, args.quiet)

    def checkpoint(theta, info):
        write_npz(path, {"theta": theta, "objective": info["objective"], "identity": identity})

    def progress(info):
        if not args.quiet:
            _show_progress(info)

    executors = None
    map_fn = None
    if search == "global":
        from drake_constrained.studies.executors import Executors

        executors = Executors(args.workers or 2, args.scheduler, scenario.robot)
        map_fn = executors.new().map
    try:
        done = solve(
            scenario,
            search=search,
            start=args.start,
            horizon=args.horizon,
            window=args.window,
            solver=args.solver,
            time_limit=args.time_limit,
            seed=args.seed,
            target_time=args.target_time,
            cheap=args.cheap,
            resume=resume,
            map_fn=map_fn,
            store=_StartStore(args.out / "starts", identity),
            checkpoint=checkpoint,
            progress=progress,
            arm=arm,
            torque=torque,
        )
    finally:
        if executors is not None:
            executors.stop(now=False)
            executors.close()
    written = write_simulation(
        done.result, args.out, figures=None if args.no_plots else figure_writer(done.result, arm)
    )
    s = done.result.summary
    o = s.study  # the optimum's keys (studies/optimal.py, search.py)
    print(
        f"{scenario.name} [optimal, {search}, alpha = {o['alpha']:g}]: J = "
        f"{o['objective']:.10g} (SQP {o['sqp_objective']:.10g}, gain "
        f"{o['gain_over_sqp']:+.3e}), bound {o['upper_bound']:.10g} (gap "
        f"{100 * o['gap_to_bound']:.2f} %), W_k = {s.W_k:.4e} m^3 s, W_r = "
        f"{s.W_r:.4f} m^3 s, {o['start']}, {o['solver']} {o['solver_status']}, "
        f"{o['optimal_wall_time_s']:.1f} s"
        + (
            ""
            if torque == "off"
            else f", torque {torque} (gravity {o['torque_ratios']['gravity']:.4f}, "
            f"request {o['torque_ratios']['request']:.4f} of their bounds)"
        )
    )
    print(f"wrote {written['summary'].parent}")
    return 0


class _StartStore:
    """The global search's starts kept as files (``DIR/<hash>.npz``: the outcome and
    its trajectory), keyed by the start and the command's identity: a mapping for
    :func:`~drake_constrained.studies.search.global_search`'s ``store``."""

    def __init__(self, directory: Path, identity: str):
        self.directory, self.identity = directory, identity

    def _path(self, key: str) -> Path:
        import hashlib

        digest = hashlib.sha256(f"{self.identity}|{key}".encode()).hexdigest()[:16]
        return self.directory / f"{digest}.npz"

    def __contains__(self, key: str) -> bool:
        return self._path(key).is_file()

    def __getitem__(self, key: str):
        import numpy as np

        from drake_constrained.studies.search_starts import StartOutcome

        with np.load(self._path(key)) as saved:
            meta = json.loads(str(saved["meta"]))
            theta = saved["theta"] if saved["theta"].size else None
        return StartOutcome(theta=theta, **meta)

    def __setitem__(self, key: str, outcome) -> None:
        import numpy as np

        from drake_constrained.results import write_npz

        self.directory.mkdir(parents=True, exist_ok=True)
        meta = {
            "family": outcome.family,
            "plan": outcome.plan,
            "objective": outcome.objective,
            "wall_time_s": outcome.wall_time_s,
            "error": outcome.error,
            "estimate": outcome.estimate,
        }
        theta = outcome.theta if outcome.theta is not None else np.zeros(0)
        write_npz(self._path(key), {"meta": json.dumps(meta), "theta": theta})
