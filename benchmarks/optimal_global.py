"""The global search of ``optimal`` on the paper's cases: J, bound, gap, feasibility, time.

    nice .venv/bin/python benchmarks/optimal_global.py --cases case1,case2 \
        --alphas 0,0.25,0.5,0.75,1 [--duration 40] [--workers 2] [--time-limit S] \
        [--json FILE]

For each case and alpha: :func:`drake_constrained.studies.search.solve` with no
start (the global search; starts on ``--workers`` processes), then one line: J,
the SQP's J, the gain, the bound, the gap to it, the family and plan that won,
the replay's feasibility on the full grid (tube / delta, |f|, speed / v, limits)
and the wall time of each stage. ``--json`` is rewritten (atomically) after every
point, so an interrupted run keeps what it had.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.studies import search
from drake_constrained.studies.executors import Executors


def replay_feasibility(run) -> dict:
    """The replay's own logs against the tolerances (not the optimiser's report)."""
    r = run.result
    c = r.scenario.controller
    arm = run.task.problem.arm
    return {
        "tube_ratio": float(np.abs(r.p_e - r.p_d).max() / c.delta),
        "residual_m": float(np.abs(r.f).max()),
        "speed_ratio": float(np.abs(r.theta_dot_d).max() / c.velocity_bound),
        "inside_limits": bool(np.all(r.theta >= arm.q_lower) and np.all(r.theta <= arm.q_upper)),
    }


def save_point(folder: str, case: str, alpha: float, run) -> str:
    """The point's trajectories, so a later bound can be computed without the search."""
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"{case}_alpha{alpha:g}.npz")
    bound = getattr(run, "bound", None)
    extra = (
        {}
        if bound is None
        else {"bound_per_knot": bound.per_knot, "bound_maximisers": bound.maximisers}
    )
    tmp = path + ".tmp.npz"
    np.savez_compressed(
        tmp, theta=run.solution.theta, sqp_theta=run.sqp.theta, alpha=alpha, **extra
    )
    os.replace(tmp, path)
    return path


def _progress(info: dict) -> None:
    """Stage by stage on stderr (the families, each start, the bound, each window)."""
    if "knot" in info and "bound" not in info and "families" not in info:
        return
    shown = {k: (round(v, 7) if isinstance(v, float) else v) for k, v in info.items()}
    print(f"  {shown}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.25,0.5,0.75,1")
    parser.add_argument("--duration", type=float)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--time-limit", type=float)
    parser.add_argument("--json")
    parser.add_argument(
        "--save",
        help="folder for each point's trajectories (npz: the "
        "optimum, the SQP run, the bound's per-knot maxima and maximisers)",
    )
    args = parser.parse_args(argv)
    rows = []
    for case in args.cases.split(","):
        overrides = {"controller.kind": "sqp"}
        if args.duration:
            overrides["duration"] = args.duration
        base = load_scenario(case, overrides)
        executors = Executors(args.workers, None, base.robot)
        try:
            for alpha in (float(a) for a in args.alphas.split(",")):
                scenario = base.with_overrides({"controller.alpha": alpha})
                started = time.perf_counter()
                run = search.solve(
                    scenario,
                    time_limit=args.time_limit,
                    map_fn=executors.new().map,
                    progress=_progress,
                )
                s = run.result.summary
                row = {
                    "case": case,
                    "alpha": alpha,
                    "duration": scenario.duration,
                    "objective": s.study["objective"],
                    "sqp_objective": s.study["sqp_objective"],
                    "gain_over_sqp": s.study["gain_over_sqp"],
                    "upper_bound": s.study["upper_bound"],
                    "gap_to_bound": s.study["gap_to_bound"],
                    "start": s.study["start"],
                    "W_k": s.W_k,
                    "W_r": s.W_r,
                    "solver_status": s.study["solver_status"],
                    "replay": replay_feasibility(run),
                    "families": [
                        {k: f[k] for k in ("label", "objective", "gain_over_sqp")}
                        for f in s.study["families"]
                    ],
                    "bound": {k: v for k, v in s.study["bound"].items() if k != "evidence"},
                    "timings_s": s.study["search_timings_s"],
                    "wall_time_s": time.perf_counter() - started,
                    "load_average": os.getloadavg(),
                }
                rows.append(row)
                f = row["replay"]
                print(
                    f"{case} alpha={alpha:g}: J={row['objective']:.7g} (SQP "
                    f"{row['sqp_objective']:.7g}, {100 * row['gain_over_sqp']:+.2f} %), "
                    f"bound {row['upper_bound']:.7g}, gap {100 * row['gap_to_bound']:.2f} %"
                    f", {row['start']}; tube {f['tube_ratio']:.9f} |f| "
                    f"{f['residual_m']:.1e} speed {f['speed_ratio']:.9f} limits "
                    f"{f['inside_limits']}; {row['wall_time_s']:.0f} s "
                    f"({', '.join(f'{k} {v:.0f}' for k, v in row['timings_s'].items())})"
                    f", load {row['load_average'][0]:.1f}",
                    flush=True,
                )
                if args.save:
                    save_point(args.save, case, alpha, run)
                if args.json:
                    write_json(args.json, rows)
        finally:
            executors.stop(now=False)
            executors.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
