"""Per-step cost of ``controller.reconfigure: auto`` by phase, against the plain step.

    .venv/bin/python benchmarks/reconfigure_phases.py [--duration 10,40] [--alpha 0.5]
        [--controllers sqp-daqp,qp-daqp] [--scenario case1] [--loop ideal] [--rounds 2]
        [--json FILE]

For each controller, the same run with ``reconfigure: off`` and ``auto`` (case I,
the ideal loop by default), **interleaved** in one process (each advanced
:data:`CHUNK` s in turn, so both see the machine's slow and fast phases alike),
each ``compute()`` timed (thread CPU time) and, with ``auto``, each step labelled
by what the reconfiguring shell did in it (read from the Context's decision and
revisit vectors before and after ``compute()``, outside the timed window):

- ``heading``: the heading step taken (the controller's own step not computed);
- ``heading, own step``: heading, but no heading step held (the controller's own step);
- ``arrived``: after the heading, the controller's own step (and the shell's test);
- ``staying``: no heading, no revisit under way: the controller's own step;
- ``revisit``: a revisit's slice (``SpreadRevisit``) in this step, then the own step.

The shell's own cost outside ``compute()`` (the discrete update's Context reads and
writes, which the step times above do not see) is timed with ``compute`` stubbed
on a staying Context, off and auto (:func:`shell_update_us`).

Printed per phase: steps, median / p99 / mean [ms] of the step's CPU time, the
median's ratio to the plain run's median (``x off``), to the plain run's median
over the same step indices (``x same``: the same states, as both runs visit them
while the reconfiguring run stays) and the median of the per-step ratios on those
steps (``paired``); the heading steps' daqp solves per call (``HeadingStep``'s
corrections, the rollouts' included). The whole run's median and the ratio the
issue's target is about (auto's median over off's) per duration; figures are
medians over rounds. The load average is printed: quote it beside every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from step_time import CONTROLLERS  # noqa: E402

PHASES = ("heading", "heading, own step", "arrived", "staying", "revisit")


class _PhaseSpy:
    """Labels each step of a reconfiguring controller (``labels``, in step order)
    and counts the heading step's daqp solves per call (``solves``). The label is
    read from the Context's decision and revisit vectors just before and after
    ``compute()``, outside the timed window (:meth:`before`, :meth:`after`); inside
    it only a record of whether the heading step was taken (a wrapper of
    ``reconfigured_step``) and of the compiled heading's solves."""

    def __init__(self, controller):
        from drake_constrained.laws import reconfigure as law
        from drake_constrained.systems.controllers.reconfigure_plan import R_ACTIVE

        self.law, self.active_entry = law, R_ACTIVE
        self.controller = controller
        self.labels, self.solves = [], []
        self._taken = None
        step = controller.reconfigured_step
        heading = controller._heading
        solve = heading.step

        def spied(*args, **kwargs):
            result = step(*args, **kwargs)
            self._taken = result is not None
            return result

        def spied_solve(*args, **kwargs):
            try:
                return solve(*args, **kwargs)
            finally:
                self.solves.append(heading.last_solves if heading.compiled else -1)

        controller.reconfigured_step = spied
        heading.step = spied_solve

    def before(self) -> None:
        c = self.controller
        d, r = c._step_decision, c._step_revisit
        self._before = (float(d[0]), float(d[4]), bool(r[self.active_entry]))
        self._taken = None

    def after(self) -> None:
        law = self.law
        c = self.controller
        mode, due, was_active = self._before
        d, r = c._step_decision, c._step_revisit
        if mode == law.HEADING and d[0] == law.HEADING:
            label = "heading" if self._taken else "heading, own step"
        elif mode in (law.HEADING, law.ARRIVED):
            label = "arrived"
        elif was_active or r[self.active_entry] or (mode == law.STAYING and d[4] != due):
            label = "revisit"
        else:
            label = "staying"
        self.labels.append(label)


class _Run:
    """One closed-loop run of ``scenario`` (as simulation.build_diagram makes it, the
    dynamic loop's settings included), advanced by :meth:`advance_to`: each
    ``compute()``'s thread CPU time in ``cpu``, and with ``spy`` each step's label
    (:class:`_PhaseSpy`, read outside the timed window)."""

    def __init__(self, scenario, arm, spy: bool):
        from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

        from drake_constrained.simulation import build_diagram

        built = build_diagram(scenario, arm=arm)
        controller = built.wiring.controller
        self.spy = _PhaseSpy(controller) if spy else None
        self.cpu = []
        compute, clock, spying = controller.compute, time.thread_time, self.spy

        def timed_compute(*args, **kwargs):
            if spying is not None:
                spying.before()
            start = clock()
            result = compute(*args, **kwargs)
            self.cpu.append(clock() - start)
            if spying is not None:
                spying.after()
            return result

        controller.compute = timed_compute
        self.simulator = Simulator(built.diagram)
        ResetIntegratorFromFlags(self.simulator, "explicit_euler", scenario.period)
        self.simulator.Initialize()  # the search (not a compute() call)
        self.steps = scenario.steps
        self.period = scenario.period

    def advance_to(self, t: float) -> None:
        self.simulator.AdvanceTo(min(t, self.steps * self.period))

    @property
    def step_cpu_s(self) -> np.ndarray:
        return np.asarray(self.cpu[-self.steps :])


#: The interleaved runs advance by this much each before the other does [s]: the
#: off and auto runs then share the machine's slow and fast phases (on a shared
#: 2-core machine a run's median moved 0.10 -> 0.19 ms within one run).
CHUNK = 0.1


def interleaved(plain, auto, arm) -> tuple[_Run, _Run]:
    """The off and auto runs made, then advanced :data:`CHUNK` s at a time in turns."""
    off, on = _Run(plain, arm, spy=False), _Run(auto, arm, spy=True)
    t, end = 0.0, plain.steps * plain.period
    while t < end - 1e-9:
        t += CHUNK
        off.advance_to(t)
        on.advance_to(t)
    return off, on


def figures(cpu: np.ndarray) -> dict:
    ms = 1e3 * cpu
    return {
        "steps": int(ms.size),
        "median_ms": float(np.median(ms)) if ms.size else float("nan"),
        "p99_ms": float(np.percentile(ms, 99)) if ms.size else float("nan"),
        "mean_ms": float(np.mean(ms)) if ms.size else float("nan"),
        "sum_ms": float(np.sum(ms)),
    }


def one_round(base, arm, kind: str) -> dict:
    plain = base.with_overrides(CONTROLLERS[kind])
    auto = base.with_overrides(CONTROLLERS[f"{kind}-reconfigure"])
    off, on = interleaved(plain, auto, arm)
    labels = np.array(on.spy.labels)
    cpu, off_cpu = on.step_cpu_s, off.step_cpu_s
    out = {"off": figures(off_cpu), "auto": figures(cpu), "phases": {}}
    for phase in PHASES:
        out["phases"][phase] = figures(cpu[labels == phase])
        # The off run's steps at the same indices: both runs visit the same states
        # (reconfigure auto that stays is the controller's own step by step), so
        # this is the phase's cost against the plain step on the same states.
        out["phases"][phase]["off_same_steps"] = figures(off_cpu[labels == phase])
        paired = cpu[labels == phase] / off_cpu[labels == phase]
        out["phases"][phase]["median_paired_ratio"] = (
            float(np.median(paired)) if paired.size else float("nan")
        )
    solves = np.array(on.spy.solves)
    out["heading_solves_per_call"] = float(solves.mean()) if solves.size else float("nan")
    out["heading_calls"] = int(solves.size)
    return out


def shell_update_us(base, arm, kind: str, repeats: int = 10, calls: int = 2000) -> dict:
    """The shell's own cost per step outside ``compute()`` [us of thread CPU time]:
    the controller's discrete update with ``compute`` stubbed (a fixed command), on
    the Context of a run 0.5 s in (staying, no revisit due), off and auto; the
    best of ``repeats`` means over ``calls`` updates each, off and auto in turns."""
    from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

    from drake_constrained.laws.problem import StepResult, StepStatus
    from drake_constrained.simulation import build_diagram

    fixed = StepResult(np.zeros(arm.n), StepStatus.OK, 0)
    made = {}
    for mode, name in (("off", kind), ("auto", f"{kind}-reconfigure")):
        scenario = base.with_overrides({**CONTROLLERS[name], "duration": 2.0})
        built = build_diagram(scenario, arm=arm)
        controller = built.wiring.controller
        simulator = Simulator(built.diagram)
        ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
        simulator.Initialize()
        simulator.AdvanceTo(0.5)
        context = controller.GetMyContextFromRoot(simulator.get_context())
        controller.compute = lambda *args, **kwargs: fixed
        # The simulator is kept: the Context belongs to it.
        made[mode] = (
            controller._update,
            context,
            controller.AllocateDiscreteVariables(),
            simulator,
        )
    best = dict.fromkeys(made, math.inf)
    for _ in range(repeats):
        for mode, (update, context, values, _) in made.items():
            start = time.thread_time()
            for _ in range(calls):
                update(context, values)
            best[mode] = min(best[mode], (time.thread_time() - start) / calls)
    return {mode: 1e6 * value for mode, value in best.items()}


def median_over(rounds, where):
    values = [where(r) for r in rounds]
    return float(np.median(values))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", default="10,40", help="t_f [s], comma-separated")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--scenario", default="case1")
    parser.add_argument("--controllers", default="sqp-daqp,qp-daqp")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--loop", default="ideal", help="internal_loop.kind (ideal)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)

    from drake_constrained.maths.robot import load_arm
    from drake_constrained.scenario import load_scenario

    report = {"load_start": list(os.getloadavg()), "runs": {}}
    print(f"load average at start: {report['load_start']}")
    cpu_start, wall_start = time.process_time(), time.perf_counter()
    for duration in [float(d) for d in args.duration.split(",")]:
        base = load_scenario(args.scenario).with_overrides(
            {
                "duration": duration,
                "controller.alpha": args.alpha,
                "internal_loop.kind": args.loop,
            }
        )
        arm = load_arm(base.robot)
        for kind in args.controllers.split(","):
            rounds = [one_round(base, arm, kind) for _ in range(args.rounds)]
            key = f"{kind} {duration:g} s"
            report["runs"][key] = rounds
            shell = shell_update_us(base, arm, kind)
            report.setdefault("shell_update_us", {})[kind] = shell
            off = median_over(rounds, lambda r: r["off"]["median_ms"])
            auto = median_over(rounds, lambda r: r["auto"]["median_ms"])
            ratio = median_over(rounds, lambda r: r["auto"]["median_ms"] / r["off"]["median_ms"])
            mean_ratio = median_over(rounds, lambda r: r["auto"]["mean_ms"] / r["off"]["mean_ms"])
            print(
                f"\n{key}: off median {off:.4f} ms, auto median {auto:.4f} ms: "
                f"{ratio:.2f}x (mean {mean_ratio:.2f}x); heading "
                f"{rounds[0]['heading_solves_per_call']:.2f} daqp solves per call"
            )
            print(
                f"  the shell's update outside compute() (compute stubbed, staying): "
                f"off {shell['off']:.1f} us, auto {shell['auto']:.1f} us"
            )
            print(
                f"  {'phase':<19}{'steps':>7}{'median':>9}{'p99':>9}{'mean':>9}{'x off':>8}"
                f"{'x same':>8}{'paired':>8}"
            )
            for phase in PHASES:
                steps = rounds[0]["phases"][phase]["steps"]
                if steps == 0:
                    continue

                def get(name, phase=phase, rounds=rounds):
                    return median_over(rounds, lambda r: r["phases"][phase][name])

                x = median_over(
                    rounds,
                    lambda r, phase=phase: r["phases"][phase]["median_ms"] / r["off"]["median_ms"],
                )
                same = median_over(
                    rounds,
                    lambda r, phase=phase: (
                        r["phases"][phase]["median_ms"]
                        / r["phases"][phase]["off_same_steps"]["median_ms"]
                    ),
                )
                paired = get("median_paired_ratio")
                print(
                    f"  {phase:<19}{steps:7d}{get('median_ms'):9.4f}{get('p99_ms'):9.4f}"
                    f"{get('mean_ms'):9.4f}{x:8.2f}{same:8.2f}{paired:8.2f}"
                )
    report["load_end"] = list(os.getloadavg())
    report["cpu_s"] = time.process_time() - cpu_start
    report["wall_s"] = time.perf_counter() - wall_start
    print(
        f"\nload average at end: {report['load_end']}; "
        f"CPU {report['cpu_s']:.1f} s, wall {report['wall_s']:.1f} s"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
