"""Other configuration families: the best of one knot's slice against the SQP's point.

    nice .venv/bin/python experiments/optimal_basins.py --scenario case1 --alpha 0.5 \
        --duration 1 --time 1 [--restarts 30] [--seed 0]

Runs the SQP over ``--duration`` s, then maximises a_k w_k + a_r w_r over the slice
of the knot at ``--time`` s (tube, constraint, limits; no speed bound) from
``--restarts`` seeded random starts and the SQP's own configuration
(:func:`drake_constrained.studies.best_in_slice`), and prints both
configurations, their w_k, w_r [m^3] and the relative excess of the best.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from drake_constrained.horizon.task import HorizonTask, index_values, restrict
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies.bound import best_in_slice


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="case1")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--time", type=float, default=1.0)
    parser.add_argument("--restarts", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    scenario = load_scenario(
        args.scenario,
        {"controller.kind": "sqp", "controller.alpha": args.alpha, "duration": args.duration},
    )
    task = HorizonTask.from_scenario(scenario)
    sqp = simulate(scenario=scenario).theta
    knot = min(task.N, max(1, int(round(args.time / task.period))))
    best = best_in_slice(task, sqp, knot, restarts=args.restarts, seed=args.seed)
    piece = restrict(task, knot, knot)
    a_k, a_r = task.weights
    values = {}
    for name, q in (("SQP", sqp[knot]), ("best", best)):
        wk, wr = index_values(piece, q[None, :])
        values[name] = a_k * wk[0] + a_r * wr[0]
        print(
            f"{name:4s} theta={np.round(q, 3)} w_k={wk[0]:.4e} w_r={wr[0]:.5f} "
            f"J per knot={values[name]:.6g}"
        )
    print(
        f"{args.scenario} alpha={args.alpha:g} t={knot * task.period:g}s: best / SQP - 1 "
        f"= {values['best'] / values['SQP'] - 1:+.4f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
