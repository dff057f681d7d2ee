"""The per-step time's tail without the machine's noise: best of a few repeats per state.

    .venv/bin/python benchmarks/step_tail.py [--duration 40] [--repeats 5] [--json FILE]

On a shared machine a closed loop's p99 is the other processes' (preemption by wall
time; cache and core sharing by CPU time), the bare call's included. Here every
state of a closed-loop run (case I, alpha = 0.5) is solved again ``--repeats``
times from the same inputs (the run's previous command and, for sqp-daqp, the
BFGS matrix the run carried, replayed step by step) and the best thread CPU time
is kept per state: what the code costs at that state. Rows: sqp-daqp (compiled
loop, and its Python loop ``fast_path=False``), the QP on daqp (compiled step,
and ``compiled=False``), and the bare ``DoDifferentialInverseKinematics`` call on
the states of a diffik run, timed the same way; median, p99 and max of the
per-state best [ms], and the median and p99 over the bare call's median.
The replayed commands are checked against the run's, bit for bit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def best_times(call, states, repeats: int, before=None) -> np.ndarray:
    """Best thread CPU time [s] of ``call(state)`` per state; ``before(state)``
    restores what a repeat may have changed (untimed)."""
    out = np.empty(len(states))
    for i, state in enumerate(states):
        best = np.inf
        for _ in range(repeats):
            if before is not None:
                before(state)
            start = time.thread_time()
            call(state)
            best = min(best, time.thread_time() - start)
        out[i] = best
    return out


def controller_rows(scenario, arm, repeats: int) -> dict:
    from drake_constrained.simulation import make_path, simulate
    from drake_constrained.systems.controllers import ControlProblem
    from drake_constrained.systems.controllers.qp import QpController
    from drake_constrained.systems.controllers.sqp import SqpController

    rows = {}
    for kind, cls, variants in (
        ("sqp-daqp", SqpController, {"": {}, "-python": {"fast_path": False}}),
        ("qp-daqp", QpController, {"": {}, "-python": {"compiled": False}}),
    ):
        overrides = (
            {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}
            if cls is SqpController
            else {"controller.kind": "qp", "controller.qp_solver": "daqp"}
        )
        s = scenario.with_overrides(overrides)
        run = simulate(scenario=s, arm=arm)
        problem = ControlProblem.create(arm, s.constraint, s.q0)
        path, T = make_path(s, problem), s.period
        states = []
        for i in range(s.steps):
            t = float(run.t[i])
            p_d, p_d_dot = path.evaluate(t)
            previous = run.theta_dot_d[i - 1] if i else np.zeros(arm.n)
            states.append((i, t, run.theta[i], p_d, p_d_dot, path.evaluate(t + T)[0], previous))
        for suffix, keywords in variants.items():
            controller = cls.from_settings(problem, T, s.controller, **keywords)
            carried = np.zeros((arm.n, arm.n))  # the Context's BFGS matrix (SQP)
            incoming = carried.copy()  # B at the step's start (zeros at step 0)
            same = [True]
            is_sqp = isinstance(controller, SqpController)
            law_state = [None]  # the SQP's BFGS matrix, passed as its law's state

            def before(
                state,
                controller=controller,
                carried=carried,
                incoming=incoming,
                is_sqp=is_sqp,
                law_state=law_state,
            ):
                if is_sqp:  # each repeat from the step's incoming B
                    carried[:] = incoming
                    law_state[0] = carried.reshape(-1)

            def call(state, controller=controller, run=run, same=same, law_state=law_state):
                i, t, theta, p_d, p_d_dot, p_next, previous = state
                keywords = {} if law_state[0] is None else {"state": law_state[0]}
                result = controller.compute(t, theta, p_d, p_d_dot, p_next, previous, **keywords)
                same[0] = same[0] and (result.theta_dot.tobytes() == run.theta_dot_d[i].tobytes())

            times = np.empty(len(states))
            for j, state in enumerate(states):
                times[j] = best_times(call, [state], repeats, before)[0]
                incoming[:] = carried  # the step's outgoing B is the next one's
            rows[kind + suffix] = {"seconds": times, "same_commands": bool(same[0])}
    return rows


def bare_row(scenario, arm, repeats: int) -> np.ndarray:
    from pydrake.multibody.inverse_kinematics import DoDifferentialInverseKinematics

    from drake_constrained.simulation import make_path, simulate
    from drake_constrained.systems.controllers import ControlProblem
    from drake_constrained.systems.controllers.diffik import DiffIkController

    s = scenario.with_overrides({"controller.kind": "diffik"})
    run = simulate(scenario=s, arm=arm)
    problem = ControlProblem.create(arm, s.constraint, s.q0)
    controller = DiffIkController.from_settings(problem, s.period, s.controller)
    path = make_path(s, problem)
    plant, context = arm.plant, arm.plant.CreateDefaultContext()
    frame_E, params = arm.end_effector_frame, controller._params
    states = []
    for q, t in zip(run.theta[:-1], run.t[:-1], strict=True):
        p_d, p_d_dot = path.evaluate(float(t))
        V_WE = np.zeros(6)
        V_WE[3:] = controller.K_p * (p_d - problem.kinematics.at(q).p_WE) + p_d_dot
        states.append((arm.full_positions(q), V_WE))

    def before(state):
        plant.SetPositions(context, state[0])

    def call(state):
        DoDifferentialInverseKinematics(plant, context, state[1], frame_E, params)

    return best_times(call, states, repeats, before)


def main(argv=None) -> int:
    from drake_constrained.maths.robot import load_arm
    from drake_constrained.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0, help="t_f [s] (40)")
    parser.add_argument("--repeats", type=int, default=5, help="solves per state (5)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the figures")
    args = parser.parse_args(argv)
    if args.duration <= 0 or args.repeats < 1:
        print(
            f"error: --duration {args.duration} / --repeats {args.repeats}: need a "
            "positive duration and at least 1 repeat",
            file=sys.stderr,
        )
        return 2
    scenario = load_scenario("case1").with_overrides({"duration": args.duration})
    arm = load_arm(scenario.robot)
    rows = controller_rows(scenario, arm, args.repeats)
    bare = bare_row(scenario, arm, args.repeats)
    bare_median = float(np.median(bare))
    report = {"duration_s": args.duration, "repeats": args.repeats, "rows": {}}
    print(
        f"case I, {args.duration:g} s, best of {args.repeats} per state, thread CPU "
        f"time; bare call's median {1e3 * bare_median:.4f} ms"
    )
    print(f"{'row':<18}{'median':>9}{'p99':>9}{'max':>9}{'x bare':>8}{'p99 x':>8}  same commands")
    for name, row in {**rows, "bare call": {"seconds": bare, "same_commands": None}}.items():
        seconds = row["seconds"]
        figures = {
            "median_ms": 1e3 * float(np.median(seconds)),
            "p99_ms": 1e3 * float(np.percentile(seconds, 99)),
            "max_ms": 1e3 * float(np.max(seconds)),
            "ratio_median": float(np.median(seconds)) / bare_median,
            "ratio_p99": float(np.percentile(seconds, 99)) / bare_median,
            "same_commands": row["same_commands"],
        }
        report["rows"][name] = figures
        same = "" if row["same_commands"] is None else str(row["same_commands"])
        print(
            f"{name:<18}{figures['median_ms']:9.4f}{figures['p99_ms']:9.4f}"
            f"{figures['max_ms']:9.4f}{figures['ratio_median']:8.2f}"
            f"{figures['ratio_p99']:8.2f}  {same}"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
