"""Sweep K_r for the kinematic controller on case I and print where tracking is lost.

    python experiments/kr_stability.py --loop ideal --duration 40 --gains 0.5,5,50,500,4000,8000
    python experiments/kr_stability.py --loop dynamic --duration 10 --gains 1,100,300,800,3000
    python experiments/kr_stability.py --loop dynamic --effort-limit-scale 1000 --gains 7000,9000
    python experiments/kr_stability.py --null-space bounded --gains 1,100,100000
    python experiments/kr_stability.py --loop dynamic --null-space bounded --gains 100000 \
        --set controller.servo_feedforward=false

Prints the tracking error after 1 s, the constraint violation, W_r, the largest
commanded joint speed, the largest tracking error and joint speed over the run and
(dynamic loop) the largest requested torque over its limit and the share of plant
steps with torque saturation per gain, and the linearised prediction K_r* (stability.py).
"""

from __future__ import annotations

import argparse

import numpy as np

from drake_constrained.laws.problem import ControlProblem
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario, parse_override
from drake_constrained.simulation import simulate
from drake_constrained.studies.stability import (
    lagged_gain_limit,
    null_space_eigenvalue,
    null_space_gain_limit,
)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loop", choices=["ideal", "dynamic", "dynamic-python"], default="ideal")
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--gains", default="0.5,5,50,500,2000,4000,8000")
    parser.add_argument("--null-space", choices=["gradient", "bounded"], default="gradient")
    parser.add_argument(
        "--effort-limit-scale",
        type=float,
        default=1.0,
        help="multiple of the model's effort limits (dynamic loop)",
    )
    parser.add_argument(
        "--full",
        action="store_true",
        help="run diverging gains to the end (stop thresholds off) instead "
        "of stopping them at 0.1 m (the scenario's stop section)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other scenario setting (repeatable)",
    )
    args = parser.parse_args()
    overrides = dict(parse_override(text) for text in args.set)
    arm = load_arm()
    settled = simulate(
        scenario=load_scenario("case1", {"controller.K_r": 200.0, "duration": 10.0}), arm=arm
    )
    problem = ControlProblem.create(arm, settled.scenario.constraint, settled.scenario.q0)
    scenario0 = settled.scenario
    lam = null_space_eigenvalue(problem, settled.theta[-1])
    K_star = null_space_gain_limit(problem, settled.theta[-1], scenario0.period)
    loop = scenario0.internal_loop
    K_lag = lagged_gain_limit(lam, scenario0.period, loop.servo_gain, loop.time_step)
    print(
        f"linearised boundary: ideal loop K_r* = {K_star:.0f}; behind the servo's lag "
        f"(K_v = {loop.servo_gain:g} 1/s, no torque limits) {K_lag:.0f}"
    )
    for K_r in (float(g) for g in args.gains.split(",")):
        scenario = load_scenario(
            "case1",
            {
                "controller.K_r": K_r,
                "duration": args.duration,
                "internal_loop.kind": args.loop,
                "controller.null_space": args.null_space,
                "internal_loop.effort_limit_scale": args.effort_limit_scale,
                **(
                    {"stop.tracking_error": None, "stop.constraint_residual": None}
                    if args.full
                    else {}
                ),
                **overrides,
            },
        )
        result = simulate(scenario=scenario, arm=arm)
        s = result.summary
        sat = s.saturation
        print(
            f"K_r = {K_r:8.1f}: err after 1 s {1e3 * s.tracking_error_max_after_1s_m:10.4f} mm"
            f", constraint max {s.constraint_violation_max:.2e} m, W_r {s.W_r:.4f}, "
            f"max |theta_dot_d| {np.abs(result.theta_dot_d).max():.3f} rad/s"
            f", tracking max {1e3 * s.tracking_error_max_m:.4f} mm"
            f", max |theta_dot| {s.joint_speed_max:.3f} rad/s"
            + (f", stopped at {s.stop.at_s:g} s" if s.stopped else "")
            + (
                ""
                if sat is None
                else f", max |tau|/limit {max(sat.max_over_limit):.2f}"
                f", saturated {100 * sat.fraction:.2f} % of plant steps"
                f" (first at t = {sat.first_s} s)"
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
