"""The QP controller's compiled fast path against its MathematicalProgram path, 40 s runs.

    .venv/bin/python benchmarks/qp_fast_path.py [--duration 40] [--cases case1,case2]
        [--alphas 0,0.5,1]

For each case and alpha, one closed loop with ``qp_solver = daqp`` on the fast path
(the default: plane and point) and one with ``fast_path=False`` (the
MathematicalProgram path the fast one replaced), and a third on the program path
from theta(0) moved by 1e-15 rad in joint 1 (the loop's own sensitivity to
round-off, for scale). Prints W_k and W_r of the fast path, their relative
differences to the program path's, the same for the nudged program run, the worst
|f| [m] of the fast and program paths, and the worst per-step difference of their
commands [rad/s] (timing is ``step_time.py``'s).

The two differ by round-off only (the chain's kinematics against Drake's, ~1e-15),
but the QP's per-step problems are nearly degenerate in the index the objective
ignores (alpha = 0 or 1), so those differences can grow over a run: the figures are
reported, not asserted (tests/test_step_qp.py holds the per-step agreement).
"""

from __future__ import annotations

import argparse

import numpy as np

from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers.qp import QpController


def run(scenario, arm, fast_path: bool):
    def factory(problem, period):
        return QpController.from_settings(problem, period, scenario.controller, fast_path=fast_path)

    return simulate(scenario=scenario, arm=arm, controller_factory=factory)


def relative(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-300)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.5,1")
    args = parser.parse_args(argv)
    print(
        f"{'case':6s} {'alpha':>5s} {'W_k (fast)':>12s} {'rel dW_k':>9s} "
        f"{'W_r (fast)':>12s} {'rel dW_r':>9s} {'nudged dW_k':>11s} "
        f"{'nudged dW_r':>11s} {'max|f| fast':>11s} {'max|f| prog':>11s} "
        f"{'max|dx|':>9s}"
    )
    for case in args.cases.split(","):
        for alpha in (float(a) for a in args.alphas.split(",")):
            scenario = load_scenario(case).with_overrides(
                {
                    "duration": args.duration,
                    "controller.kind": "qp",
                    "controller.qp_solver": "daqp",
                    "controller.alpha": alpha,
                }
            )
            arm = load_arm(scenario.robot)
            fast, program = run(scenario, arm, True), run(scenario, arm, False)
            q0 = list(scenario.q0)
            q0[0] += 1e-15
            nudged = run(scenario.with_overrides({"q0": q0}), arm, False).summary
            a, b = fast.summary, program.summary
            dx = np.max(np.abs(fast.theta_dot_d - program.theta_dot_d))
            print(
                f"{case:6s} {alpha:5.2f} {a.W_k:12.6e} "
                f"{relative(a.W_k, b.W_k):9.1e} {a.W_r:12.6e} "
                f"{relative(a.W_r, b.W_r):9.1e} "
                f"{relative(nudged.W_k, b.W_k):11.1e} "
                f"{relative(nudged.W_r, b.W_r):11.1e} "
                f"{a.constraint_violation_max:11.2e} "
                f"{b.constraint_violation_max:11.2e} {dx:9.1e}"
            )


if __name__ == "__main__":
    main()
