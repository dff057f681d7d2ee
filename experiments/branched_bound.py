"""The branched bound of saved global-search points, without running the search again.

    nice .venv/bin/python experiments/branched_bound.py \
        benchmarks/results/optimal_global_runs/case1_alpha0.5.npz [...] \
        [--time-limit 600] [--target-gap 0.01] [--max-parts 48] \
        [--json experiments/results/branched_bound.json]

Each ``.npz`` is what ``benchmarks/optimal_global.py --save DIR`` wrote for one point
(the best trajectory, the SQP run, the per-knot bound's maxima and maximisers). The
task is rebuilt from the case and alpha (40 s unless ``--duration``), both
trajectories are checked feasible on it, and the branch and bound of
:mod:`drake_constrained.studies.branch_bound` starts from the saved per-knot bound (the
one ``optimal`` reported), with the two trajectories as floors. One line per point;
``--json`` is rewritten (atomically) after every point.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.studies import bound, branch_bound


def _progress(info: dict) -> None:
    shown = {k: (round(v, 7) if isinstance(v, float) else v) for k, v in info.items()}
    print(f"  {shown}", file=sys.stderr, flush=True)


def point(path: Path, duration: float, **options) -> dict:
    """The branched bound of one saved point (see the module)."""
    match = re.fullmatch(r"(.+)_alpha([0-9.]+)\.npz", path.name)
    if not match:
        raise SystemExit(f"{path}: not a CASE_alphaA.npz of optimal_global.py --save")
    case, alpha = match[1], float(match[2])
    saved = np.load(path)
    scenario = load_scenario(
        case, {"controller.kind": "sqp", "controller.alpha": alpha, "duration": duration}
    )
    task = HorizonTask.from_scenario(scenario)
    theta, sqp = saved["theta"], saved["sqp_theta"]
    feasible = {
        "optimum": check_feasibility(task, theta).ok,
        "sqp": check_feasibility(task, sqp).ok,
    }
    J = objective(task, theta)
    per_knot = saved["bound_per_knot"]
    root = bound.UpperBound(
        objective=float(task.knot_weights() @ per_knot),
        decoupled=None,
        per_knot=per_knot,
        maximisers=saved["bound_maximisers"],
        reach_knots=0,
        tracks=0,
        evidence=[],
        raised=False,
        solves=0,
        wall_time_s=0.0,
    )
    # The saved maxima are floors of the slices only where the trajectories reach them:
    # a trajectory above a saved maximum would mean the per-knot bound was not global.
    above = [
        int(np.sum(bound.slice_values(task, t) > per_knot * (1 + 1e-9) + 1e-15))
        for t in (theta, sqp)
    ]
    started = time.perf_counter()
    branched = branch_bound.branch_and_bound(
        task, root, J, floors=[sqp, theta], progress=_progress, **options
    )
    return {
        "case": case,
        "alpha": alpha,
        "duration": duration,
        "objective": J,
        "sqp_objective": objective(task, sqp),
        "feasible": feasible,
        "knots_above_per_knot_bound": above,
        "per_knot_bound": root.objective,
        "per_knot_gap": root.gap(J),
        "upper_bound": branched.objective,
        "gap_to_bound": branched.gap(J),
        "branched": branched.summary(),
        "wall_time_s": time.perf_counter() - started,
        "load_average": os.getloadavg(),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("points", nargs="+", type=Path)
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--time-limit", type=float, default=600.0)
    parser.add_argument("--target-gap", type=float, default=0.01)
    parser.add_argument("--max-parts", type=int, default=48)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    rows = []
    for path in args.points:
        row = point(
            path,
            args.duration,
            time_limit=args.time_limit,
            target_gap=args.target_gap,
            max_parts=args.max_parts,
        )
        rows.append(row)
        print(
            f"{row['case']} alpha={row['alpha']:g}: J={row['objective']:.7g}, per-knot "
            f"bound {row['per_knot_bound']:.7g} (gap {100 * row['per_knot_gap']:.3f} %), "
            f"branched {row['upper_bound']:.7g} (gap {100 * row['gap_to_bound']:.3f} %), "
            f"{row['branched']['splits']} splits, {row['branched']['leaves']} parts, "
            f"stop {row['branched']['stop']}; {row['wall_time_s']:.0f} s, load "
            f"{row['load_average'][0]:.1f}",
            flush=True,
        )
        if args.json:
            write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
