"""The torque-feasible horizon optimum against the kinematic one and the dynamic loop.

    nice .venv/bin/drake-constrained optimal --scenario CASE --alpha A --cheap \
        --torque servo --workers 1 --time-limit 120 --no-plots --out RUNS/CASE_aA
    nice .venv/bin/python experiments/torque_optimum.py --runs RUNS \
        [--cases case1,case2] [--alphas 0,0.5] [--json experiments/results/torque_optimum.json]

For each case and alpha with an ``optimal --torque servo`` output in ``--runs``
(``CASE_aALPHA/summary.json`` and its ``checkpoint.npz``): J of the
torque-feasible optimum, its ratio to the kinematic global optimum
(experiments/reconfigure.py's OPTIMUM) and the dynamic loop's controllers' J
(experiments/results/reconfigure_servo.json: sqp-daqp and QP, reconfigure off and
auto) as fractions of it; the optimum's rows checked at every knot by Drake's
double plant (``CalcGravityGeneralizedForces``, ``CalcInverseDynamics``),
independently of horizon/torque.py; and two replays of its knots behind Drake's
servo (``internal_loop.kind=dynamic``): the knots' velocities fed forward
(u_n = (theta_n+1 - theta_n) / T, what the rows model) and the replay controller
of ``optimal`` (u_n = (theta_n+1 - theta(t_n)) / T, closing the loop on the
plant's position), each one's saturation and tube from the loggers.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from pydrake.multibody.tree import MultibodyForces

from drake_constrained.horizon.torque import KnotTorque, TorqueRows
from drake_constrained.laws.problem import StepResult
from drake_constrained.laws.servo_torque import GRAVITY_MARGIN, TORQUE_MARGIN
from drake_constrained.maths.robot import load_arm
from drake_constrained.results import write_json
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers.base import ControllerSystem
from drake_constrained.systems.replay import TrajectoryReplay

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reconfigure import OPTIMUM  # noqa: E402  (the kinematic global optimum, 40 s)


class KnotVelocities(ControllerSystem):
    """The knots' velocities as commands, fed forward: u_n = (theta_n+1 - theta_n) / T
    [rad/s] at t_n (zero after the last knot), whatever the plant did."""

    def __init__(self, problem, period: float, theta: np.ndarray):
        super().__init__(problem, period, "knot_velocities")
        self._u = np.diff(np.asarray(theta, dtype=float), axis=0) / period

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None) -> StepResult:
        n = int(round(t / self.period))
        return StepResult(self._u[n] if n < len(self._u) else np.zeros(self.problem.arm.n))


def drake_shares(arm, theta: np.ndarray, loop, T: float) -> tuple[np.ndarray, np.ndarray]:
    """((N + 1, actuators) |gravity| / limit at each knot, (N, actuators) |request| /
    (0.995 limit) at each command) from Drake's double plant, the limits scaled by
    the loop's ``effort_limit_scale``; the request as the rows model it (v_k = u_k-1,
    vd = K_v (u_k - u_k-1) / (1 - r), from rest at k = 0)."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    rows = TorqueRows(arm, KnotTorque("servo", loop.servo_gain, loop.time_step), T)
    B = np.linalg.pinv(plant.MakeActuationMatrix())[rows.rows]
    limits = loop.effort_limit_scale * rows.limits
    r = (1 - loop.servo_gain * loop.time_step) ** (T / loop.time_step)
    forces = MultibodyForces(plant)
    gravity = np.zeros((len(theta), limits.size))
    request = np.zeros((len(theta) - 1, limits.size))
    for k, q in enumerate(theta):
        plant.SetPositions(context, arm.full_positions(q))
        u_prev = (q - theta[k - 1]) / T if k else np.zeros(arm.n)
        v = np.zeros(plant.num_velocities())
        v[arm.v_indices] = u_prev
        plant.SetVelocities(context, v)
        tau_g = plant.CalcGravityGeneralizedForces(context)
        gravity[k] = np.abs(B @ tau_g) / limits
        if k + 1 < len(theta):
            u = (theta[k + 1] - q) / T
            vd = np.zeros(plant.num_velocities())
            vd[arm.v_indices] = loop.servo_gain * (u - u_prev) / (1 - r)
            tau = plant.CalcInverseDynamics(context, vd, forces) - tau_g
            request[k] = np.abs(B @ tau) / ((1 - TORQUE_MARGIN) * limits)
    return gravity, request


def drake_check(arm, theta: np.ndarray, loop, T: float) -> dict:
    """Gravity's (knots 1..N) and the request's largest ratio to their bounds, from
    Drake's double plant (:func:`drake_shares`)."""
    gravity, request = drake_shares(arm, theta, loop, T)
    return {
        "gravity_ratio": float(gravity[1:].max()) / (1 - GRAVITY_MARGIN),
        "request_ratio": float(request.max()),
    }


def replay(scenario, arm, theta, factory) -> dict:
    s = simulate(
        scenario=scenario.with_overrides({"internal_loop.kind": "dynamic"}),
        arm=arm,
        controller_factory=lambda problem, T: factory(problem, T, theta),
    ).summary
    alpha = scenario.controller.alpha
    return {
        "J": alpha * s.W_k + (1 - alpha) * s.W_r,
        "saturation": s.saturation.fraction,
        "torque_max_over_limit": max(s.saturation.max_over_limit),
        "tube_over_delta": s.tracking_error_max_axis_m / scenario.controller.delta,
        "residual_max_m": s.constraint_violation_max,
        "speed_over_bound": s.joint_speed_max_over_bound,
    }


def servo_rows(path: Path) -> dict:
    """(case, alpha, method, reconfigure) -> J of the dynamic loop's runs."""
    if not path.is_file():
        return {}
    rows = json.loads(path.read_text())["rows"]
    return {(r["case"], r["alpha"], r["method"], r["reconfigure"]): r["J"] for r in rows}


def row(runs: Path, case: str, alpha: float, servo: dict) -> dict | None:
    folder = runs / f"{case}_a{alpha:g}"
    if not (folder / "summary.json").is_file():
        return None
    summary = json.loads((folder / "summary.json").read_text())
    with np.load(folder / "checkpoint.npz") as saved:
        theta = saved["theta"]
    settings = summary["settings"]
    scenario = load_scenario(
        case,
        {
            "controller.kind": "sqp",
            "controller.alpha": alpha,
            "duration": settings["duration"],
            "internal_loop.effort_limit_scale": settings["internal_loop"]["effort_limit_scale"],
        },
    )
    arm = load_arm(scenario.robot)
    J = summary["objective"]
    full = abs(settings["duration"] - 40.0) < 1e-9  # the references are 40 s runs
    out = {
        "case": case,
        "alpha": alpha,
        "torque": summary.get("torque"),
        "J_torque": J,
        "checkpoint_J": float(np.load(folder / "checkpoint.npz")["objective"]),
        "duration": settings["duration"],
        "J_kinematic_optimum": OPTIMUM.get((case, alpha)) if full else None,
        "start": summary["start"],
        "feasibility": summary["feasibility"],
        "torque_ratios": summary.get("torque_ratios"),
        "search_wall_time_s": summary.get("search_wall_time_s"),
        "drake_check": drake_check(arm, theta, scenario.internal_loop, scenario.period),
        "dynamic": {
            f"{m} {mode}": servo.get((case, alpha, m, mode)) if full else None
            for m in ("sqp-daqp", "qp")
            for mode in ("off", "auto")
        },
        "families": family_starts(summary),
        "replay_feedforward": replay(scenario, arm, theta, KnotVelocities),
        "replay_closed": replay(scenario, arm, theta, TrajectoryReplay),
    }
    return out


def family_starts(summary: dict) -> list[dict]:
    """Per family of the search: its ridge integral and each start's outcome (plain
    or braking: J of a whole start, the screening's estimate, how far from the
    ridge it ended [rad], or why it failed)."""
    return [
        {
            "family": f["label"],
            "ridge_objective": f["ridge_objective"],
            "objective": f["objective"],
            "starts": [
                {
                    k: s.get(k)
                    for k in ("plan", "objective", "estimate", "arrival_distance", "error")
                }
                for s in f["starts"]
            ],
        }
        for f in summary.get("families", [])
    ]


def starts_table(rows: list[dict]) -> str:
    """One line per start of each search: family, ridge integral, plan, outcome."""
    lines = [
        "| case | alpha | family | ridge integral | plan | outcome |",
        "|---|---:|---|---:|---|---|",
    ]
    for r in rows:
        for f in r.get("families", []):
            for s in f["starts"]:
                if s["objective"] is not None:
                    outcome = f"J = {s['objective']:.6g}"
                elif s["estimate"] is not None:
                    outcome = f"arrived, estimate {s['estimate']:.6g}"
                else:
                    outcome = s["error"] or "-"
                lines.append(
                    f"| {r['case']} | {r['alpha']:g} | {f['family']} | "
                    f"{f['ridge_objective']:.6g} | {s['plan']} | {outcome} |"
                )
    return "\n".join(lines) + "\n"


def text_table(rows: list[dict]) -> str:
    lines = [
        "| case | alpha | duration [s] | J torque-feasible | / kinematic optimum "
        "| sqp-daqp auto / it | qp auto / it | sqp-daqp off / it | Drake: gravity, request / bound "
        "| replay fed forward: saturation, tube / delta | replay closed: saturation, "
        "max tau / limit |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---|---|",
    ]
    for r in rows:
        J, d = r["J_torque"], r["dynamic"]

        def frac(key, J=J, d=d):
            return "-" if d.get(key) is None else f"{d[key] / J:.4f}"

        opt = r["J_kinematic_optimum"]
        c, f, k = r["drake_check"], r["replay_feedforward"], r["replay_closed"]
        lines.append(
            f"| {r['case']} | {r['alpha']:g} | {r['duration']:g} | {J:.6g} | "
            f"{'-' if opt is None else f'{J / opt:.4f}'} | {frac('sqp-daqp auto')} | "
            f"{frac('qp auto')} | {frac('sqp-daqp off')} | "
            f"{c['gravity_ratio']:.4f}, {c['request_ratio']:.4f} | "
            f"{f['saturation']:.4f}, {f['tube_over_delta']:.3f} | "
            f"{k['saturation']:.4f}, {k['torque_max_over_limit']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=Path, required=True)
    parser.add_argument("--cases", default="case1,case2")
    parser.add_argument("--alphas", default="0,0.5")
    parser.add_argument(
        "--servo", type=Path, default=Path("experiments/results/reconfigure_servo.json")
    )
    parser.add_argument(
        "--json", type=Path, default=Path("experiments/results/torque_optimum.json")
    )
    args = parser.parse_args(argv)
    servo = servo_rows(args.servo)
    rows = []
    for case in args.cases.split(","):
        for alpha in (float(a) for a in args.alphas.split(",")):
            r = row(args.runs, case, alpha, servo)
            if r is None:
                print(f"{case} alpha {alpha:g}: no run in {args.runs}", file=sys.stderr)
                continue
            rows.append(r)
            print(text_table([r]).splitlines()[-1], flush=True)
            write_json(args.json, {"rows": rows})
            args.json.with_suffix(".txt").write_text(text_table(rows) + "\n" + starts_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
