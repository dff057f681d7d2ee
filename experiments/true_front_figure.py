"""Figures 8 and 10 with the true front: the greedy fronts, the global optimum and the bound.

    .venv/bin/python -m drake_constrained pareto --scenario case1 --alphas 11 \
        --methods sqp,kinematic --out FRONT
    .venv/bin/python experiments/true_front_figure.py --pareto FRONT/pareto.json \
        --results benchmarks/results/optimal_global_case1*.json --case case1 \
        [--bounds experiments/results/branched_bound_case1_*.json] \
        --out docs/figures/true_front_case1.png

Draws ``pareto.json`` (the SQP alpha runs and the kinematic points of one study) with
the optima of ``benchmarks/optimal_global.py``'s runs of the same case and horizon
(the global search, 40 s) and each one's upper bound as the line
a_k W_k + a_r W_r = J_bound (:func:`drake_constrained.figures.front.plot_front`),
the same figure ``pareto --methods sqp,kinematic,optimal`` draws, without running the
searches again. Prints which greedy points each optimum dominates.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from drake_constrained.figures.front import plot_front
from drake_constrained.studies.front_summary import dominated_greedy_points


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pareto", required=True, type=Path)
    parser.add_argument("--results", required=True, nargs="+", type=Path)
    parser.add_argument("--case", required=True)
    parser.add_argument(
        "--bounds",
        nargs="*",
        type=Path,
        default=[],
        help="experiments/branched_bound.py JSONs: their branched bound "
        "replaces a point's upper_bound (same case, alpha, horizon)",
    )
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args(argv)
    summary = json.loads(args.pareto.read_text())
    duration = summary["settings"]["scenario"]["duration"]
    rows = [
        r
        for path in args.results
        for r in json.loads(path.read_text())
        if r["case"] == args.case and abs(r["duration"] - duration) < 1e-9
    ]
    # The latest row per alpha (a rerun of a point replaces the older one).
    rows = list({r["alpha"]: r for r in rows}.values())
    branched = {
        (b["case"], b["alpha"]): b
        for path in args.bounds
        for b in json.loads(path.read_text())
        if abs(b["duration"] - duration) < 1e-9
    }
    for r in rows:
        b = branched.get((r["case"], r["alpha"]))
        if b is not None:
            if abs(b["objective"] - r["objective"]) > 1e-9 * abs(r["objective"]):
                raise SystemExit(
                    f"{r['case']} alpha {r['alpha']:g}: the bound's J "
                    f"{b['objective']} is not the result's {r['objective']}"
                )
            r["upper_bound"] = b["upper_bound"]
    summary["optimal"] = [
        {
            "alpha": r["alpha"],
            "W_k": r["W_k"],
            "W_r": r["W_r"],
            "objective": r["objective"],
            "upper_bound": r["upper_bound"],
            "weights": [r["alpha"], 1.0 - r["alpha"]],
            "same_task": True,
        }
        for r in sorted(rows, key=lambda r: r["alpha"])
    ]
    for entry in summary["optimal"]:
        print(
            f"alpha {entry['alpha']:g}: W_k {entry['W_k']:.4e}, W_r {entry['W_r']:.4f}, "
            f"dominates {', '.join(dominated_greedy_points(summary, entry)) or 'none'}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plot_front(
        summary, args.out, f"{args.case}: greedy fronts, the global optimum and the bound per alpha"
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
