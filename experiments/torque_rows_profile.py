"""Where a trajectory breaks the torque rows: gravity's and the servo's request, knot by knot.

    nice .venv/bin/python experiments/torque_rows_profile.py --scenario case1 --alpha 0.5 \
        --theta RUNS/kin_case1_a0.5/checkpoint.npz [--json experiments/results/X.json]

For the trajectory in ``--theta`` (an ``optimal`` checkpoint, (N + 1, n) [rad]):
gravity's share of each effort limit at every knot, the request's share of its
bound (0.995 of the limit) at every command (horizon/torque.py's model: v_k =
u_k-1, the steady ramp's servo error, from rest), and the stretches of time where
each passes 1 (and gravity 0.95, the per-step controllers' margin), by Drake's
double plant (experiments/torque_optimum.py's ``drake_shares``, independent of
horizon/torque.py). The question it answers: which rows keep the dynamic loop off
the kinematic optimum, and where.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from drake_constrained.maths.robot import load_arm
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent))
from torque_optimum import drake_shares  # noqa: E402  (Drake's double plant)


def stretches(worst: np.ndarray, threshold: float, period: float) -> dict:
    """The knots where ``worst`` > ``threshold``: how many, and their runs [s]."""
    bad = np.flatnonzero(worst > threshold)
    runs = np.split(bad, np.flatnonzero(np.diff(bad) > 1) + 1) if bad.size else []
    return {
        "knots": int(bad.size),
        "share": float(bad.size / worst.size),
        "runs_s": [[round(float(r[0] * period), 2), round(float(r[-1] * period), 2)] for r in runs],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="case1")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--theta", type=Path, required=True)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario, {"controller.alpha": args.alpha})
    arm = load_arm(scenario.robot)
    theta = np.load(args.theta)["theta"]
    gravity, request = drake_shares(arm, theta, scenario.internal_loop, scenario.period)
    T = scenario.period
    g_worst, r_worst = gravity[1:].max(axis=1), request.max(axis=1)
    out = {
        "theta": str(args.theta),
        "gravity_of_limit_max": float(g_worst.max()),
        "gravity_max_at_s": float((g_worst.argmax() + 1) * T),
        "gravity_max_per_actuator": gravity.max(axis=0).round(4).tolist(),
        "gravity_over_0.95": stretches(g_worst, 0.95, T),
        "gravity_over_1": stretches(g_worst, 1.0, T),
        "request_of_bound_max": float(r_worst.max()),
        "request_max_at_s": float(r_worst.argmax() * T),
        "request_max_per_actuator": request.max(axis=0).round(4).tolist(),
        "request_over_1": stretches(r_worst, 1.0, T),
    }
    for key, value in out.items():
        print(f"{key}: {value}")
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
