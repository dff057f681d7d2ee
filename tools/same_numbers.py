"""Run a fixed set of short simulations and write or compare their summaries, bit for bit.

A refactor that should change no behaviour (a move of modules, a rewrite of a hot path
that claims bit-identical results) is checked by recording before and comparing after:

    python tools/same_numbers.py --write before.json        # on the old tree
    python tools/same_numbers.py --against before.json      # on the new tree

Fields that measure the machine (wall time, solve times) are left out; every other
number of ``summary.json`` and every logged array (theta, theta_dot_d, w_k, w_r, ...)
is compared exactly, as the bytes of its float64 representation. Exit code 1 names
every run and field that differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

#: (scenario, overrides): every controller kind and solver, both cases, both internal
#: loops, every constraint kind a scenario has (``duration`` in the overrides: that run's).
RUNS = [
    ("case1", {"controller.kind": "kinematic", "controller.K_k": 5.0, "controller.K_r": 0.5}),
    ("case1", {"controller.kind": "sqp", "controller.alpha": 0.5}),
    ("case2", {"controller.kind": "sqp", "controller.alpha": 1.0}),
    ("case1", {"controller.kind": "qp", "controller.alpha": 0.0}),
    ("case2", {"controller.kind": "diffik"}),
    ("case1", {"controller.kind": "diffik-constrained"}),
    ("case1", {"controller.kind": "kinematic", "internal_loop.kind": "dynamic"}),
    # The fast per-step solvers' compiled loops (sqp-daqp; the QP's fast path above).
    ("case1", {"controller.kind": "sqp", "controller.solver": "sqp-daqp", "controller.alpha": 0.5}),
    ("case2", {"controller.kind": "sqp", "controller.solver": "sqp-daqp", "controller.alpha": 0.0}),
    ("case1", {"controller.kind": "sqp", "controller.solver": "sqp-daqp", "controller.alpha": 1.0}),
    ("case2", {"controller.kind": "qp", "controller.alpha": 0.5}),
    # The reference solvers, the horizon, the optimisers behind the servo and the
    # other constraint kinds (issue 23: each law's paths; short runs).
    (
        "case1",
        {
            "controller.kind": "qp",
            "controller.qp_solver": "osqp",
            "controller.alpha": 0.5,
            "duration": 1.0,
        },
    ),
    (
        "case1",
        {
            "controller.kind": "qp",
            "controller.qp_solver": "clarabel",
            "controller.alpha": 0.5,
            "duration": 1.0,
        },
    ),
    (
        "case1",
        {
            "controller.kind": "sqp",
            "controller.solver": "ipopt",
            "controller.alpha": 0.5,
            "duration": 1.0,
        },
    ),
    ("case1", {"controller.kind": "mpc", "controller.horizon": 2, "duration": 1.0}),
    (
        "case1",
        {
            "controller.kind": "sqp",
            "controller.alpha": 0.5,
            "internal_loop.kind": "dynamic",
            "duration": 1.0,
        },
    ),
    (
        "case1",
        {
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.alpha": 0.5,
            "internal_loop.kind": "dynamic",
            "duration": 1.0,
        },
    ),
    (
        "case1",
        {
            "controller.kind": "qp",
            "controller.alpha": 0.5,
            "internal_loop.kind": "dynamic",
            "duration": 1.0,
        },
    ),
    ("panda_surgery", {"controller.kind": "qp", "controller.alpha": 0.5, "duration": 1.0}),
    (
        "panda_surgery",
        {
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.alpha": 0.5,
            "duration": 1.0,
        },
    ),
    ("panda_surgery_rcm", {"controller.kind": "qp", "controller.alpha": 0.5, "duration": 1.0}),
    ("panda_surgery_rcm", {"controller.kind": "sqp", "controller.alpha": 0.5, "duration": 0.5}),
    ("panda_surgery_rcm", {"controller.kind": "kinematic", "duration": 1.0}),
]

#: Machine-dependent fields of summary.json.
TIMING = (
    "wall_time_s",
    "solve_time_ms_median",
    "solve_time_ms_p95",
    "solve_time_ms_p99",
    "deadline_miss_fraction",
)

#: (scenario, overrides, keywords of ``solve_scenario``): the horizon optimum, its
#: trajectory, J and its replay.
OPTIMA = [
    ("case1", {"controller.alpha": 0.5}, {"start": "sqp", "horizon": 0.5}),
]

#: Machine-dependent fields of the optimum's part of summary.json.
OPTIMAL_TIMING = ("optimal_wall_time_s",)

ARRAYS = ("t", "theta", "theta_dot_d", "p_d", "p_e", "w_k", "w_r", "f", "velocity_residual")


def _digest(array) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=np.float64).tobytes()).hexdigest()


def _record(result) -> dict:
    summary = {
        k: v
        for k, v in result.summary.to_json().items()
        if k not in TIMING and k not in OPTIMAL_TIMING
    }
    arrays = {a: _digest(getattr(result, a)) for a in ARRAYS}
    # The status log's third column is the wall-clock solve time.
    arrays["status"] = _digest(np.asarray(result.status)[:, :2])
    return {"summary": json.loads(json.dumps(summary, default=str)), "arrays": arrays}


def _key(name: str, overrides: dict, extra: str = "") -> str:
    return f"{name} " + " ".join(f"{k}={v}" for k, v in overrides.items()) + extra


def fingerprint(duration: float) -> dict:
    from drake_constrained.studies.optimal import solve_scenario

    out = {}
    for name, overrides in RUNS:
        # A run's own ``duration`` (a short one for the slow solvers) wins.
        scenario = load_scenario(name, {"duration": duration, **overrides})
        out[_key(name, overrides)] = _record(simulate(scenario=scenario))
    for name, overrides, keywords in OPTIMA:
        run = solve_scenario(load_scenario(name, overrides), **keywords)
        record = _record(run.result)
        # The optimiser's own trajectory and J (the replay's are above), exactly.
        record["arrays"]["optimal_theta"] = _digest(run.solution.theta)
        record["summary"]["optimal_J_hex"] = float(run.solution.objective).hex()
        out[
            _key(name, overrides, " optimal " + " ".join(f"{k}={v}" for k, v in keywords.items()))
        ] = record
    return out


def _differences(before: dict, after: dict, new_settings: list | None = None) -> list[str]:
    """The differing fields of every run; ``new_settings`` (a list) collects the
    settings the recording did not have (not differences: see below)."""
    lines = []
    for key in sorted(set(before) | set(after)):
        if key not in before or key not in after:
            lines.append(f"{key}: only in {'after' if key in after else 'before'}")
            continue
        for part in ("summary", "arrays"):
            lines += _field_differences(
                f"{key}: {part}", before[key][part], after[key][part], new_settings
            )
    return lines


def _field_differences(where: str, b: dict, a: dict, new_settings: list | None = None) -> list[str]:
    """Differing fields, nested mappings (``settings``) by their dotted path; a
    missing field equals null (a new summary key that is null in every run
    compares equal). A setting the recording's echo does not have at all is a
    setting added since, at the value this run resolves it to (no run here sets
    one the recording lacked): it goes to ``new_settings``, not the differences."""
    lines = []
    for field in sorted(set(b) | set(a)):
        old, new = b.get(field), a.get(field)
        if isinstance(old, dict) and isinstance(new, dict):
            lines += _field_differences(f"{where}.{field}", old, new, new_settings)
        elif field not in b and ".settings" in where and new_settings is not None:
            new_settings.append(f"{where}.{field}: new, {new!r}")
        elif old != new:
            lines.append(f"{where}.{field}: {old!r} -> {new!r}")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", metavar="FILE", help="record the fingerprint to FILE")
    group.add_argument("--against", metavar="FILE", help="compare with a recorded FILE")
    parser.add_argument("--duration", type=float, default=2.0, help="seconds per run")
    args = parser.parse_args(argv)
    current = fingerprint(args.duration)
    if args.write:
        with open(args.write, "w") as f:
            json.dump({"duration": args.duration, "runs": current}, f, indent=1)
        print(f"wrote {len(current)} runs to {args.write}")
        return 0
    with open(args.against) as f:
        recorded = json.load(f)
    if recorded["duration"] != args.duration:
        current = fingerprint(recorded["duration"])
    new_settings: list[str] = []
    lines = _differences(recorded["runs"], current, new_settings)
    for line in lines:
        print(line)
    if new_settings:
        # One line per setting, not per run: they repeat across the runs.
        names = sorted({line.split(": summary.", 1)[1] for line in new_settings})
        print(f"settings the recording did not have (in every run's echo): {', '.join(names)}")
    print(f"{len(current)} runs: {'identical' if not lines else f'{len(lines)} differences'}")
    return 1 if lines else 0


if __name__ == "__main__":
    sys.exit(main())
