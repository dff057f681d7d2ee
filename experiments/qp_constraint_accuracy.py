"""The QP's constraint violation on every scenario in sims/, both constraint levels.

    python experiments/qp_constraint_accuracy.py [--durations 4,40] [--levels position,velocity]

For each scenario file in ``sims/`` (its own constraint kind: plane, point, rcm),
each duration and each ``controller.qp_constraint`` level, one QP run (alpha 0.5,
the scenario's other settings) and one line: max |f| [m], tracking error max per
axis [m], W_k, W_r, the median and p95 step time [ms], and the steps that fell
back. ``position`` is f(theta~) = 0 to second order (the default); ``velocity`` the
earlier A theta_dot = -k_c f (docs/qp_and_diffik.md).
"""

from __future__ import annotations

import argparse

from drake_constrained.maths.robot import data_dir
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", default="4,40", help="seconds, comma-separated")
    parser.add_argument("--levels", default="position,velocity")
    args = parser.parse_args()
    names = sorted(p.stem for p in data_dir("sims").glob("*.yaml"))
    print(
        f"{'scenario':20s} {'kind':6s} {'t_f':>4s} {'level':9s} {'max |f| [m]':>11s} "
        f"{'err axis [m]':>12s} {'W_k':>10s} {'W_r':>8s} {'med [ms]':>8s} "
        f"{'p95 [ms]':>8s} fallback"
    )
    for name in names:
        for duration in (float(d) for d in args.durations.split(",")):
            for level in args.levels.split(","):
                scenario = load_scenario(
                    name,
                    {
                        "duration": duration,
                        "controller.kind": "qp",
                        "controller.qp_constraint": level,
                    },
                )
                s = simulate(scenario=scenario).summary
                print(
                    f"{name:20s} {scenario.constraint.kind.value:6s} {duration:4g} "
                    f"{level:9s} {s.constraint_violation_max:11.2e} "
                    f"{s.tracking_error_max_axis_m:12.4e} {s.W_k:10.4e} "
                    f"{s.W_r:8.4f} {s.solve_time_ms_median:8.3f} "
                    f"{s.solve_time_ms_p95:8.3f} {s.solver_failures}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
