"""The kinematic global optimum carried into the torque rows, one level at a time.

    nice .venv/bin/drake-constrained optimal --scenario CASE --alpha A --workers 2 \
        --no-plots --out RUNS/kin_CASE_aA
    nice .venv/bin/python experiments/torque_continuation.py --scenario CASE --alpha A \
        --start RUNS/kin_CASE_aA/checkpoint.npz \
        --levels request@1.5,request@1.2,request@1,0@1,0.05@1 \
        --out experiments/results/torque_continuation_CASE_aA

The global search under ``--torque servo`` builds its starts greedily, step by step,
and none of them reaches the families the kinematic optimum uses
(docs/reconfigure.md, "With the braking start"). This asks the other way round:
start from the kinematic optimum itself and deform it into the torque rows by
continuation, so that the journey is planned over the whole task at once. A level
``M@S`` is the torque program (horizon/torque.py) with gravity's margin M
(``request``: no gravity rows, only the servo's request within 0.995 of each limit,
what the plant itself needs) and the effort limits scaled by S. Each level is
:func:`~drake_constrained.horizon.optimiser.optimise` (overlapping IPOPT windows,
the polish's) from the previous level's trajectory, feasible or not, the first from
``--start``.

Per level: whether a feasible trajectory was found, its J and J over the kinematic
optimum's (``--start``'s), the worst of every row on the full grid, gravity and the
request as ratios of the unscaled limits from Drake's double plant
(experiments/torque_optimum.py's ``drake_shares``, independent of horizon/torque.py),
and the largest joint distance to the kinematic optimum at a few times (does it
keep the family?). Each level's trajectory goes to ``OUT/level_K.npz`` and the
table to ``OUT.json`` / ``OUT.txt`` as soon as the level ends.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from drake_constrained.horizon.optimiser import optimise
from drake_constrained.horizon.program import WindowProgram, window_bounds
from drake_constrained.horizon.task import (
    SPEED_TOLERANCE,
    TORQUE_TOLERANCE,
    HorizonTask,
    check_feasibility,
    objective,
    restrict,
)
from drake_constrained.horizon.torque import KnotTorque, knot_rows
from drake_constrained.laws.problem import ControlProblem
from drake_constrained.laws.servo_torque import TORQUE_MARGIN
from drake_constrained.maths.robot import load_arm
from drake_constrained.results import write_json, write_npz
from drake_constrained.scenario import load_scenario
from drake_constrained.solvers import solver_code
from drake_constrained.studies.search_polish import polish

sys.path.insert(0, str(Path(__file__).resolve().parent))
from torque_optimum import (  # noqa: E402  (Drake's double plant, not horizon/torque.py)
    KnotVelocities,
    drake_shares,
    replay,
)

#: Times [s] at which the distance to the kinematic optimum is reported.
DISTANCE_TIMES = (2.0, 5.0, 10.0, 20.0, 40.0)


@dataclasses.dataclass(frozen=True)
class Level:
    """Gravity's margin (None: no gravity rows) and the effort limits' scale."""

    gravity_margin: float | None
    scale: float

    @classmethod
    def parse(cls, text: str) -> Level:
        margin, _, scale = text.partition("@")
        try:
            level = cls(None if margin == "request" else float(margin), float(scale or 1.0))
        except ValueError:
            raise SystemExit(
                f"--levels: {text!r} is not MARGIN@SCALE (MARGIN a number or request)"
            ) from None
        if not level.scale > 0:
            raise SystemExit(f"--levels: {text!r}: the scale must be > 0")
        return level

    @property
    def label(self) -> str:
        margin = "request" if self.gravity_margin is None else f"{self.gravity_margin:g}"
        return f"{margin}@{self.scale:g}"


def level_task(base: HorizonTask, loop, level: Level) -> HorizonTask:
    model = KnotTorque(
        "servo",
        float(loop.servo_gain),
        float(loop.time_step),
        level.scale,
        gravity_margin=level.gravity_margin,
    )
    return dataclasses.replace(base, torque=model)


def violated(task: HorizonTask, theta: np.ndarray) -> np.ndarray:
    """(N + 1,) bool: the knots where a row of the program is broken (tube, plane,
    limits or gravity at the knot; the speed of a step, or the request of a
    command, that starts or ends there), by check_feasibility's tolerances."""
    rows = knot_rows(task.problem.arm, task.torque, task.period)
    bad = np.zeros(len(theta), bool)
    for n in range(1, len(theta)):
        bad[n] = not check_feasibility(restrict(task, n, n), theta[n : n + 1]).ok
    steps = np.abs(np.diff(theta, axis=0)) / (task.period * task.speed)
    fast = np.flatnonzero(steps.max(axis=1) > 1 + SPEED_TOLERANCE)
    bad[fast] = bad[fast + 1] = True
    for k in range(len(theta) - 1):
        before = theta[k - 1] if k else None
        if np.abs(rows.request(before, theta[k], theta[k + 1])[0]).max() > 1 + TORQUE_TOLERANCE:
            bad[max(k - 1, 0) : k + 2] = True
    return bad


def repair(
    task: HorizonTask,
    theta: np.ndarray,
    window: int,
    time_limit: float,
    progress,
    polished: bool = True,
):
    """Windows only where the rows are broken (and one window's reach around), each
    solve taken, until the whole grid is feasible; then :func:`polish` over the same
    windows. The rest of the trajectory is held: it is the kinematic optimum's
    where the rows hold, which no torque row can improve on."""
    started = time.perf_counter()
    theta = np.array(theta, dtype=float)
    N = task.N
    windows = window_bounds(N, window, window // 4)
    touched = np.zeros(N + 1, bool)
    for sweep in range(1, 50):
        bad = violated(task, theta)
        if not bad.any():
            break
        todo = [(a, b) for a, b in windows if bad[max(0, a - 2) : b + 3].any()]
        for first, last in todo:
            left = time_limit - (time.perf_counter() - started)
            if left <= 0:
                return theta, "time_limit"
            x, result = WindowProgram(task, theta, first, last).solve("ipopt", time_limit=left)
            touched[first : last + 1] = True
            if np.all(np.isfinite(x)):
                theta[first : last + 1] = x
            progress(
                {
                    "sweep": sweep,
                    "window": [first, last],
                    "solver_code": solver_code(result),
                    "feasible": None,
                    "objective": None,
                }
            )
    if not check_feasibility(task, theta).ok:
        return theta, "failed"
    left = time_limit - (time.perf_counter() - started)
    if polished and left > 0 and touched.any():
        theta = polish(
            task, theta, window=window, only=touched, time_limit=left, progress=progress
        ).theta
    return theta, "repaired"


def physical_ratios(arm, theta, loop, period: float, scale: float) -> dict:
    """Gravity's (knots 1..N) and the request's largest share of the *unscaled*
    limits, from Drake's double plant (``drake_shares``)."""
    scaled = dataclasses.replace(loop, effort_limit_scale=scale)
    gravity, request = drake_shares(arm, theta, scaled, period)
    return {
        "gravity_of_limit": float(gravity[1:].max()) * scale,
        "request_of_limit": float(request.max()) * (1 - TORQUE_MARGIN) * scale,
    }


def distances(theta: np.ndarray, reference: np.ndarray, period: float) -> dict:
    """The largest joint distance [rad] to ``reference`` at :data:`DISTANCE_TIMES`."""
    out = {}
    for t in DISTANCE_TIMES:
        n = int(round(t / period))
        if n < len(theta):
            out[f"{t:g}"] = float(np.abs(theta[n] - reference[n]).max())
    return out


def load_theta(path: Path, knots: int, n: int) -> np.ndarray:
    theta = np.load(path)["theta"]
    if theta.shape != (knots, n):
        raise SystemExit(f"{path}: theta of shape {theta.shape}, the task needs ({knots}, {n})")
    return theta


def table(rows: list[dict]) -> str:
    lines = [
        "| level | feasible | J | / kinematic | tube | speed | gravity / limit | request / limit "
        "| distance at 2, 5, 10, 20, 40 s [rad] | wall [s] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for r in rows:
        d = ", ".join(f"{v:.3g}" for v in r["distance_to_kinematic"].values())
        lines.append(
            f"| {r['level']} | {r['feasible']} | {r['objective']:.6f} | {r['of_kinematic']:.4f} "
            f"| {r['tube']:.6f} | {r['speed']:.6f} | {r['gravity_of_limit']:.4f} "
            f"| {r['request_of_limit']:.4f} | {d} | {r['wall_time_s']:.0f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="case1")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--duration", type=float, help="[s] (default: the scenario's)")
    parser.add_argument("--start", type=Path, required=True, help="a checkpoint.npz (theta)")
    parser.add_argument(
        "--reference",
        type=Path,
        help="the kinematic optimum's checkpoint.npz J and distances are read against "
        "(default --start)",
    )
    parser.add_argument("--levels", required=True, help="MARGIN@SCALE,... (MARGIN or request)")
    parser.add_argument("--window", type=int, default=300, help="knots per IPOPT window")
    parser.add_argument("--time-limit", type=float, default=900.0, help="per level [s]")
    parser.add_argument(
        "--repair",
        action="store_true",
        help="solve only the windows where a row is broken, then polish them "
        "(default: optimise's sweeps over the whole task)",
    )
    parser.add_argument(
        "--no-polish", action="store_true", help="--repair: stop once every row holds"
    )
    parser.add_argument(
        "--replay",
        action="store_true",
        help="each feasible level at scale 1: its knots' velocities fed forward behind "
        "Drake's servo (internal_loop.kind=dynamic), J, saturation, tube, speeds",
    )
    parser.add_argument("--out", type=Path, required=True, help="OUT.json, OUT.txt, OUT/")
    args = parser.parse_args(argv)
    levels = [Level.parse(text) for text in args.levels.split(",") if text]

    overrides = {"controller.kind": "sqp", "controller.alpha": args.alpha}
    if args.duration is not None:
        overrides["duration"] = args.duration
    scenario = load_scenario(args.scenario, overrides)
    arm = load_arm(scenario.robot)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    base = HorizonTask.from_scenario(scenario, problem)
    reference = load_theta(args.reference or args.start, base.N + 1, arm.n)
    start = load_theta(args.start, base.N + 1, arm.n)
    kinematic = objective(base, reference)
    loop = scenario.internal_loop
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"kinematic J = {kinematic:.7f} ({args.reference or args.start})", flush=True)

    rows, theta = [], start
    for k, level in enumerate(levels):
        task = level_task(base, loop, level)
        started = time.perf_counter()

        def progress(info, label=level.label, started=started):
            if "sweep" in info:
                print(
                    f"  {label}: sweep {info['sweep']} window {info['window']} "
                    f"code {info.get('solver_code')} feasible {info.get('feasible')} "
                    f"J {info['objective']} ({time.perf_counter() - started:.0f} s)",
                    flush=True,
                )

        if args.repair:
            theta, status = repair(
                task, theta, args.window, args.time_limit, progress, not args.no_polish
            )
            sweeps = windows = None
            feasible = status == "repaired"
        else:
            solution = optimise(
                task, theta, window=args.window, time_limit=args.time_limit, progress=progress
            )
            theta, status = solution.theta, solution.status
            sweeps, windows = solution.sweeps, solution.windows
            feasible = status != "failed"
        check = check_feasibility(task, theta)
        row = {
            "level": level.label,
            "gravity_margin": level.gravity_margin,
            "scale": level.scale,
            "feasible": feasible,
            "status": status,
            "objective": objective(task, theta),
            "of_kinematic": objective(task, theta) / kinematic,
            "tube": check.tube,
            "residual_m": check.residual,
            "speed": check.speed,
            "limits_rad": check.limits,
            "gravity_rows": check.gravity,
            "request_rows": check.request,
            **physical_ratios(arm, theta, loop, task.period, level.scale),
            "distance_to_kinematic": distances(theta, reference, task.period),
            "sweeps": sweeps,
            "windows": windows,
            "wall_time_s": time.perf_counter() - started,
        }
        if args.replay and feasible and level.scale == 1.0:
            row["replay_feedforward"] = replay(scenario, arm, theta, KnotVelocities)
        rows.append(row)
        write_npz(args.out / f"level_{k}.npz", {"theta": theta, "level": level.label})
        summary = {
            "scenario": args.scenario,
            "alpha": args.alpha,
            "start": str(args.start),
            "kinematic_objective": kinematic,
            "levels": rows,
        }
        write_json(args.out.with_suffix(".json"), summary)
        args.out.with_suffix(".txt").write_text(table(rows) + "\n")
        print(json.dumps(row), flush=True)
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
