"""Issue 13's studies alone: the K_r sweep and the SQP at equal tracking, on case I.

    python experiments/kinematic_reach.py --out DIR [--quick] [--workers N]

The same runs and files as ``reproduce``'s ``kinematic_reach/`` (resumable: rerun to
continue); prints the report's section. Full: 40 s runs, 14 gains, 11 alphas
(102 runs); ``--quick``: 5 s, 4 gains, 3 alphas (30 runs).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_constrained.scenario import load_scenario
from drake_constrained.studies import kinematic_reach
from drake_constrained.studies.sweep import run_sweep


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    runs = kinematic_reach.study_runs(load_scenario("case1"), quick=args.quick)
    outcome = run_sweep(runs, args.out, workers=args.workers, description="reach")
    print(f"{outcome.computed} runs computed, {outcome.reused} reused, {outcome.wall_time_s:.0f} s")
    reach = kinematic_reach.write_study(
        args.out / "kinematic_reach", runs, outcome.records, report_dir=args.out
    )
    print("\n".join(reach["markdown"]))


if __name__ == "__main__":
    main()
