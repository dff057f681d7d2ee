"""The per-step optimisers (SQP, QP) in the dynamic loop: tube, plane, saturation, speed.

    .venv/bin/python experiments/optimisers_behind_servo.py [--duration S]
        [--cases case1,case2] [--alphas 0,0.5,1] [--methods snopt,sqp-daqp,qp]
        [--set key=value ...] [--json FILE]

For each case, alpha and method: ``simulate()`` with ``internal_loop.kind: dynamic``
(Drake's servo), and the figures the issue asks of it: the largest tracking error
per axis [m] against 1.1 delta, max |f| [m] against 1e-6, the fraction of plant
steps with a saturated actuator (0 asked) and the largest request over its limit,
the plant's largest joint speed over the bound (1 + 1e-3 asked), fallback steps,
and the rate limit a_max the controller ran with (``acceleration_bound_used``).
``--set controller.servo_feedforward=false`` and a huge
``controller.acceleration_bound`` (1e9) give the optimisers as they were (no rate
limit, no feed-forward) for a before/after comparison. Each run prints as it ends
(progress); the machine is shared, so the wall times are indicative only.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

METHODS = {
    "snopt": {"controller.kind": "sqp", "controller.solver": "snopt"},
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
    "qp": {"controller.kind": "qp"},
}


def _value(text: str):
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        return float(text)
    except ValueError:
        return text


def run(case: str, alpha: float, method: str, duration: float, extra: dict) -> dict:
    overrides = {
        **METHODS[method],
        "controller.alpha": alpha,
        "internal_loop.kind": "dynamic",
        "duration": duration,
        **extra,
    }
    scenario = load_scenario(case, overrides)
    start = time.perf_counter()
    s = simulate(scenario=scenario).summary
    delta = scenario.controller.delta
    bound = s.acceleration_bound
    return {
        "case": case,
        "alpha": alpha,
        "method": method,
        "tracking_max_axis_over_delta": s.tracking_error_max_axis_m / delta,
        "f_max_m": s.constraint_violation_max,
        # the dynamic loop: the servo's counters are always there
        "saturation_fraction": s.saturation.fraction,
        "torque_max_over_limit": max(s.saturation.max_over_limit),
        "speed_max_over_bound": s.joint_speed_max_over_bound,
        "fallback_steps": s.solver_failures,
        "retried_steps": s.retried_steps,
        "acceleration_bound_used": None if bound is None else bound.used,
        "W_k": s.W_k,
        "W_r": s.W_r,
        "wall_s": time.perf_counter() - start,
    }


def meets(row: dict) -> bool:
    return (
        row["tracking_max_axis_over_delta"] <= 1.1
        and row["f_max_m"] <= 1e-6
        and row["saturation_fraction"] == 0.0
        and row["speed_max_over_bound"] <= 1.0 + 1e-3
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.5,1")
    parser.add_argument("--methods", default="snopt,sqp-daqp,qp")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    methods = args.methods.split(",")
    for method in methods:
        if method not in METHODS:
            print(f"error: --methods: {method!r} is not one of {list(METHODS)}", file=sys.stderr)
            return 2
    extra = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            print(f"error: --set: {item!r} is not KEY=VALUE", file=sys.stderr)
            return 2
        extra[key] = _value(value)
    rows = []
    header = (
        "case   alpha method     err/delta  max|f| [m]  sat.frac  tau/limit "
        "speed/bound fallb. a_max   ok"
    )
    print(header, flush=True)
    for case in args.cases.split(","):
        for alpha in (float(a) for a in args.alphas.split(",")):
            for method in methods:
                row = run(case, alpha, method, args.duration, extra)
                rows.append(row)
                a_max = row["acceleration_bound_used"]
                print(
                    f"{case:6} {alpha:5.2f} {method:10} "
                    f"{row['tracking_max_axis_over_delta']:9.3f}  {row['f_max_m']:10.2e} "
                    f"{row['saturation_fraction']:8.4f}  {row['torque_max_over_limit']:9.3f} "
                    f"{row['speed_max_over_bound']:11.4f} {row['fallback_steps']:6d} "
                    f"{'-' if a_max is None else f'{a_max:.3f}':6} "
                    f"{'yes' if meets(row) else 'NO'}   ({row['wall_s']:.0f} s)",
                    flush=True,
                )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"duration": args.duration, "set": extra, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
