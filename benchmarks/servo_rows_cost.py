"""What the servo's torque rows cost per step behind Drake's servo.

    .venv/bin/python benchmarks/servo_rows_cost.py [--duration S] [--rounds N]

Case I, alpha 0.5, ``internal_loop.kind: dynamic``: the per-step solve time
(``status[:, 2]`` of the simulation, the wall time around ``compute()``) of the QP
and ``sqp-daqp`` with the torque rows (laws/servo_torque.py: as ``simulate`` runs
them) and without (the prediction, rate limit, braking and look-ahead only, as
before them), as medians [us] and their ratio, in rotation within one process
(``--rounds``), so the machine's drift hits both alike. The machine is shared:
the ratios mean more than the times.
"""

from __future__ import annotations

import argparse
import statistics
import sys

import numpy as np

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers.base import OptimiserSystem

METHODS = {
    "qp": {"controller.kind": "qp"},
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
}


def median_step_us(method: str, duration: float, rows: bool) -> float:
    overrides = {
        **METHODS[method],
        "controller.alpha": 0.5,
        "internal_loop.kind": "dynamic",
        "duration": duration,
    }
    scenario = load_scenario("case1", overrides)
    original = OptimiserSystem.predict_servo

    def without_rows(self, servo_gain, time_step, effort_limit_scale=None):
        original(self, servo_gain, time_step)

    if not rows:
        OptimiserSystem.predict_servo = without_rows
    try:
        result = simulate(scenario=scenario)
    finally:
        OptimiserSystem.predict_servo = original
    return 1e6 * float(np.median(np.asarray(result.status)[:, 2]))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    print("method     with rows [us]  without [us]  ratio", flush=True)
    for method in METHODS:
        ratios, with_, without = [], [], []
        for _ in range(args.rounds):
            a = median_step_us(method, args.duration, True)
            b = median_step_us(method, args.duration, False)
            with_.append(a)
            without.append(b)
            ratios.append(a / b)
        print(
            f"{method:10} {statistics.median(with_):14.0f} {statistics.median(without):13.0f}"
            f"  {statistics.median(ratios):5.2f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
