"""The cost of the horizon program's torque rows (``optimal --torque``), in one run.

    .venv/bin/python benchmarks/torque_optimum.py [--case case1] [--alpha 0.5] \
        [--horizon 1] [--rounds 2] [--json FILE]

For ``--torque`` off, gravity and servo: one IPOPT program over the first
``--horizon`` seconds from the per-step SQP run (the local search's solve,
``optimise`` over the whole horizon), its wall time, process CPU time (user +
sys) and knot evaluations, and the rows' own cost per call (gravity at a knot,
the request of a command: Drake's AutoDiff plant), with the load average before
and after. Ratios are within one round.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import numpy as np

from drake_constrained.horizon.optimiser import optimise
from drake_constrained.horizon.task import HorizonTask
from drake_constrained.horizon.torque import KnotTorque, TorqueRows
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def per_call(rows: TorqueRows, q: np.ndarray, calls: int = 200) -> dict:
    before, after = q - 0.002, q + 0.003
    start, cpu = time.perf_counter(), _cpu()
    for _ in range(calls):
        rows.gravity(q)
    gravity = ((time.perf_counter() - start) / calls, (_cpu() - cpu) / calls)
    start, cpu = time.perf_counter(), _cpu()
    for _ in range(calls):
        rows.request(before, q, after)
    request = ((time.perf_counter() - start) / calls, (_cpu() - cpu) / calls)
    return {
        "gravity_wall_ms": 1e3 * gravity[0],
        "gravity_cpu_ms": 1e3 * gravity[1],
        "request_wall_ms": 1e3 * request[0],
        "request_cpu_ms": 1e3 * request[1],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", default="case1")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--horizon", type=float, default=1.0)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    scenario = load_scenario(
        args.case,
        {"controller.kind": "sqp", "controller.alpha": args.alpha, "duration": args.horizon},
    )
    sqp = simulate(scenario=scenario)
    plain = HorizonTask.from_scenario(scenario)
    loop = scenario.internal_loop
    out = {"load_before": os.getloadavg(), "rounds": []}
    for r in range(args.rounds):
        solves = {}
        for kind in ("off", "gravity", "servo"):
            task = (
                plain
                if kind == "off"
                else dataclasses.replace(
                    plain, torque=KnotTorque(kind, loop.servo_gain, loop.time_step)
                )
            )
            start, cpu = time.perf_counter(), _cpu()
            solution = optimise(task, sqp.theta)
            solves[kind] = {
                "wall_s": time.perf_counter() - start,
                "cpu_s": _cpu() - cpu,
                "evaluations": solution.evaluations,
                "objective": solution.objective,
                "status": solution.status,
                "feasible": solution.feasibility.ok,
            }
            print(
                f"round {r + 1} torque {kind}: {solves[kind]['wall_s']:.1f} s wall, "
                f"{solves[kind]['cpu_s']:.1f} s CPU, {solution.evaluations} knot evaluations, "
                f"J = {solution.objective:.10g} ({solution.status}), load "
                f"{os.getloadavg()[0]:.1f}",
                flush=True,
            )
        for kind in ("gravity", "servo"):
            solves[kind]["cpu_over_off"] = solves[kind]["cpu_s"] / solves["off"]["cpu_s"]
        rows = TorqueRows(
            plain.problem.arm, KnotTorque("servo", loop.servo_gain, loop.time_step), plain.period
        )
        calls = per_call(rows, np.asarray(scenario.q0, dtype=float))
        print(
            f"round {r + 1} rows per call: gravity {calls['gravity_cpu_ms']:.3f} ms CPU, "
            f"request {calls['request_cpu_ms']:.3f} ms CPU",
            flush=True,
        )
        out["rounds"].append({"solves": solves, "per_call": calls})
    out["load_after"] = os.getloadavg()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
