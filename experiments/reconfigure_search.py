"""The reconfiguring controller's search at initialisation, alone: its time and decision.

    nice .venv/bin/python experiments/reconfigure_search.py [--cases case1,case2] \
        [--alphas 0,0.5,1] [--loops ideal,dynamic] [--gravity on,off] \
        [--json experiments/results/reconfigure_search.json]

For each case and alpha: the SQP (``sqp-daqp``) controller with
``controller.reconfigure: auto``, its search over the whole task from theta(0)
(the controller's ``search_plan``, as the initialisation event calls it), timed: wall and
CPU time of the whole search, the wall time of ``find_families`` and of the
rollouts, the load average before and after (the machine is shared: CPU time is
the figure to compare), the families found, every prediction and the decision.
Rows are printed when done and ``--json`` (and a text table beside it) is
rewritten after every row.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from drake_constrained.laws.reconfigure import decide
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram


def run(case: str, alpha: float, loop: str = "ideal", gravity: bool = True) -> dict:
    overrides = {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": alpha,
        "controller.reconfigure": "auto",
        "internal_loop.kind": loop,
    }
    c = build_diagram(load_scenario(case, overrides)).wiring.controller
    steps = int(round(c.task_duration / c.period))
    load_before = os.getloadavg()[0]
    # As the initialisation event searches (behind the servo: its rollouts, and
    # gravity as a constraint of the slices unless --gravity off).
    c.reconfigure_gravity_search = gravity
    plan = c.search_plan(0.0, c.problem.q0, steps)
    choice = decide(plan.predictions, 0, c.reconfigure_margin)
    return {
        "case": case,
        "alpha": alpha,
        "loop": loop,
        "gravity_search": gravity and c._search_load() is not None,
        "reasons": [p.reason for p in plan.predictions],
        "load_average": [load_before, os.getloadavg()[0]],
        **plan.as_dict(),
        "choice": plan.families[choice].label,
        "gain_over_stay": plan.predictions[choice].value / plan.predictions[0].value,
    }


def text_table(rows: list[dict]) -> str:
    head = (
        "| case | alpha | loop | gravity in the search | families | choice | prediction / stay"
        " | search wall [s] | search CPU [s] | find_families wall [s] | find_families CPU [s]"
        " | rollouts wall [s] | load | reasons |\n"
        "|---|---:|---|---|---:|---|---:|---:|---:|---:|---:|---:|---|---|\n"
    )
    lines = [
        f"| {r['case']} | {r['alpha']:g} | {r.get('loop', 'ideal')} | "
        f"{'yes' if r.get('gravity_search') else 'no'} | {len(r['families'])} | {r['choice']} | "
        f"{r['gain_over_stay']:.4f} | {r['search_wall_time_s']:.2f} | "
        f"{r['search_cpu_time_s']:.2f} | {r['families_wall_time_s']:.2f} | "
        f"{r.get('families_cpu_time_s', float('nan')):.2f} | "
        f"{r['rollouts_wall_time_s']:.2f} | "
        f"{r['load_average'][0]:.1f}-{r['load_average'][1]:.1f} | "
        f"{', '.join(x or 'counts' for x in r.get('reasons', []))} |"
        for r in rows
    ]
    return head + "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.5,1")
    parser.add_argument("--loops", default="ideal", help="ideal,dynamic")
    parser.add_argument("--gravity", default="on", help="on,off: behind the servo")
    parser.add_argument("--json", default="experiments/results/reconfigure_search.json")
    args = parser.parse_args(argv)
    rows: list[dict] = []
    out = Path(args.json)
    combos = [
        (case, float(alpha), loop, gravity == "on")
        for case in args.cases.split(",")
        for alpha in args.alphas.split(",")
        for loop in args.loops.split(",")
        for gravity in args.gravity.split(",")
    ]
    for case, alpha, loop, gravity in combos:
        rows.append(run(case, alpha, loop, gravity))
        r = rows[-1]
        print(
            f"{case} alpha {alpha:g} {loop} gravity {gravity}: {r['choice']} "
            f"x{r['gain_over_stay']:.4f} "
            f"wall {r['search_wall_time_s']:.2f} s CPU {r['search_cpu_time_s']:.2f} s "
            f"(families {r['families_wall_time_s']:.2f} s, rollouts "
            f"{r['rollouts_wall_time_s']:.2f} s) load {r['load_average']} {r['reasons']}",
            flush=True,
        )
        write_json(out, {"rows": rows})
        out.with_suffix(".txt").write_text(text_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
