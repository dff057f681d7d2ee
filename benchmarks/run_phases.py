"""Per kind of run of a reproduce folder: building the diagram against the rest.

    .venv/bin/python benchmarks/run_phases.py DIR [--per-kind 3]
    .venv/bin/python benchmarks/run_phases.py --case1 [--rounds 5] [--duration 40]

Reads the settings of ``DIR/runs/*.json`` (a ``reproduce`` output), groups them by
kind (controller, its SQP solver, the loop, the duration), and for up to
``--per-kind`` runs of each, in this one process (the arm loaded once, as in a
sweep's worker; the kernels loaded by a short run of each kind first), prints the
thread CPU time [s] of: building the closed loop's diagram alone
(``build_diagram``: the plant for the dynamic loop, the systems, ``Build``), the
whole ``simulate`` (the build, the Simulator, ``Initialize``, ``AdvanceTo``, the
logs and the summary) and, of that, the summary alone (``summarize`` on the
result), and the runs' total weighted by their count in the folder. What a worker
could save by reusing a built diagram is at most the build column. ``law`` and
``rest`` split a run's wall time per control step [us]: the steps' ``compute()``
(the law, from the run's step times) and everything else (the shell, the
trajectory, the monitor, the stop's screen, Drake's loop, the logs).

``--case1`` times case I's ideal loop instead (the issue's three per-step kinds:
sqp-daqp, the QP, kinematic with K_k 5 and K_r 0.5), the kinds in rotation for
``--rounds`` rounds, and splits each run's **thread CPU** per control step: the
steps' ``compute()`` timed with the thread's CPU clock (the shell's clock swapped
for ``time.thread_time`` in this process: its step times are then CPU seconds, a
measurement only) and the rest of ``simulate``; the best round of each kind, and
every round's rest. It runs against any checkout's package (the venv's), so the
same script times a before and an after.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import time
import types
from pathlib import Path

from drake_constrained.scenario_data import from_dict
from drake_constrained.simulation import build_diagram, simulate, summarize
from drake_constrained.studies.execution import worker_arm


def _kind(settings: dict) -> tuple:
    c = settings["controller"]
    solver = c["solver"] if c["kind"] == "sqp" else ""
    return (c["kind"], solver, settings["internal_loop"]["kind"], settings["duration"])


#: ``--case1``'s kinds: name -> overrides of sims/case1.yaml.
CASE1_KINDS = {
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
    "qp": {"controller.kind": "qp"},
    "kinematic": {"controller.kind": "kinematic", "controller.K_k": 5.0, "controller.K_r": 0.5},
}


def case1(rounds: int, duration: float) -> int:
    """``--case1``: thread CPU per control step, law and rest (module docstring)."""
    from drake_constrained.scenario import load_scenario
    from drake_constrained.systems.controllers import base

    # The shell times compute() with time.perf_counter: here with the thread's CPU.
    base.time = types.SimpleNamespace(perf_counter=time.thread_time)
    scenarios = {
        name: load_scenario("case1", {**overrides, "duration": duration})
        for name, overrides in CASE1_KINDS.items()
    }
    arm = worker_arm(scenarios["qp"].robot)
    for scenario in scenarios.values():  # the kernels loaded, the caches warm
        simulate(scenario=scenario.with_overrides({"duration": 0.2}), arm=arm)
    rows = collections.defaultdict(list)
    for _ in range(rounds):
        for name, scenario in scenarios.items():
            start = time.thread_time()
            result = simulate(scenario=scenario, arm=arm)
            cpu = time.thread_time() - start
            steps = max(1, len(result.status))
            law = float(result.status[:, 2].sum())
            rows[name].append((1e6 * cpu / steps, 1e6 * law / steps))
    print(f"load average {os.getloadavg()[0]:.1f}; case I, {duration:g} s, thread CPU [us]")
    print(f"{'kind':10s} {'run/step':>9s} {'law/step':>9s} {'rest/step':>9s}  rest, every round")
    for name, values in rows.items():
        total, law = min(values)
        every = " ".join(f"{t - w:.1f}" for t, w in values)
        print(f"{name:10s} {total:9.1f} {law:9.1f} {total - law:9.1f}  {every}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, nargs="?", help="a reproduce output folder")
    parser.add_argument("--per-kind", type=int, default=3, help="runs timed per kind")
    parser.add_argument("--case1", action="store_true", help="case I's three kinds instead")
    parser.add_argument("--rounds", type=int, default=5, help="--case1's rounds")
    parser.add_argument("--duration", type=float, default=40.0, help="--case1's run [s]")
    args = parser.parse_args(argv)
    if args.case1:
        return case1(args.rounds, args.duration)
    if args.folder is None:
        parser.error("a reproduce output folder, or --case1")
    by_kind = collections.defaultdict(list)
    for path in sorted((args.folder / "runs").glob("*.json")):
        settings = json.loads(path.read_text())["settings"]
        by_kind[_kind(settings)].append(settings)
    print(
        f"{'kind (controller, solver, loop, duration)':46s} runs  build   simulate  summary"
        "  law/step rest/step"
    )
    totals = collections.Counter()
    for kind, runs in by_kind.items():
        scenario = from_dict(runs[0])
        arm = worker_arm(scenario.robot)
        simulate(scenario=scenario.with_overrides({"duration": 2 * scenario.period}), arm=arm)
        sums = collections.Counter()
        timed = runs[: args.per_kind]
        for settings in timed:
            scenario = from_dict(settings)
            start = time.thread_time()
            build_diagram(scenario, arm=arm, watch_divergence=True)
            sums["build"] += time.thread_time() - start
            start, wall = time.thread_time(), time.perf_counter()
            result = simulate(scenario=scenario, arm=arm)
            sums["simulate"] += time.thread_time() - start
            wall = time.perf_counter() - wall
            law, steps = float(result.status[:, 2].sum()), max(1, len(result.status))
            sums["law"] += 1e6 * law / steps
            sums["rest"] += 1e6 * (wall - law) / steps
            start = time.thread_time()
            summarize(result, arm)
            sums["summary"] += time.thread_time() - start
        n = len(timed)
        per_run = {name: value / n for name, value in sums.items()}
        for name in ("build", "simulate", "summary"):
            totals[name] += per_run[name] * len(runs)
        print(
            f"{str(kind):46s} {len(runs):4d} {per_run['build']:6.3f} {per_run['simulate']:9.3f} "
            f"{per_run['summary']:8.3f} {per_run['law']:9.1f} {per_run['rest']:9.1f}"
        )
    print(
        f"\nall {sum(len(r) for r in by_kind.values())} runs (per-run means x counts): "
        f"simulate {totals['simulate']:.1f} s, of it building {totals['build']:.2f} s "
        f"({100 * totals['build'] / totals['simulate']:.1f} %) and the summary "
        f"{totals['summary']:.2f} s ({100 * totals['summary'] / totals['simulate']:.1f} %)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
