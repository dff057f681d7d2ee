"""How far a run forced towards a family behind the servo gets from its ridge.

    nice .venv/bin/python experiments/reconfigure_forced_track.py [--case case2] \
        [--alpha 0.5] [--family family-3] [--duration 40]

Runs the SQP (``sqp-daqp``) behind Drake's servo with ``reconfigure: off`` and
with the decision forced towards ``--family`` (``Reconfiguring.reconfigure_forced``,
the search's families with gravity in the slices), and prints, every 4th grid knot
of the family's ridge, the largest joint distance [rad] of each run's theta to the
ridge (the family's active joints) and g there against the ridge's g: whether the
heading arrives and the arm is held on the ridge.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from drake_constrained.horizon.families import find_families
from drake_constrained.horizon.task import index_values
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram, simulate
from drake_constrained.systems.controllers.reconfigure import Reconfiguring
from drake_constrained.systems.controllers.reconfigure_plan import horizon_task

sys.path.insert(0, str(Path(__file__).parent))
from reconfigure_behind_servo import overrides  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", default="case2")
    parser.add_argument("--alpha", type=float, default=0.5)
    parser.add_argument("--family", default="family-3")
    parser.add_argument("--duration", type=float, default=40.0)
    args = parser.parse_args(argv)
    runs = {}
    for label in ("off", args.family):
        Reconfiguring.reconfigure_forced = None if label == "off" else label
        mode = "off" if label == "off" else "auto"
        try:
            scenario = load_scenario(args.case, overrides(args.alpha, args.duration, mode))
            runs[label] = np.asarray(simulate(scenario=scenario).theta)
        finally:
            Reconfiguring.reconfigure_forced = None
    scenario = load_scenario(args.case, overrides(args.alpha, args.duration, "auto"))
    c = build_diagram(scenario).wiring.controller
    steps = int(round(c.task_duration / c.period))
    task = horizon_task(c.reconfigure_problem, c.path_preview, 0.0, c.problem.q0, steps)
    reference = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    times = [1.0, 0.5 * task.N * task.period]
    found = find_families(task, reference, times=times, cheap=True, load=c._search_load())
    family = next(f for f in found if f.label == args.family)
    active = family.active if family.active is not None else np.ones(task.q0.size, bool)
    a_k, a_r = task.weights
    for label, theta in runs.items():
        N = min(theta.shape[0], task.N + 1)
        wk, wr = index_values(task, theta[:N])
        g = a_k * wk + a_r * wr
        for j in range(0, len(family.knots), 4):
            k, q = int(family.knots[j]), family.ridge[j]
            if k < N and np.all(np.isfinite(q)):
                d = float(np.abs(theta[k] - q)[active].max())
                print(
                    f"{label} t {k * task.period:5.1f} s: distance to the ridge {d:.3f} rad, "
                    f"g {g[k]:.4f} (ridge {family.values[j]:.4f})"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
