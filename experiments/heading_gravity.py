"""Why the heading cannot reach the family that pays behind the servo: gravity on the way.

    nice .venv/bin/python experiments/heading_gravity.py [--scenario case1] [--alpha 0.5] \
        [--family family-1] [--margins 0.01,0.02,0.03] [--speeds 1,0.5,0.25] \
        [--servo-margin 0.01] [--json experiments/results/heading_gravity_case1_a0.5.json]

The controller's search (``controller.reconfigure: auto``, the SQP on daqp, the
dynamic loop with ``internal_loop.gravity_margin`` = ``--servo-margin``) finds the
families at t = 0; its rollout towards ``--family`` is then repeated two ways, the
heading alone (no greedy climb after it, so every knot is a heading step):

- **quasi-static**: the ideal loop's heading (no servo, no rate limit) with only
  gravity's rows, |tau_g(theta~)| <= (1 - M) limit on each limited actuator
  (linearised at theta, as the controller's rows; relaxed to "no further" past
  it), for each M of ``--margins``: is there a journey on which gravity alone stays
  within the margin, and what is it worth (the journey, then the ridge:
  ``estimate_start``, for a journey that ends within the controller's 0.15 rad of
  the ridge) against staying?
- **behind the servo**: the controller's own rollout model (its torque rows, the
  request's and gravity's at ``--servo-margin``, the rate limit, the look-ahead
  tube) with the speed bound scaled by each of ``--speeds``: where the rows stop
  the heading, and how much of s1's limit gravity takes there.

Every knot is read by Drake's double plant (experiments/torque_optimum.py's
``drake_shares``, independent of the rows): gravity's largest share of a limit on
the journey, and the request's of its bound. Rows are printed when done and
``--json`` rewritten after each.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from drake_constrained.horizon.starts import arrival_distance, estimate_start
from drake_constrained.laws import reconfigure as law
from drake_constrained.laws.servo_torque import TorqueRows
from drake_constrained.laws.step_problem import Tube
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram
from drake_constrained.systems.controllers.reconfigure_plan import heading_target, horizon_task

sys.path.insert(0, str(Path(__file__).resolve().parent))
from torque_optimum import drake_shares  # noqa: E402  (Drake's double plant)

#: How a heading that has not arrived ended (the stepper's phases, no climb after it).
PHASES = {
    law.ENDED: "stalled",
    law.FAILED: "not there after 15 s",
    law.EFFORT_STOPPED: "stopped by the torque rows",
}


class GravityRows:
    """The servo's gravity rows alone, quasi-static: the step's theta~ = theta + T x
    keeps |tau_g| within (1 - margin) limit [N m] (``torque`` a ServoTorque)."""

    def __init__(self, torque, margin: float):
        self.torque = torque
        self.bound = (1.0 - margin) * torque.limits

    def rows_for(self, theta, v1, theta_0, period):
        g, dg = self.torque.gravity_and_derivative(theta)
        bound = self.bound
        upper = np.where(g > bound, 0.0, bound - g)
        lower = np.where(g < -bound, 0.0, -bound - g)
        return TorqueRows(period * dg, lower, upper, 0)


def journey(controller, task, family, servo) -> tuple[np.ndarray, float]:
    """(the heading's knots (M + 1, n) [rad], its end phase) towards ``family``'s
    ridge :data:`~law.TARGET_AFTER` s in, as the controller's rollout heads."""
    target, active = heading_target(task, family)
    stepper = law.JourneyStepper(controller._heading, task, target, active, None, servo)
    knots = [np.array(task.q0, dtype=float)]
    progress, _ = stepper.advance(stepper.start(), np.inf, knots)
    return np.array(knots), float(progress[law.PHASE])


def row(kind, setting, knots, phase, task, family, stay, arm, loop) -> dict:
    gravity, request = drake_shares(arm, knots, loop, task.period)
    worst = gravity.max(axis=1)
    last = len(knots) - 1
    distance = arrival_distance(knots[-1], family, last)
    arrived = distance <= law.ARRIVAL_DISTANCE
    # The ridge's value after the journey counts only for a journey that got there.
    value = estimate_start(task, knots, family) if arrived else None
    return {
        "kind": kind,
        "setting": setting,
        "end": "arrived" if arrived else PHASES[phase],
        "journey_s": last * task.period,
        "distance_rad": distance,
        "gravity_max": float(worst.max()),
        "gravity_at_end": float(worst[-1]),
        "request_max": float(request.max()) if len(request) else 0.0,
        "estimate": value,
        "estimate_over_stay": None if value is None else value / stay,
    }


def text(rows: list[dict], head: str) -> str:
    lines = [
        head,
        "",
        "| heading | setting | end | journey [s] | distance to ridge [rad] | gravity max / limit"
        " | gravity at the end | request / bound | estimate | / staying |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        estimate = "-" if r["estimate"] is None else f"{r['estimate']:.6g}"
        ratio = "-" if r["estimate_over_stay"] is None else f"{r['estimate_over_stay']:.4f}"
        lines.append(
            f"| {r['kind']} | {r['setting']} | {r['end']} | {r['journey_s']:.2f} | "
            f"{r['distance_rad']:.3f} | {r['gravity_max']:.4f} | {r['gravity_at_end']:.4f} | "
            f"{r['request_max']:.3f} | {estimate} | {ratio} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="case1")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--family", default="family-1")
    parser.add_argument("--margins", default="0.01,0.02,0.03")
    parser.add_argument("--speeds", default="1,0.5,0.25")
    parser.add_argument("--servo-margin", type=float, default=0.01)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    scenario = load_scenario(
        args.scenario,
        {
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.alpha": args.alpha,
            "controller.reconfigure": "auto",
            "internal_loop.kind": "dynamic",
            "internal_loop.gravity_margin": args.servo_margin,
        },
    )
    controller = build_diagram(scenario).wiring.controller
    steps = int(round(controller.task_duration / controller.period))
    begin = time.perf_counter()
    plan = controller.search_plan(0.0, controller.problem.q0, steps)
    labels = [f.label for f in plan.families]
    if args.family not in labels:
        print(f"error: --family: {args.family!r} is not one of {labels}", file=sys.stderr)
        return 2
    family = plan.families[labels.index(args.family)]
    stay = plan.predictions[0].value
    head = (
        f"{args.scenario}, alpha {args.alpha:g}: {args.family} from theta(0); staying "
        f"{stay:.6g}; the search at gravity margin {args.servo_margin:g} "
        f"({time.perf_counter() - begin:.1f} s): "
        + ", ".join(f"{p.label} {p.reason or f'{p.value:.6g}'}" for p in plan.predictions)
    )
    print(head, flush=True)
    task = horizon_task(
        controller.reconfigure_problem, controller.path_preview, 0.0, controller.problem.q0, steps
    )
    torque, a_max, tube = controller._servo_model()
    arm, loop = controller.problem.arm, scenario.internal_loop
    rows = []

    def done(r):
        rows.append(r)
        print(text([r], "").splitlines()[-1], flush=True)
        if args.json:
            write_json(args.json, {"head": head, "rows": rows})
            args.json.with_suffix(".txt").write_text(text(rows, head))

    for margin in (float(m) for m in args.margins.split(",")):
        servo = (GravityRows(torque, margin), np.inf, Tube(task.delta))
        knots, phase = journey(controller, task, family, servo)
        done(
            row(
                "quasi-static",
                f"gravity <= {1 - margin:g}",
                knots,
                phase,
                task,
                family,
                stay,
                arm,
                loop,
            )
        )
    for speed in (float(s) for s in args.speeds.split(",")):
        slow = dataclasses.replace(task, speed=task.speed * speed)
        knots, phase = journey(controller, slow, family, (torque, a_max, tube))
        done(
            row(
                "behind the servo",
                f"speed x {speed:g}",
                knots,
                phase,
                slow,
                family,
                stay,
                arm,
                loop,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
