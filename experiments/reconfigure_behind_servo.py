"""What a family pays when headed for anyway behind Drake's servo (the effort limits).

    nice .venv/bin/python experiments/reconfigure_behind_servo.py [--cases case1,case2] \
        [--alphas 0,0.5] [--families family-1] [--duration 40] \
        [--json experiments/results/reconfigure_behind_servo.json]

The decision of ``controller.reconfigure: auto`` behind the servo refuses the
families that pay in the ideal loop (``effort limits``: the servo's torque and
gravity rows stop the heading). This runs the SQP (``sqp-daqp``) behind the
servo with the decision forced to head for each family given at t = 0
(``Reconfiguring.reconfigure_forced``), the heading step within the torque rows,
and reports the run's J, its ratio to the global optimum (ideal loop) and to the
plain controller, the feasibility figures, and the largest share of Baxter's s1
effort limit that gravity alone takes on the family's ridge (Drake's gravity).
Rows are printed when done and ``--json`` (and ``.txt``) rewritten after each.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from drake_constrained.results import write_json
from drake_constrained.run_summary import RunSummary
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram, simulate
from drake_constrained.systems.controllers.reconfigure import Reconfiguring

sys.path.insert(0, str(Path(__file__).parent))
from reconfigure import OPTIMUM  # noqa: E402


def overrides(alpha: float, duration: float, mode: str) -> dict:
    return {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": alpha,
        "controller.reconfigure": mode,
        "internal_loop.kind": "dynamic",
        "duration": duration,
    }


def gravity_shares(case: str, alpha: float, duration: float, labels: list[str]) -> dict:
    """label -> max over the family's ridge of |tau_g| / effort limit on each joint."""
    from drake_constrained.horizon.families import find_families
    from drake_constrained.systems.controllers.reconfigure_plan import horizon_task

    c = build_diagram(load_scenario(case, overrides(alpha, duration, "auto"))).wiring.controller
    steps = int(round(c.task_duration / c.period))
    task = horizon_task(c.reconfigure_problem, c.path_preview, 0.0, c.problem.q0, steps)
    reference = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    # The controller's own search (behind the servo: gravity in the slices), so the
    # labels are those its decision and the forced choice use.
    families = find_families(
        task,
        reference,
        times=[1.0, 0.5 * task.N * task.period],
        cheap=True,
        load=c._search_load(),
    )
    arm = c.problem.arm
    plant = arm.plant
    context = plant.CreateDefaultContext()
    limits = np.array(
        [plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()]
    )
    out = {}
    for f in families:
        if f.label not in labels:
            continue
        shares = []
        for q in f.ridge[np.all(np.isfinite(f.ridge), axis=1)]:
            plant.SetPositions(context, arm.full_positions(q))
            shares.append(
                np.abs(plant.CalcGravityGeneralizedForces(context)[arm.v_indices]) / limits
            )
        out[f.label] = np.max(shares, axis=0).tolist()
    return out


def figures(case: str, alpha: float, summary: RunSummary, delta: float) -> dict:
    sat = summary.saturation
    J = alpha * summary.W_k + (1.0 - alpha) * summary.W_r
    return {
        "J": J,
        "tube_over_delta": summary.tracking_error_max_axis_m / delta,
        "residual_max_m": summary.constraint_violation_max,
        "speed_over_bound": summary.joint_speed_max_over_bound,
        "torque_saturation_fraction": None if sat is None else sat.fraction,
        "solver_failures": summary.solver_failures,
    }


def text_table(rows: list[dict]) -> str:
    head = (
        "| case | alpha | headed for | J | J / optimum | J / off | tube / delta | max abs f [m]"
        " | speed / v | saturation | failures | s1 gravity / limit on the ridge |\n"
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for r in rows:
        optimum = OPTIMUM.get((r["case"], r["alpha"]))
        share = r.get("s1_gravity_share")
        of_optimum = "-" if optimum is None else f"{r['J'] / optimum:.4f}"
        lines.append(
            f"| {r['case']} | {r['alpha']:g} | {r['family']} | {r['J']:.6g} | "
            f"{of_optimum} | {r['J_over_off']:.4f} | "
            f"{r['tube_over_delta']:.6f} | {r['residual_max_m']:.1e} | "
            f"{r['speed_over_bound']:.6f} | {r['torque_saturation_fraction']:.4f} | "
            f"{r['solver_failures']} | {'-' if share is None else f'{share:.3f}'} |"
        )
    return head + "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.5")
    parser.add_argument("--families", default="family-1")
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--json", default="experiments/results/reconfigure_behind_servo.json")
    args = parser.parse_args(argv)
    labels = args.families.split(",")
    rows: list[dict] = []
    out = Path(args.json)
    for case in args.cases.split(","):
        for alpha in (float(a) for a in args.alphas.split(",")):
            scenario = load_scenario(case, overrides(alpha, args.duration, "off"))
            delta = scenario.controller.delta
            off = figures(case, alpha, simulate(scenario=scenario).summary, delta)
            rows.append({"case": case, "alpha": alpha, "family": "off", **off, "J_over_off": 1.0})
            shares = gravity_shares(case, alpha, args.duration, labels)
            for label in labels:
                Reconfiguring.reconfigure_forced = label
                try:
                    scenario = load_scenario(case, overrides(alpha, args.duration, "auto"))
                    s = simulate(scenario=scenario).summary
                finally:
                    Reconfiguring.reconfigure_forced = None
                search = s.study["reconfigure"][0]
                choice = search["choice"]
                r = figures(case, alpha, s, delta)
                rows.append(
                    {
                        "case": case,
                        "alpha": alpha,
                        "family": choice,
                        **r,
                        "J_over_off": r["J"] / off["J"],
                        "gravity_share_max": shares.get(label),
                        "s1_gravity_share": shares[label][1] if label in shares else None,
                        # The search's families and its own decision's predictions
                        # (value, arrival, reason), which the forced choice overrode.
                        "families": search["families"],
                        "predictions": search["predictions"],
                    }
                )
                print(
                    f"{case} alpha {alpha:g} {choice}: J {r['J']:.6g} ({r['J'] / off['J']:.4f} "
                    f"of off) tube {r['tube_over_delta']:.4f} f {r['residual_max_m']:.1e} "
                    f"sat {r['torque_saturation_fraction']} s1 gravity "
                    f"{rows[-1]['s1_gravity_share']}",
                    flush=True,
                )
                write_json(out, {"duration": args.duration, "rows": rows})
                out.with_suffix(".txt").write_text(text_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
