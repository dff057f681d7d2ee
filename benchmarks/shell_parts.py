"""What a control step costs outside the law, part by part, in case I's ideal loop.

    .venv/bin/python benchmarks/shell_parts.py [--kind qp|sqp-daqp|kinematic] [--instant]

Builds the closed loop as :func:`~drake_constrained.simulation.build_diagram` does
(no watch: what a screened run steps) and runs it with a copy of the shell's
``ControllerSystem._update`` (systems/controllers/base.py at this commit: keep the
two in step) that reads ``time.perf_counter`` between its parts; prints each part's
**median** over the run's steps [us] (a median: the other sessions' preemptions
fall in the tails), and "between", from the end of one update to the start of the
next (Drake's loop: the integrator, the four loggers' publishes, the path's
Python call for the p_d logger, the event dispatch). ``--instant`` replaces the
law by a constant result (the floor of everything else).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from drake_constrained.laws.problem import StepStatus
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram, simulate
from drake_constrained.studies.execution import worker_arm
from drake_constrained.systems.controllers import base

KINDS = {
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
    "qp": {"controller.kind": "qp"},
    "kinematic": {"controller.kind": "kinematic", "controller.K_k": 5.0, "controller.K_r": 0.5},
}
PARTS = "between gains previous theta p_d p_d_dot+p_d_next compute finite set".split()
_rows: list = []
_last = [None]


def _timed_update(self, context, discrete_state):
    # base.ControllerSystem._update without the servo's and the law's states (the
    # ideal loop's kinds have neither), with clock reads between its parts.
    clock = time.perf_counter
    c0 = clock()
    if self._gain_inputs:
        self._read_gains(context)
    c1 = clock()
    previous = self.theta_dot_d_output.Eval(context)
    c2 = clock()
    theta = self.theta_input.Eval(context)
    c3 = clock()
    p_d = self.p_d_input.Eval(context)
    c4 = clock()
    p_d_dot, p_d_next = self.p_d_dot_input.Eval(context), self.p_d_next_input.Eval(context)
    c5 = clock()
    result = self.compute(context.get_time(), theta, p_d, p_d_dot, p_d_next, previous)
    c6 = clock()
    self._add_time(c6 - c5)
    command = result.theta_dot
    finite = isinstance(command, np.ndarray) and math.isfinite(sum(command.tolist()))
    if not finite and not np.isfinite(command).all():
        command = np.zeros_like(command)
        result = result._replace(status=StepStatus.FALLBACK)
    c7 = clock()
    discrete_state.set_value(self._command, command)
    discrete_state.set_value(
        self._status, np.array((float(result.status), float(result.solver_code)))
    )
    c8 = clock()
    between = c0 - _last[0] if _last[0] is not None else math.nan
    _rows.append((between, c1 - c0, c2 - c1, c3 - c2, c4 - c3, c5 - c4, c6 - c5, c7 - c6, c8 - c7))
    _last[0] = clock()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=list(KINDS), default="qp")
    parser.add_argument("--instant", action="store_true", help="a constant law")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--duration", type=float, default=40.0)
    args = parser.parse_args(argv)
    scenario = load_scenario("case1", {**KINDS[args.kind], "duration": args.duration})
    arm = worker_arm(scenario.robot)
    simulate(scenario=scenario.with_overrides({"duration": 0.2}), arm=arm)  # kernels loaded
    base.ControllerSystem._update = _timed_update
    for _ in range(args.rounds):
        _rows.clear()
        _last[0] = None
        built = build_diagram(scenario, arm=arm)
        controller = built.wiring.controller
        if args.instant:
            fixed = controller.compute(
                0.0, np.asarray(scenario.q0, float), *(np.zeros(3),) * 3, np.zeros(arm.n)
            )
            controller.compute = lambda *a, fixed=fixed, **k: fixed
        simulator = Simulator(built.diagram)
        ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
        simulator.Initialize()
        start = time.thread_time()
        simulator.AdvanceTo(scenario.steps * scenario.period)
        cpu = 1e6 * (time.thread_time() - start) / scenario.steps
        medians = 1e6 * np.nanmedian(np.array(_rows), axis=0)
        print(
            f"{args.kind}{' (instant)' if args.instant else ''}: thread CPU {cpu:.1f} us a step;"
            f" medians [us]: "
            + ", ".join(f"{name} {value:.1f}" for name, value in zip(PARTS, medians, strict=True))
            + f"; sum {medians.sum():.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
