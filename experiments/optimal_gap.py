"""The greedy gap: per-step methods against the horizon optimum, several starts.

    nice .venv/bin/python experiments/optimal_gap.py --cases case1,case2 --alphas 0,0.5,1 \
        --duration 4 [--starts sqp,sqp-other-branch,kinematic,qp,perturbed] \
        [--window KNOTS] [--time-limit S] [--set KEY=VALUE ...] [--json FILE]

For each case, alpha and start: the horizon optimum
(:func:`drake_constrained.studies.optimal.solve_scenario`), its objective J and
its gain over the SQP run of the same alpha, the wall time of the solve; then per
(case, alpha) the best optimum over the starts, the spread of the optima (max -
min over the starts, relative) and every per-step method's J over the best
optimum (kinematic control at the Table 2 gains, SQP, QP, diff IK constrained),
with J = a_k W_k + a_r W_r of that method's own run. Each row is printed when it
is done; ``--json`` is rewritten (atomically) after every row.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from drake_constrained.horizon.task import HorizonTask
from drake_constrained.laws.kinematic import TABLE2_GAINS
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario, parse_override
from drake_constrained.simulation import simulate
from drake_constrained.studies import optimal


def method_objectives(scenario, task) -> dict[str, float]:
    """J of every per-step method's own run (weights of ``task``)."""
    runs = {
        "sqp": {"controller.kind": "sqp"},
        "qp": {"controller.kind": "qp"},
        "diffik-constrained": {"controller.kind": "diffik-constrained"},
    }
    for experiment, (K_k, K_r) in TABLE2_GAINS.items():
        runs[f"kinematic exp. {experiment}"] = {
            "controller.kind": "kinematic",
            "controller.K_k": K_k,
            "controller.K_r": K_r,
        }
    a_k, a_r = task.weights
    out = {}
    for name, overrides in runs.items():
        s = simulate(scenario=scenario.with_overrides(overrides)).summary
        out[name] = a_k * s.W_k + a_r * s.W_r
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.5,1")
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--starts", default="sqp,sqp-other-branch,kinematic,qp,perturbed")
    parser.add_argument("--window", type=int)
    parser.add_argument("--solver", default="ipopt")
    parser.add_argument("--time-limit", type=float)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--no-methods", action="store_true", help="skip the other methods' runs")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    overrides = dict(parse_override(text) for text in args.set)
    rows, groups = [], []
    print(f"# load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores", flush=True)
    for case in args.cases.split(","):
        for alpha in (float(a) for a in args.alphas.split(",")):
            scenario = load_scenario(
                case, {**overrides, "controller.alpha": alpha, "duration": args.duration}
            )
            found = []
            for start in args.starts.split(","):
                began = time.perf_counter()
                done = optimal.solve_scenario(
                    scenario,
                    start=start,
                    window=args.window,
                    solver=args.solver,
                    time_limit=args.time_limit,
                )
                s = done.result.summary
                row = {
                    "case": case,
                    "alpha": alpha,
                    "start": start,
                    "duration": args.duration,
                    "objective": s.study["objective"],
                    "sqp_objective": s.study["sqp_objective"],
                    "gain_over_sqp": s.study["gain_over_sqp"],
                    "start_objective": s.study["start_objective"],
                    "W_k": s.W_k,
                    "W_r": s.W_r,
                    "sqp_W_k": s.study["sqp_W_k"],
                    "sqp_W_r": s.study["sqp_W_r"],
                    "status": s.study["solver_status"],
                    "feasible": s.study["feasibility"]["ok"],
                    "solve_s": s.study["optimal_wall_time_s"],
                    "total_s": time.perf_counter() - began,
                    "evaluations": s.study["solver_evaluations"],
                    "settings": overrides,
                }
                rows.append(row)
                found.append(row)
                print(
                    f"{case} alpha={alpha:g} start={start:17s} J={row['objective']:.12g} "
                    f"gain_over_sqp={row['gain_over_sqp']:+.3e} status={row['status']} "
                    f"feasible={row['feasible']} solve={row['solve_s']:.1f}s",
                    flush=True,
                )
                if args.json:
                    write_json(args.json, {"rows": rows, "groups": groups})
            best = max(r["objective"] for r in found)
            worst = min(r["objective"] for r in found)
            group = {
                "case": case,
                "alpha": alpha,
                "best": best,
                "spread": (best - worst) / abs(best),
                "best_gain_over_sqp": (best - found[0]["sqp_objective"])
                / abs(found[0]["sqp_objective"]),
            }
            if not args.no_methods:
                task = HorizonTask.from_scenario(scenario)
                group["share_of_optimum"] = {
                    name: J / best for name, J in method_objectives(scenario, task).items()
                }
            groups.append(group)
            shares = "".join(f" {k}={v:.9f}" for k, v in group.get("share_of_optimum", {}).items())
            print(
                f"== {case} alpha={alpha:g}: best J={best:.12g} gain over SQP "
                f"{group['best_gain_over_sqp']:+.3e}, spread over starts "
                f"{group['spread']:.2e};{shares}",
                flush=True,
            )
            if args.json:
                write_json(args.json, {"rows": rows, "groups": groups})
    return 0


if __name__ == "__main__":
    sys.exit(main())
