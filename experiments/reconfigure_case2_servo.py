"""Case II behind the servo: the controller's families against i22t's screening.

    nice .venv/bin/python experiments/reconfigure_case2_servo.py [--case case2] \
        [--alpha 0.5] [--json experiments/results/reconfigure_case2_servo.json]

The reconfiguring SQP (``sqp-daqp``) behind Drake's servo searches its families
with gravity as a constraint of the slices (``gravity_load``); the torque-feasible
optimum's screening (``optimal --cheap --torque servo``, i22t) searched the
kinematic families from the ideal-loop SQP run and built each start under the
servo's rows. This prints, per family of the controller's search: its ceiling
(its ridge from theta(0), ``estimate_start``), the largest share of an effort
limit gravity takes on its ridge (Drake's gravity), its prediction and reason,
and, for a journey that fails, where (the knot, the distance left, whether the
heading step exists without the torque rows); and per family of the screening's
search, the ridge distance (``ridge_distance``) to each of the controller's.
CPU times (this process) and the load average are printed beside the wall times.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from drake_constrained.horizon.families import find_families, ridge_distance
from drake_constrained.horizon.starts import estimate_start
from drake_constrained.laws import reconfigure as law
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram
from drake_constrained.systems.controllers.reconfigure_plan import (
    heading_target,
    horizon_task,
)


def gravity_share(c, ridge: np.ndarray) -> float:
    """max over the ridge's points and the limited joints of |tau_g| / limit."""
    arm = c.problem.arm
    plant = arm.plant
    context = plant.CreateDefaultContext()
    limits = np.array(
        [plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()]
    )
    shares = []
    for q in ridge[np.all(np.isfinite(ridge), axis=1)]:
        plant.SetPositions(context, arm.full_positions(q))
        shares.append(np.abs(plant.CalcGravityGeneralizedForces(context)[arm.v_indices]) / limits)
    return float(np.max(shares)) if shares else float("nan")


def journey_detail(c, task, family) -> dict:
    """Where the heading towards ``family`` ends (the rollout's own stepper)."""
    target, active = heading_target(task, family)
    from drake_constrained.laws.reconfigure import climbing_law

    stepper = law.JourneyStepper(
        c._heading, task, target, active, climbing_law(c.reconfigure_problem), c._servo_model()
    )
    knots = [np.array(task.q0, dtype=float)]
    progress, _ = stepper.advance(stepper.start(), np.inf, knots)
    q = np.array(knots[-1])
    return {
        "phase": float(progress[law.PHASE]),
        "knots": int(progress[law.KNOTS]),
        "t_end_s": int(progress[law.KNOTS]) * task.period,
        "distance_to_target_rad": float(np.linalg.norm((q - target)[active])),
        "closest_rad": float(progress[law.CLOSEST]),
        "distance_to_ridge_there_rad": float(np.abs(q - family.at(len(knots) - 1))[active].max()),
        "target_gravity_share": gravity_share(c, target[None, :]),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", default="case2")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--json", default="experiments/results/reconfigure_case2_servo.json")
    parser.add_argument("--screening", action="store_true", help="also i22t's families")
    args = parser.parse_args(argv)
    overrides = {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": args.alpha,
        "controller.reconfigure": "auto",
        "internal_loop.kind": "dynamic",
    }
    scenario = load_scenario(args.case, overrides)
    c = build_diagram(scenario).wiring.controller
    steps = int(round(c.task_duration / c.period))
    load0, cpu0, wall0 = os.getloadavg()[0], time.process_time(), time.perf_counter()
    plan = c.search_plan(0.0, c.problem.q0, steps)
    task = horizon_task(c.reconfigure_problem, c.path_preview, 0.0, c.problem.q0, steps)
    rows = []
    for family, p in zip(plan.families, plan.predictions, strict=True):
        row = {
            "family": family.label,
            "ceiling": estimate_start(task, task.q0[None, :], family),
            "gravity_share_max": gravity_share(c, family.ridge),
            "prediction": p.value,
            "arrival_s": p.arrival,
            "reason": p.reason,
        }
        if p.reason in ("no journey", "effort limits", "not arrived"):
            row["journey"] = journey_detail(c, task, family)
        rows.append(row)
        print(row, flush=True)
    out = {
        "case": args.case,
        "alpha": args.alpha,
        "search_wall_s": plan.search_wall_time_s,
        "search_cpu_s": plan.search_cpu_time_s,
        "families": rows,
    }
    if args.screening:
        # i22t's screening searched the kinematic families from the ideal-loop SQP
        # run (studies/search.py: find_families(task, sqp_theta, cheap=True)).
        from drake_constrained.studies.optimal import prepare_task

        opt_scenario = load_scenario(args.case, {"controller.alpha": args.alpha})
        _, _, sqp, opt_task = prepare_task(opt_scenario, None, None, "servo")
        theta = np.asarray(sqp.theta, dtype=float)
        screening = find_families(opt_task, theta, cheap=True)
        out["screening"] = []
        for f in screening:
            d = {
                g.label: ridge_distance(f.ridge, g.ridge, f.active)
                if f.ridge.shape == g.ridge.shape
                else None
                for g in plan.families
            }
            r = {
                "family": f.label,
                "ceiling": estimate_start(task, task.q0[None, :], f)
                if f.ridge.shape[0] == plan.families[0].ridge.shape[0]
                else None,
                "gravity_share_max": gravity_share(c, f.ridge),
                "ridge_distance_to_controller_families": d,
            }
            out["screening"].append(r)
            print(r, flush=True)
    out["cpu_s"] = time.process_time() - cpu0
    out["wall_s"] = time.perf_counter() - wall0
    out["load_average"] = [load0, os.getloadavg()[0]]
    print(f"wall {out['wall_s']:.1f} s CPU {out['cpu_s']:.1f} s load {out['load_average']}")
    write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
