"""The insertion-point error of ``sims/panda_surgery.yaml`` over a run, per controller.

    python experiments/surgery_insertion_point.py --out docs/figures --controllers kinematic,sqp

For each controller: simulates the scenario and plots against time
    - the tracking error |p_d - p_e| of the instrument tip [mm];
    - the constraint residual f (m = 2): C's offsets from the fixed line across the
      shaft [um], what the controllers hold;
    - the remote-centre-of-motion error: the distance from the insertion point
      P = p_C(q0) to the shaft's line (through C along F_7's z) [um], what a trocar
      needs; and the slide s of C along the line (the insertion depth change) [mm].
The point kind holds a material point of the shaft on a line, not the shaft through a
point: the two differ by about s x tilt (a few tenths of a millimetre on the scenario's
path; docs/own_robot.md). Prints summary figures per controller; writes one PNG.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from drake_constrained.laws.problem import ControlProblem
from drake_constrained.scenario import check_scenario, load_scenario
from drake_constrained.simulation import simulate


def insertion_point_errors(
    problem: ControlProblem, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(distance from P to the shaft line [m], slide of C along the q0 axis [m]) per row."""
    cfg0 = problem.kinematics.at(problem.q0)
    P, axis0 = cfg0.p_WC.copy(), cfg0.R_WC[:, 2].copy()
    distance, slide = np.empty(len(theta)), np.empty(len(theta))
    for i, q in enumerate(theta):
        cfg = problem.kinematics.at(q)
        a = cfg.R_WC[:, 2]  # the shaft's axis in W
        r = P - cfg.p_WC
        distance[i] = np.linalg.norm(r - (a @ r) * a)
        slide[i] = axis0 @ (cfg.p_WC - P)
    return distance, slide


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="panda_surgery")
    parser.add_argument("--controllers", default="kinematic,sqp")
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(7.5, 9), sharex=True)
    for kind in args.controllers.split(","):
        overrides = {"controller.kind": kind}
        if args.duration is not None:
            overrides["duration"] = args.duration
        scenario = load_scenario(args.scenario, overrides)
        arm = check_scenario(scenario)
        result = simulate(scenario=scenario, arm=arm)
        problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
        distance, slide = insertion_point_errors(problem, result.theta)
        tracking = np.linalg.norm(result.p_d - result.p_e, axis=1)
        s = result.summary
        print(
            f"{kind:10s} tracking max {1e3 * s.tracking_error_max_m:.4f} mm, "
            f"|f| max {1e6 * s.constraint_violation_max:.3f} um, "
            f"RCM distance max {1e6 * distance.max():.3f} um, "
            f"slide {1e3 * slide.min():+.2f}..{1e3 * slide.max():+.2f} mm, "
            f"W_r {s.W_r:.4f} m^3 s, failed steps {s.solver_failures}"
        )
        t = result.t
        axes[0].plot(t, 1e3 * tracking, label=kind)
        for j in range(result.f.shape[1]):
            axes[1].plot(t, 1e6 * result.f[:, j], label=f"{kind}: f{j + 1}")
        axes[2].plot(t, 1e6 * distance, label=kind)
        axes[3].plot(t, 1e3 * slide, label=kind)
    axes[0].set_ylabel("tip tracking\nerror [mm]")
    axes[1].set_ylabel("f: across-shaft\noffset of C [um]")
    axes[2].set_ylabel("P to shaft\nline [um]")
    axes[3].set_ylabel("slide of C\nalong axis [mm]")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    axes[0].set_title(f"{args.scenario}: instrument through a fixed insertion point")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"{args.scenario}_insertion_point.png"
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
