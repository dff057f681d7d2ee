"""An independent check of the horizon optimum on a short horizon: two solvers, two starts.

    nice .venv/bin/python experiments/optimal_check.py [--cases case1,case2] [--alphas 0,0.5,1]
        [--duration 2]

For each case and alpha: J of the SQP run, the optimum by IPOPT from the kinematic-
control run and by SNOPT from the SQP run, their relative difference, each one's
gain over the SQP, the wall time of each solve, and the decoupled upper bound
(:func:`drake_constrained.studies.decoupled_bound`, continuation only).
"""

from __future__ import annotations

import argparse
import sys

from drake_constrained.horizon.optimiser import optimise
from drake_constrained.horizon.task import HorizonTask, objective
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.studies.bound import decoupled_bound


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.5,1")
    parser.add_argument("--duration", type=float, default=2.0)
    args = parser.parse_args(argv)
    for case in args.cases.split(","):
        for alpha in (float(a) for a in args.alphas.split(",")):
            scenario = load_scenario(
                case,
                {"controller.kind": "sqp", "controller.alpha": alpha, "duration": args.duration},
            )
            task = HorizonTask.from_scenario(scenario)
            sqp = simulate(scenario=scenario).theta
            kinematic = simulate(
                scenario=scenario.with_overrides({"controller.kind": "kinematic"})
            ).theta
            J = objective(task, sqp)
            ipopt = optimise(task, kinematic, solver="ipopt")
            snopt = optimise(task, sqp, solver="snopt")
            bound = decoupled_bound(task, sqp, samples=0, restarts=0)
            print(
                f"{case} alpha={alpha:g} {args.duration:g}s: J_sqp={J:.12g} "
                f"ipopt(kinematic start)={ipopt.objective:.12g} "
                f"[{ipopt.status}, {ipopt.wall_time_s:.1f}s, "
                f"gain {ipopt.objective / J - 1:+.2e}] "
                f"snopt(sqp start)={snopt.objective:.12g} "
                f"[{snopt.status}, {snopt.wall_time_s:.1f}s, "
                f"gain {snopt.objective / J - 1:+.2e}] "
                f"ipopt/snopt-1={ipopt.objective / snopt.objective - 1:+.2e} "
                f"decoupled bound/J_sqp-1={bound.objective / J - 1:+.2e}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
