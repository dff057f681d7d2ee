"""The reconfiguring controller's initial search with the horizon's compiled knots and without.

    .venv/bin/python benchmarks/knot_terms.py [--cases case1,case2] [--loops ideal,dynamic] \
        [--alpha 0.5] [--rounds 3] [--json FILE]

For each case and internal loop: the controller's search at t = 0 over the whole
task (``Reconfiguring.search_plan``: ``find_families(cheap=True)`` and the
rollouts; behind the servo with gravity in the slices), timed ``--rounds`` times
each way, interleaved (``horizon.program.COMPILED_KNOTS`` on: one compiled call per
knot on the chain; off: Drake's kinematics and the indices in numpy), process CPU
time and wall. Both ways must decide alike (the predictions are printed). The
reference of the same run: a bare ``DoDifferentialInverseKinematics`` call
(benchmarks/step_time.py's ``bare_diffik`` on a 0.5 s diffik run's states), so the
search is also stated in bare calls.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from drake_constrained.horizon import program
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram, simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from step_time import bare_diffik  # noqa: E402


def bare_call_s(case: str) -> float:
    """The median CPU time [s] of a bare DoDifferentialInverseKinematics call."""
    scenario = load_scenario(case, {"controller.kind": "diffik", "duration": 0.5})
    result = simulate(scenario=scenario)
    arm = build_diagram(scenario).wiring.controller.problem.arm
    _, cpu = bare_diffik(scenario, arm, result.theta, result.t)
    return float(np.median(cpu))


def search_times(case: str, loop: str, alpha: float, rounds: int) -> dict:
    overrides = {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": alpha,
        "controller.reconfigure": "auto",
        "internal_loop.kind": loop,
    }
    controller = build_diagram(load_scenario(case, overrides)).wiring.controller
    steps = int(round(controller.task_duration / controller.period))
    controller.search_plan(0.0, controller.problem.q0, steps)  # loads the solvers
    out = {way: {"cpu_s": [], "wall_s": []} for way in ("compiled", "numpy")}
    try:
        for _ in range(rounds):
            for way in out:
                program.COMPILED_KNOTS = way == "compiled"
                cpu, wall = time.process_time(), time.perf_counter()
                plan = controller.search_plan(0.0, controller.problem.q0, steps)
                out[way]["cpu_s"].append(time.process_time() - cpu)
                out[way]["wall_s"].append(time.perf_counter() - wall)
                out[way]["predictions"] = [
                    (p.label, p.reason or round(p.value, 6)) for p in plan.predictions
                ]
    finally:
        program.COMPILED_KNOTS = True
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--loops", default="ideal,dynamic")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    print(f"cores {os.cpu_count()}, load average {os.getloadavg()}")
    bare = bare_call_s("case1")
    print(f"bare DoDifferentialInverseKinematics: {bare * 1e6:.0f} us CPU per call")
    rows = []
    for case in args.cases.split(","):
        for loop in args.loops.split(","):
            times = search_times(case, loop, args.alpha, args.rounds)
            row = {"case": case, "loop": loop, "alpha": args.alpha, "bare_call_s": bare}
            for way, t in times.items():
                row[way] = {**t, "cpu_s_median": statistics.median(t["cpu_s"])}
            c, n = row["compiled"]["cpu_s_median"], row["numpy"]["cpu_s_median"]
            row["numpy_over_compiled"] = n / c
            rows.append(row)
            print(
                f"{case} {loop}: search CPU compiled {c:.2f} s ({c / bare:.0f} bare calls), "
                f"numpy {n:.2f} s ({n / bare:.0f}): numpy / compiled {n / c:.2f}; load "
                f"{os.getloadavg()[0]:.2f}\n  compiled {row['compiled']['predictions']}\n"
                f"  numpy    {row['numpy']['predictions']}",
                flush=True,
            )
            if args.json:
                write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
