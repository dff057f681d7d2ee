"""Per-step cost of ``controller.reconfigure: auto`` by phase, against the plain step.

    .venv/bin/python benchmarks/reconfigure_phases.py [--duration 10,40] [--alpha 0.5]
        [--controllers sqp-daqp,qp-daqp] [--scenario case1] [--loop ideal] [--rounds 2]
        [--json FILE]

For each controller, the same run with ``reconfigure: off`` and ``auto`` (case I,
the ideal loop by default), each ``compute()`` timed (thread CPU time) and, with ``auto``,
each step classified by what the reconfiguring shell did in it
(``Reconfiguring.reconfigured_step``, wrapped):

- ``heading``: the heading step taken (the controller's own step not computed);
- ``heading, own step``: heading, but no heading step held (the controller's own step);
- ``arrived``: after the heading, the controller's own step (and the shell's test);
- ``staying``: no heading, no revisit under way: the controller's own step;
- ``revisit``: a revisit's slice (``SpreadRevisit``) in this step, then the own step.

Printed per phase: steps, median / p99 / mean [ms] of the step's CPU time and the
median's ratio to the plain run's median (same round, ``x off``) and to the plain
run's median over the same step indices (``x same``: the same states, as both runs
visit them while the reconfiguring run stays); the heading steps' daqp
solves per step (``HeadingStep``'s corrections). The whole run's median and the
ratio the issue's target is about (auto's median over off's) per duration. Rounds
alternate off / auto; figures are medians over rounds. The load average is printed:
quote it beside every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from step_time import CONTROLLERS, run_closed_loop  # noqa: E402

PHASES = ("heading", "heading, own step", "arrived", "staying", "revisit")


class _PhaseSpy:
    """Wraps a controller's ``reconfigured_step`` and ``HeadingStep.step`` to label
    each step and count the heading's daqp solves; ``labels`` in call order."""

    def __init__(self, controller):
        from drake_constrained.laws import reconfigure as law
        from drake_constrained.systems.controllers.reconfigure_plan import R_ACTIVE

        self.labels, self.solves = [], []
        step = controller.reconfigured_step
        heading = controller._heading
        solve = heading.step
        import daqp

        counter = {"n": 0}
        original = daqp.solve

        def counted(*args, **kwargs):
            counter["n"] += 1
            return original(*args, **kwargs)

        def spied_solve(*args, **kwargs):
            counter["n"] = 0
            daqp.solve = counted
            try:
                return solve(*args, **kwargs)
            finally:
                daqp.solve = original
                # The compiled step calls daqp's C interface: it reports its solves.
                compiled = kwargs.get("torque", args[6] if len(args) > 6 else None) is None
                compiled = compiled and heading.compiled
                self.solves.append(heading.last_solves if compiled else counter["n"])

        def spied(*args, **kwargs):
            d = controller._step_decision
            mode = None if d is None else d[0]
            due = None if d is None else d[4]  # the next revisit's time
            revisit = controller._step_revisit
            was_active = revisit is not None and revisit[R_ACTIVE]
            result = step(*args, **kwargs)
            now_active = revisit is not None and controller._step_revisit[R_ACTIVE]
            if mode == law.HEADING and controller._step_decision[0] == law.HEADING:
                label = "heading" if result is not None else "heading, own step"
            elif mode == law.HEADING or mode == law.ARRIVED:
                label = "arrived"
            elif was_active or now_active or (mode == law.STAYING and d[4] != due):
                label = "revisit"
            else:
                label = "staying"
            self.labels.append(label)
            return result

        controller.reconfigured_step = spied
        heading.step = spied_solve


def timed_run(scenario, arm, spy: bool):
    """run_closed_loop, with the controller spied on (:class:`_PhaseSpy`) when
    ``spy``: the scenario's own controller as simulation.build_diagram makes it
    (its dynamic-loop settings included), wrapped once made."""
    from drake_constrained import simulation

    if not spy:
        return run_closed_loop(scenario, arm)
    holder, make = {}, simulation.make_controller

    def spied(*args, **kwargs):
        controller = make(*args, **kwargs)
        holder["spy"] = _PhaseSpy(controller)
        return controller

    simulation.make_controller = spied
    try:
        run = run_closed_loop(scenario, arm)
    finally:
        simulation.make_controller = make
    run["spy"] = holder["spy"]
    return run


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
    off = timed_run(plain, arm, spy=False)
    on = timed_run(auto, arm, spy=True)
    labels = np.array(on["spy"].labels)
    cpu = on["step_cpu_s"]
    out = {"off": figures(off["step_cpu_s"]), "auto": figures(cpu), "phases": {}}
    off_cpu = off["step_cpu_s"]
    for phase in PHASES:
        out["phases"][phase] = figures(cpu[labels == phase])
        # The off run's steps at the same indices: both runs visit the same states
        # (reconfigure auto that stays is the controller's own step by step), so
        # this is the phase's cost against the plain step on the same states.
        out["phases"][phase]["off_same_steps"] = figures(off_cpu[labels == phase])
    solves = np.array(on["spy"].solves)
    out["heading_solves_per_call"] = float(solves.mean()) if solves.size else float("nan")
    out["heading_calls"] = int(solves.size)
    return out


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
                f"  {'phase':<19}{'steps':>7}{'median':>9}{'p99':>9}{'mean':>9}{'x off':>8}"
                f"{'x same':>8}"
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
                print(
                    f"  {phase:<19}{steps:7d}{get('median_ms'):9.4f}{get('p99_ms'):9.4f}"
                    f"{get('mean_ms'):9.4f}{x:8.2f}{same:8.2f}"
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
