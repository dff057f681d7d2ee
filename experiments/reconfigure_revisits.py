"""The reconfiguring controller's revisits, whole and spread over control steps.

    nice .venv/bin/python experiments/reconfigure_revisits.py \
        [--runs panda_case1:0.5:ideal,case1:0.5:dynamic] [--method sqp-daqp|qp] \
        [--budgets inf,default,4] [--json experiments/results/reconfigure_revisits.json]

For each run (case:alpha:loop, 40 s): the controller with ``reconfigure: off``,
and with ``auto`` at each revisit budget (``inf``: the whole revisit in its first
step, as before; a number: rollout steps per control step,
``Reconfiguring.revisit_budget``; ``default``: the controller's own). Per run: J,
each revisit (its start, when it decided, the choice), and the thread CPU time
of every control step (the whole ``_update``: the revisit's slice is inside it)
as median and p99 over the run and
over the steps that carry a revisit's slice, each with its ratio to the ``off``
run's median and p99 of the same invocation; the load average before and after
(the machine is shared: compare ratios within one invocation).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers.reconfigure import Reconfiguring

METHODS = {
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
    "qp": {"controller.kind": "qp", "controller.qp_solver": "daqp"},
}


class _Timed:
    """Wraps a controller class's ``_update``: each call's thread CPU time [s], and
    whether a revisit was under way at its start or its end."""

    def __init__(self, cls):
        self.cls, self.original = cls, cls._update
        self.cpu: list[float] = []
        self.revisiting: list[bool] = []

    def __enter__(self):
        timed = self

        def update(system, context, discrete_state):
            if system._heading is None:
                start = time.thread_time()
                timed.original(system, context, discrete_state)
                timed.cpu.append(time.thread_time() - start)
                timed.revisiting.append(False)
                return
            state, decision = system._revisit_state, system._decision_state
            before = context.get_discrete_state(state).value()[0] == 1.0
            due = context.get_discrete_state(decision).value()[4]
            start = time.thread_time()
            timed.original(system, context, discrete_state)
            timed.cpu.append(time.thread_time() - start)
            after = discrete_state.get_vector(state).value()[0] == 1.0
            # A revisit's step: one under way, or one started and decided at once.
            decided = discrete_state.get_vector(decision).value()[4] != due
            timed.revisiting.append(bool(before or after or decided))

        self.cls._update = update
        return self

    def __exit__(self, *exc):
        self.cls._update = self.original


def _figures(cpu: np.ndarray) -> dict:
    if not cpu.size:
        return {"median_ms": math.nan, "p99_ms": math.nan, "steps": 0}
    return {
        "median_ms": 1e3 * float(np.median(cpu)),
        "p99_ms": 1e3 * float(np.percentile(cpu, 99)),
        "steps": int(cpu.size),
    }


def run(case: str, alpha: float, loop: str, method: str, budget, off: bool = False) -> dict:
    overrides = {
        **METHODS[method],
        "controller.alpha": alpha,
        "internal_loop.kind": loop,
        "controller.reconfigure": "off" if off else "auto",
    }
    scenario = load_scenario(case, overrides)
    Reconfiguring.revisit_budget = budget
    # The mixin's _update is every reconfiguring shell's (off: its own step only).
    with _Timed(Reconfiguring) as timed:
        s = simulate(scenario=scenario).summary
    Reconfiguring.revisit_budget = None
    cpu = np.asarray(timed.cpu)
    revisiting = np.asarray(timed.revisiting, dtype=bool)
    reports = s.get("reconfigure") or []
    return {
        "case": case,
        "alpha": alpha,
        "loop": loop,
        "method": method,
        "budget": "off" if off else ("default" if budget is None else budget),
        "J": alpha * s["W_k"] + (1.0 - alpha) * s["W_r"],
        "search_cpu_time_s": reports[0]["search_cpu_time_s"] if reports else None,
        "choice_at_start": reports[0]["choice"] if reports else None,
        "revisits": [
            {k: r[k] for k in ("revisit", "decided_at", "choice", "reasons")} for r in reports[1:]
        ],
        "steps": _figures(cpu),
        "revisit_steps": _figures(cpu[revisiting]),
    }


def _table(rows: list[dict]) -> str:
    lines = [
        "| case | alpha | loop | method | budget | J | J / off | median [ms] | p99 [ms] | "
        "median / off | p99 / off | revisit steps | their median / off | their p99 / off | "
        "revisits (start -> decided: choice) |",
        "|---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    off = {}
    for r in rows:
        key = (r["case"], r["alpha"], r["loop"], r["method"])
        if r["budget"] == "off":
            off[key] = r
        base = off.get(key)
        m0 = base["steps"]["median_ms"] if base else math.nan
        p0 = base["steps"]["p99_ms"] if base else math.nan
        visits = "; ".join(
            f"{v['revisit']:.2f} -> {v['decided_at']:.2f}: {v['choice']}" for v in r["revisits"]
        )
        lines.append(
            f"| {r['case']} | {r['alpha']:g} | {r['loop']} | {r['method']} | {r['budget']} | "
            f"{r['J']:.6g} | {r['J'] / base['J'] if base else math.nan:.4f} | "
            f"{r['steps']['median_ms']:.3f} | {r['steps']['p99_ms']:.3f} | "
            f"{r['steps']['median_ms'] / m0:.2f} | {r['steps']['p99_ms'] / p0:.2f} | "
            f"{r['revisit_steps']['steps']} | {r['revisit_steps']['median_ms'] / m0:.2f} | "
            f"{r['revisit_steps']['p99_ms'] / p0:.2f} | {visits or '-'} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="panda_case1:0.5:ideal,case1:0.5:dynamic")
    parser.add_argument("--method", default="sqp-daqp", choices=sorted(METHODS))
    parser.add_argument("--budgets", default="inf,default")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    rows = []
    for spec in args.runs.split(","):
        case, alpha, loop = spec.split(":")
        budgets = [None if b == "default" else float(b) for b in args.budgets.split(",")]
        for off, budget in [(True, None), *((False, b) for b in budgets)]:
            load_before = os.getloadavg()
            start = time.process_time()
            row = run(case, float(alpha), loop, args.method, budget, off)
            row["cpu_time_s"] = time.process_time() - start
            row["load_before"], row["load_after"] = load_before, os.getloadavg()
            rows.append(row)
            print(_table(rows).splitlines()[-1], row["load_before"][0], row["load_after"][0])
            sys.stdout.flush()
            if args.json is not None:
                write_json(args.json, rows)
                args.json.with_suffix(".txt").write_text(_table(rows))
    print(_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
