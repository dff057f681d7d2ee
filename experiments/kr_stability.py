"""Sweep K_r for the kinematic controller on case I and print where tracking is lost.

    python experiments/kr_stability.py --loop ideal --duration 40 --gains 0.5,5,50,500,4000,8000
    python experiments/kr_stability.py --loop dynamic --duration 10 --gains 1,100,300,800,3000

Prints the tracking error after 1 s, the constraint violation, W_r and the largest
commanded joint speed per gain, and the linearised prediction K_r* (stability.py).
"""

from __future__ import annotations

import argparse

import numpy as np

from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies.stability import null_space_gain_limit
from drake_constrained.systems.controllers.base import ControlProblem


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loop", choices=["ideal", "dynamic"], default="ideal")
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--gains", default="0.5,5,50,500,2000,4000,8000")
    args = parser.parse_args()
    arm = load_arm()
    settled = simulate(scenario=load_scenario("case1", {"controller.K_r": 200.0,
                                                        "duration": 10.0}), arm=arm)
    problem = ControlProblem.create(arm, settled.scenario.constraint, settled.scenario.q0)
    K_star = null_space_gain_limit(problem, settled.theta[-1], settled.scenario.period)
    print(f"linearised boundary (ideal loop): K_r* = {K_star:.0f}")
    for K_r in (float(g) for g in args.gains.split(",")):
        scenario = load_scenario("case1", {"controller.K_r": K_r, "duration": args.duration,
                                           "internal_loop.kind": args.loop})
        result = simulate(scenario=scenario, arm=arm)
        s = result.summary
        print(f"K_r = {K_r:8.1f}: err after 1 s {1e3 * s['tracking_error_max_after_1s_m']:10.4f} mm"
              f", constraint max {s['constraint_violation_max']:.2e} m, W_r {s['W_r']:.4f}, "
              f"max |theta_dot_d| {np.abs(result.theta_dot_d).max():.3f} rad/s", flush=True)


if __name__ == "__main__":
    main()
