"""Where the torque-feasible optimum's screening start of a family stalls (i22t).

    nice .venv/bin/python experiments/reconfigure_screening_start.py [--case case2] \
        [--alpha 0.5] [--family family-3] \
        [--json experiments/results/reconfigure_screening_start.json]

``optimal --cheap --torque servo`` screens a family by its start
(``reconfiguring_start(..., until_arrival=True)``: each step pulled towards the
family's ridge 1 s in under the servo's rows, until the distance has not shrunk for
50 steps) and scores it by ``estimate_start``: the start's J plus the family's
ridge from the stall on, *wherever the stall is*. This builds that start for one
family and prints where it stalled: the time, |theta - target| and the largest
joint distance to the ridge there [rad], the estimate, and what the ridge alone
(the ceiling) would give.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from drake_constrained.horizon.families import find_families
from drake_constrained.horizon.starts import Plan, estimate_start, reconfiguring_start
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.studies.optimal import prepare_task


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", default="case2")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--family", default="family-3")
    parser.add_argument("--json", default="experiments/results/reconfigure_screening_start.json")
    args = parser.parse_args(argv)
    load0, cpu0, wall0 = os.getloadavg()[0], time.process_time(), time.perf_counter()
    scenario = load_scenario(args.case, {"controller.alpha": args.alpha})
    _, _, sqp, task = prepare_task(scenario, None, None, "servo")
    reference = np.asarray(sqp.theta, dtype=float)
    family = next(f for f in find_families(task, reference, cheap=True) if f.label == args.family)
    plan = Plan(0.0, 1.0)
    prefix = reconfiguring_start(task, reference, family, plan, until_arrival=True)
    M = len(prefix) - 1
    active = family.active if family.active is not None else np.ones(task.q0.size, bool)
    target = np.where(active, family.at(int(round(plan.target / task.period))), prefix[-1])
    out = {
        "case": args.case,
        "alpha": args.alpha,
        "family": args.family,
        "stall_time_s": M * task.period,
        "distance_to_target_rad": float(np.linalg.norm((prefix[-1] - target)[active])),
        "distance_to_ridge_max_joint_rad": float(np.abs(prefix[-1] - family.at(M))[active].max()),
        "estimate": estimate_start(task, prefix, family),
        "ceiling": estimate_start(task, task.q0[None, :], family),
        "sqp_J": estimate_start(task, reference, family),
        "cpu_s": time.process_time() - cpu0,
        "wall_s": time.perf_counter() - wall0,
        "load_average": [load0, os.getloadavg()[0]],
    }
    print(out, flush=True)
    write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
