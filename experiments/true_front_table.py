"""docs/optimal.md's table of the true front: the global search's points with their bounds.

    .venv/bin/python experiments/true_front_table.py \
        --results benchmarks/results/optimal_global_case1.json \
                  benchmarks/results/optimal_global_case1_i21.json ... \
        --bounds experiments/results/branched_bound_*.json

One markdown row per (case, alpha): the SQP's J, the optimum's, the gain, the per-knot
bound and its gap (what ``optimal`` reported), the branched bound and its gap
(``experiments/branched_bound.py``; where a point has none, the per-knot bound already
met the 1 % target and the branch and bound would stop at once), the winner, the
replay's feasibility, the wall times and the load. A later results file replaces an
earlier one's row of the same point.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", nargs="+", type=Path, required=True)
    parser.add_argument("--bounds", nargs="*", type=Path, default=[])
    args = parser.parse_args(argv)
    rows = {}
    for path in args.results:
        for r in json.loads(path.read_text()):
            rows[(r["case"], r["alpha"])] = r
    bounds = {
        (b["case"], b["alpha"]): b for path in args.bounds for b in json.loads(path.read_text())
    }
    print(
        "| case | alpha | SQP J | optimum J | gain | per-knot bound (gap) | branched bound "
        "(gap) | parts, splits, B&B wall [s] | found by | tube / delta | max abs f [m] | "
        "speed / v | wall [s] (families, starts, bound, polish) | load |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---|---|---:|---:|---:|---|---:|")
    for (case, alpha), r in sorted(rows.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        b = bounds.get((case, alpha))
        inside = r.get("bound", {}).get("branched")
        if b is None and inside is not None:
            # A run of the search that branched itself (optimal since issue 21's bound).
            b = {
                "objective": r["objective"],
                "upper_bound": r["upper_bound"],
                "gap_to_bound": r["gap_to_bound"],
                "per_knot_bound": r["bound"]["per_knot_objective"],
                "per_knot_gap": 1 - r["objective"] / r["bound"]["per_knot_objective"],
                "branched": inside,
                "wall_time_s": r["timings_s"]["branch_s"],
                "load_average": r["load_average"],
            }
        f = r["replay"]
        t = r["timings_s"]
        stages = ", ".join(f"{t[k]:.0f}" for k in ("families_s", "starts_s", "bound_s", "polish_s"))
        if b is not None:
            assert abs(b["objective"] - r["objective"]) <= 1e-9 * abs(r["objective"])
            per_knot = f"{b['per_knot_bound']:.6g} ({100 * b['per_knot_gap']:.2f} %)"
            branched = f"**{b['upper_bound']:.6g} ({100 * b['gap_to_bound']:.2f} %)**"
            tree = (
                f"{b['branched']['leaves']}, {b['branched']['splits']}, "
                f"{b['wall_time_s']:.0f} (load {b['load_average'][0]:.0f})"
            )
        else:
            per_knot = f"{r['upper_bound']:.6g} ({100 * r['gap_to_bound']:.2f} %)"
            done = r["gap_to_bound"] <= 0.01
            branched = "= per-knot (gap <= 1 %: no split)" if done else "not run"
            tree = "1, 0, 0" if done else "—"
        found = r["start"].removeprefix("global (").removesuffix(")")
        print(
            f"| {case.replace('case', '')} | {alpha:g} | {r['sqp_objective']:.6g} | "
            f"{r['objective']:.6g} | {100 * r['gain_over_sqp']:+.2f} % | {per_knot} | "
            f"{branched} | {tree} | {found} | {f['tube_ratio']:.9f} | "
            f"{f['residual_m']:.1e} | {f['speed_ratio']:.9f} | "
            f"{r['wall_time_s']:.0f} ({stages}) | {r['load_average'][0]:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
