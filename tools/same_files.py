"""Compare two ``reproduce`` folders: the results identical, timings aside.

    .venv/bin/python tools/same_files.py BEFORE AFTER

Compares, by name, every ``runs/*.json`` (without the timing and process keys:
``solve_time_ms_*``, ``*step_ms*``, ``deadline_miss_fraction``, ``wall_time_s``, ``worker``,
``claimed_by``, ``checksum``, and ``arrays``' SHA-256 only through the ``.npz``
itself), every ``runs/*.npz`` (each array, bit for bit), ``case*/pareto.json``,
``case*/comparison.json`` (without the solve times) and
``kinematic_reach/kinematic_reach.json`` (the same keys dropped). Prints the
files compared and every difference; exit 0 when there is none, 1 otherwise.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

#: Keys that carry the machine's timing or the process that wrote a file.
TIMING = ("solve_time_ms", "deadline_miss_fraction", "wall_time_s", "step_time", "step_ms")
PROCESS = ("worker", "claimed_by", "checksum")


def _timing(key: str) -> bool:
    return any(key.startswith(t) or t in key for t in TIMING)


def strip(value, top: bool = True):
    """``value`` without timing keys (and the process keys at the top level)."""
    if isinstance(value, dict):
        return {
            k: strip(v, False)
            for k, v in value.items()
            if not _timing(k) and not (top and k in PROCESS)
        }
    if isinstance(value, list):
        return [strip(v, False) for v in value]
    return value


def _npz_same(a: Path, b: Path) -> bool:
    with np.load(a) as x, np.load(b) as y:
        if sorted(x.files) != sorted(y.files):
            return False
        return all(
            x[k].dtype == y[k].dtype
            and x[k].shape == y[k].shape
            and x[k].tobytes() == y[k].tobytes()
            for k in x.files
        )


def _json_same(a: Path, b: Path) -> bool:
    left, right = (strip(json.loads(p.read_text())) for p in (a, b))
    if a.parent.name == "runs":  # the .npz's hash is compared through the file itself
        for record in (left, right):
            record.pop("arrays", None)
    return left == right


def compare(before: Path, after: Path) -> tuple[int, list[str]]:
    patterns = (
        "runs/*.json",
        "runs/*.npz",
        "case*/pareto.json",
        "case*/comparison.json",
        "kinematic_reach/kinematic_reach.json",
    )
    problems, count = [], 0
    for pattern in patterns:
        names = {p.relative_to(before) for p in before.glob(pattern)}
        others = {p.relative_to(after) for p in after.glob(pattern)}
        for name in sorted(names ^ others):
            problems.append(f"{name}: only in {'before' if name in names else 'after'}")
        for name in sorted(names & others):
            count += 1
            same = (_npz_same if name.suffix == ".npz" else _json_same)(before / name, after / name)
            if not same:
                problems.append(f"{name}: differs")
    return count, problems


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    count, problems = compare(Path(args[0]), Path(args[1]))
    for line in problems:
        print(line)
    print(f"{count} files compared, {len(problems)} differences")
    return 1 if problems or count == 0 else 0


if __name__ == "__main__":
    sys.exit(main())
