"""The reconfiguring controller against the global optimum and the plain methods.

    nice .venv/bin/python experiments/reconfigure.py [--cases case1,case2] \
        [--alphas 0,0.5,1] [--loops ideal,dynamic] [--methods sqp-daqp,qp] \
        [--duration 40] [--effort-limit-scale 1,1.25] [--gravity-margin 0.05,0.01] \
        [--modes off,auto] [--json experiments/results/reconfigure.json]

For each case, alpha, internal loop and method (``sqp-daqp``: the SQP on our
daqp SQP, ``sqp``: SNOPT, ``qp``): the run with ``controller.reconfigure: off``
and with ``auto``, each one's J = a_k W_k + a_r W_r, its ratio to the global
optimum of docs/optimal.md's table (:data:`OPTIMUM`, 40 s) and to the same
controller off, and the run's feasibility figures (tube per axis / delta, max
|f|, speed / bound, torque saturation, fallbacks), the search's wall time and the
decision. Each row is printed when done and ``--json`` (and the text table beside
it, ``.txt``) is rewritten after every row, so an interrupted table keeps its rows.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

#: (case, alpha) -> the global optimum's J over 40 s (docs/optimal.md, the true
#: front's table; where it has two runs, the higher J).
OPTIMUM = {
    ("case1", 0.0): 3.79935,
    ("case1", 0.5): 1.901747,
    ("case1", 1.0): 0.00647642,
    ("case2", 0.0): 3.81636,
    ("case2", 0.5): 1.910267,
    ("case2", 1.0): 0.00647642,
}

METHODS = {
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
    "sqp": {"controller.kind": "sqp", "controller.solver": "snopt"},
    "qp": {"controller.kind": "qp"},
}


def run(
    case: str,
    alpha: float,
    loop: str,
    method: str,
    mode: str,
    duration: float,
    scale: float = 1.0,
    gravity_margin: float | None = None,
) -> dict:
    overrides = {
        **METHODS[method],
        "controller.alpha": alpha,
        "controller.reconfigure": mode,
        "internal_loop.kind": loop,
        "duration": duration,
    }
    if scale != 1.0:
        overrides["internal_loop.effort_limit_scale"] = scale
    if gravity_margin is not None:
        overrides["internal_loop.gravity_margin"] = gravity_margin
    scenario = load_scenario(case, overrides)
    start = time.perf_counter()
    s = simulate(scenario=scenario).summary
    J = alpha * s.W_k + (1.0 - alpha) * s.W_r
    decisions = s.study.get("reconfigure") or []
    sat = s.saturation  # None on the ideal loop
    return {
        "case": case,
        "alpha": alpha,
        "loop": loop,
        "method": method,
        "reconfigure": mode,
        "effort_limit_scale": scale,
        "gravity_margin": scenario.internal_loop.gravity_margin,
        "J": J,
        "W_k": s.W_k,
        "W_r": s.W_r,
        "tube_over_delta": s.tracking_error_max_axis_m / scenario.controller.delta,
        "residual_max_m": s.constraint_violation_max,
        "speed_over_bound": s.joint_speed_max_over_bound,
        "torque_saturation_fraction": None if sat is None else sat.fraction,
        "solver_failures": s.solver_failures,
        "solve_time_ms_median": s.solve_time_ms_median,
        "wall_s": time.perf_counter() - start,
        "search_wall_s": decisions[0]["search_wall_time_s"] if decisions else None,
        "search_cpu_s": decisions[0].get("search_cpu_time_s") if decisions else None,
        "choices": [d["choice"] for d in decisions],
    }


def text_table(rows: list[dict]) -> str:
    head = (
        "| case | alpha | loop | method | effort limits | gravity margin | reconfigure | J"
        " | J / optimum | J / off | tube / delta"
        " | max abs f [m] | speed / v | saturation | search [s] | search CPU [s] | choices |\n"
        "|---|---:|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n"
    )
    lines = []
    same = ("case", "alpha", "loop", "method", "effort_limit_scale", "gravity_margin")
    for r in rows:
        off = [
            o["J"]
            for o in rows
            if o["reconfigure"] == "off" and all(o.get(k) == r.get(k) for k in same)
        ]
        optimum = OPTIMUM.get((r["case"], r["alpha"]))
        sat = r["torque_saturation_fraction"]
        search = r["search_wall_s"]
        cpu = r.get("search_cpu_s")
        of_optimum = "-" if optimum is None else f"{r['J'] / optimum:.4f}"
        lines.append(
            f"| {r['case']} | {r['alpha']:g} | {r['loop']} | {r['method']} "
            f"| {r.get('effort_limit_scale', 1.0):g}x | {r.get('gravity_margin', 0.05):g} "
            f"| {r['reconfigure']} "
            f"| {r['J']:.6g} | {of_optimum} | "
            f"{(r['J'] / off[0]) if off else float('nan'):.4f} | {r['tube_over_delta']:.6f} | "
            f"{r['residual_max_m']:.1e} | {r['speed_over_bound']:.6f} | "
            f"{'-' if sat is None else f'{sat:.4f}'} | "
            f"{'-' if search is None else f'{search:.1f}'} | "
            f"{'-' if cpu is None else f'{cpu:.1f}'} | "
            f"{', '.join(r['choices']) or '-'} |"
        )
    return head + "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.5,1")
    parser.add_argument("--loops", default="ideal,dynamic")
    parser.add_argument("--methods", default="sqp-daqp")
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument(
        "--effort-limit-scale", default="1", help="internal_loop.effort_limit_scale values"
    )
    parser.add_argument(
        "--gravity-margin", help="internal_loop.gravity_margin values (default the scenario's)"
    )
    parser.add_argument("--modes", default="off,auto", help="controller.reconfigure values")
    parser.add_argument("--json", default="experiments/results/reconfigure.json")
    args = parser.parse_args(argv)
    for method in args.methods.split(","):
        if method not in METHODS:
            print(f"error: --methods: {method!r} is not one of {list(METHODS)}", file=sys.stderr)
            return 2
    rows: list[dict] = []
    out = Path(args.json)
    margins = [None] if args.gravity_margin is None else args.gravity_margin.split(",")
    grid = itertools.product(
        args.cases.split(","),
        (float(a) for a in args.alphas.split(",")),
        args.loops.split(","),
        args.methods.split(","),
        (float(s) for s in args.effort_limit_scale.split(",")),
        (None if m is None else float(m) for m in margins),
        args.modes.split(","),
    )
    for case, alpha, loop, method, scale, margin, mode in grid:
        r = run(case, alpha, loop, method, mode, args.duration, scale, margin)
        rows.append(r)
        print(
            f"{case} alpha {alpha:g} {loop} {method} x{scale:g} margin {r['gravity_margin']:g} "
            f"{mode}: J {r['J']:.6g} tube {r['tube_over_delta']:.6f} "
            f"f {r['residual_max_m']:.1e} speed {r['speed_over_bound']:.6f} "
            f"sat {r['torque_saturation_fraction']} {r['choices']} ({r['wall_s']:.0f} s)",
            flush=True,
        )
        write_json(out, {"duration": args.duration, "rows": rows})
        out.with_suffix(".txt").write_text(text_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
