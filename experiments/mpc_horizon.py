"""Gain of the receding horizon over the per-step SQP, for several horizons H.

    nice .venv/bin/python experiments/mpc_horizon.py --scenario case1 --alpha 1 \
        --duration 4 [--horizons 1,5,20]

Prints J = a_k W_k + a_r W_r (the paper's weights: alpha, 1 - alpha) of the SQP run
and of ``--controller mpc`` at each H, each one's gain over the SQP, its failed
steps and its median step time.
"""

from __future__ import annotations

import argparse
import sys

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="case1")
    parser.add_argument("--alpha", type=float, default=1.0)
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--horizons", default="1,5,20")
    args = parser.parse_args(argv)
    base = load_scenario(args.scenario, {"controller.alpha": args.alpha, "duration": args.duration})

    def J(summary):
        return args.alpha * summary.W_k + (1 - args.alpha) * summary.W_r

    sqp = simulate(scenario=base.with_overrides({"controller.kind": "sqp"})).summary
    print(
        f"{args.scenario} alpha={args.alpha:g} {args.duration:g}s: SQP J={J(sqp):.12g}", flush=True
    )
    for H in (int(h) for h in args.horizons.split(",")):
        s = simulate(
            scenario=base.with_overrides({"controller.kind": "mpc", "controller.horizon": H})
        ).summary
        print(
            f"  mpc H={H:3d}: J={J(s):.12g} gain over SQP {J(s) / J(sqp) - 1:+.3e} "
            f"failed steps {s.solver_failures} step median "
            f"{s.solve_time_ms_median:.1f} ms",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
