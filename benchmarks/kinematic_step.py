"""Per-step CPU of the kinematic law, numpy path against its compiled step.

    .venv/bin/python benchmarks/kinematic_step.py [--batches N] [--steps N]

On the states of a 4 s case I run (K_k = 5, K_r = 0.5), times
``laws.kinematic.command`` per call (thread CPU, best of ``--batches`` batches of
``--steps`` calls, alternating the two paths batch by batch so that the machine's
drift hits both alike) for the paper's gradient law at K_k = K_r = 0 and at Table
2's experiment 4, and for the ``bounded`` law (K_r = 4) in the ideal loop and
behind the Drake servo (rate limit, lag feed-forward: the reach study's dynamic
loop). Prints us per call and the ratio, with the load average.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np

from drake_constrained.laws import kinematic as law
from drake_constrained.laws.kinematic import KinematicLaw
from drake_constrained.laws.problem import ControlProblem, speed_limit
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

#: name -> the law's settings besides the period, K_p and the speed limit.
CASES = {
    "gradient K=0": {},
    "gradient K_k=5 K_r=0.5": {"K_k": 5.0, "K_r": 0.5},
    "bounded K_r=4 (ideal)": {"K_r": 4.0, "null_space": "bounded"},
    "bounded K_r=4 (dynamic)": {
        "K_r": 4.0,
        "null_space": "bounded",
        "acceleration_bound": 3.0,
        "servo": (100.0, 0.001),
    },
}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=7, help="batches per path (7)")
    parser.add_argument("--steps", type=int, default=200, help="calls per batch (200)")
    args = parser.parse_args(argv)
    arm = load_arm()
    scenario = load_scenario(
        "case1",
        {
            "duration": 4.0,
            "controller.kind": "kinematic",
            "controller.K_k": 5,
            "controller.K_r": 0.5,
        },
    )
    run = simulate(scenario=scenario, arm=arm)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    states = [
        (run.theta[i], run.p_d[i], run.theta_dot_d[max(i - 1, 0)])
        for i in np.linspace(0, len(run.theta) - 2, args.steps).astype(int)
    ]
    p_d_dot = np.array([0.0, 0.01, 0.0])
    print(f"load average {os.getloadavg()[0]:.2f} (cores: {os.cpu_count()})")
    print(f"{'law':28s} {'numpy us':>9s} {'compiled us':>12s} {'ratio':>6s}")
    for name, settings in CASES.items():
        reference = KinematicLaw(
            period=scenario.period,
            K_p=np.array(law.PAPER_KP),
            speed_limit=speed_limit(arm, 0.5),
            compiled=False,
            **settings,
        )
        paths = {"numpy": reference, "compiled": replace(reference, compiled=True)}
        best = {path: np.inf for path in paths}
        for _ in range(args.batches):
            for path, constants in paths.items():
                start = time.thread_time()
                for theta, p_d, previous in states:
                    law.command(problem, constants, theta, p_d, p_d_dot, previous)
                best[path] = min(best[path], (time.thread_time() - start) / len(states))
        numpy_us, compiled_us = 1e6 * best["numpy"], 1e6 * best["compiled"]
        print(f"{name:28s} {numpy_us:9.1f} {compiled_us:12.1f} {numpy_us / compiled_us:6.1f}")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
