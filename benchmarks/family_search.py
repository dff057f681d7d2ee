"""The cheap family search (a controller's initialisation, issue 22) against the full one.

    .venv/bin/python benchmarks/family_search.py [--scenarios case1,case2,...]
        [--alphas 0.5] [--duration S] [--reference theta0|sqp] [--rounds 3] [--json FILE]

For each scenario and alpha: ``find_families(task, reference, cheap=True)`` timed
``--rounds`` times (wall and process CPU time, the median and the worst; the load
average of the last minute beside them), then the full search
``find_families(task, reference)`` once, and each family of the one matched to the
nearest family of the other (the median over their common grid knots of the max
distance of the active joints, as the search itself compares ridges): its label,
that distance (a match is one below the search's ``distance``, 0.1 rad) and the
relative difference of the ridge objectives.

``--reference theta0`` (the default): theta(0) held over the task, what the
reconfiguring controller hands the search at its initialisation; ``sqp``: the
SQP run over the task (simulated first, not timed). The machine is shared: wall
times under a load average above 2 are several times an idle machine's; the CPU
time is the less load-sensitive figure.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from drake_constrained.horizon import families
from drake_constrained.horizon.task import HorizonTask
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate


def match(found: list, against: list, distance: float = 0.1) -> list[dict]:
    """Each family of ``found`` against its nearest in ``against`` (common knots)."""
    rows = []
    for f in found:
        best = None
        for g in against:
            common, i, j = np.intersect1d(f.knots, g.knots, return_indices=True)
            if not len(common):
                continue
            d = families.ridge_distance(f.ridge[i], g.ridge[j], f.active)
            if best is None or d < best[1]:
                best = (g, d)
        g, d = best if best is not None else (None, np.inf)
        rows.append(
            {
                "label": f.label,
                "ridge_objective": f.ridge_objective,
                "match": None if g is None or d >= distance else g.label,
                "distance_rad": float(d),
                "objective_relative": None
                if g is None
                else float(f.ridge_objective / g.ridge_objective - 1.0),
            }
        )
    return rows


def timed(call, rounds: int) -> tuple[object, dict]:
    walls, cpus, loads = [], [], []
    for _ in range(rounds):
        wall, cpu = time.perf_counter(), time.process_time()
        out = call()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
        loads.append(os.getloadavg()[0])
    return out, {
        "wall_s_median": statistics.median(walls),
        "wall_s_max": max(walls),
        "cpu_s_median": statistics.median(cpus),
        "load_average": [round(v, 2) for v in loads],
    }


def point(name: str, alpha: float, duration: float | None, reference: str, rounds: int) -> dict:
    overrides = {"controller.kind": "sqp", "controller.alpha": alpha}
    if duration is not None:
        overrides["duration"] = duration
    scenario = load_scenario(name, overrides)
    task = HorizonTask.from_scenario(scenario)
    if reference == "sqp":
        ref = simulate(scenario=scenario).theta
    else:
        ref = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    # One untimed call: the first solve of a process loads the solvers.
    families.find_families(task, ref, cheap=True, restarts=1, times=[task.N * task.period])
    cheap, cheap_time = timed(lambda: families.find_families(task, ref, cheap=True), rounds)
    full, full_time = timed(lambda: families.find_families(task, ref), 1)
    return {
        "scenario": name,
        "alpha": alpha,
        "duration_s": task.N * task.period,
        "reference": reference,
        "cheap": cheap_time,
        "full": full_time,
        "cheap_families": match(cheap, full),
        "full_families": match(full, cheap),
    }


def show(p: dict) -> None:
    c, f = p["cheap"], p["full"]
    print(
        f"{p['scenario']} alpha {p['alpha']:g}, {p['duration_s']:g} s, reference "
        f"{p['reference']}: cheap wall {c['wall_s_median']:.2f} s (max {c['wall_s_max']:.2f}), "
        f"CPU {c['cpu_s_median']:.2f} s, load {c['load_average']}; full wall "
        f"{f['wall_s_median']:.1f} s, CPU {f['cpu_s_median']:.1f} s, load {f['load_average']}"
    )
    for side in ("cheap_families", "full_families"):
        for r in p[side]:
            rel = r["objective_relative"]
            print(
                f"  {side.split('_')[0]:5s} {r['label']:9s} J_ridge {r['ridge_objective']:.5f}"
                f"  -> {r['match'] or 'none':9s} distance {r['distance_rad']:.3g} rad"
                + ("" if rel is None or r["match"] is None else f", J_ridge {rel:+.2e} rel.")
            )
    sys.stdout.flush()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenarios", default="case1,case2,panda_case1,panda_surgery,panda_surgery_rcm"
    )
    parser.add_argument("--alphas", default="0.5")
    parser.add_argument("--duration", type=float)
    parser.add_argument("--reference", choices=("theta0", "sqp"), default="theta0")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    print(f"cores {os.cpu_count()}, load average {os.getloadavg()}")
    points = []
    for name in args.scenarios.split(","):
        for alpha in (float(a) for a in args.alphas.split(",")):
            points.append(point(name, alpha, args.duration, args.reference, args.rounds))
            show(points[-1])
            if args.json:
                write_json(args.json, points)
    return 0


if __name__ == "__main__":
    sys.exit(main())
