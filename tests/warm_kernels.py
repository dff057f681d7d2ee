"""Compile (or load) the package's numba kernels once, before the suite's workers start.

``python tests/warm_kernels.py GROUP``: two control steps of each scenario of
``GROUPS[GROUP]`` (the kinds of run the suite simulates), so that their kernels are
in numba's on-disk cache (``drake_constrained/maths/__pycache__``). tests/conftest.py
starts one process per group, in parallel, from the xdist controller of a whole-suite
run: on a fresh clone the two workers (and the CLI, sweep and dask processes the
tests start) would otherwise each compile the same kernels when they first need them,
at the same time (~50 s of CPU for the kinematic law of case1 alone on today's
machine). On a warm cache each process only loads the kernels (~5 s). Nothing here
asserts anything: a scenario that fails is left to the tests that run it.

The groups' processes write numba's cache at the same time, so their writes go under
an advisory file lock (numba's index update has none of its own: the race of
:func:`drake_constrained.studies.pool_worker.saving_under`).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import sys
import tempfile
from pathlib import Path

#: Overrides of the scenario files, grouped so that the two processes compile mostly
#: different kernels (the SQP's loop and daqp; the QP, the servo and the heading).
GROUPS: tuple[tuple[tuple[str, dict], ...], ...] = (
    (
        ("case1", {}),
        ("case1", {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}),
        ("case1", {"controller.kind": "sqp"}),
        ("case1", {"constraint.kind": "body"}),
        (
            "case1",
            {
                "constraint.kind": "point",
                "constraint.H": [[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0, 0]],
            },
        ),
        ("panda_case1", {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}),
    ),
    (
        ("case1", {"controller.kind": "qp"}),
        ("case1", {"controller.kind": "qp", "controller.reconfigure": "auto"}),
        ("case1", {"controller.kind": "sqp", "internal_loop.kind": "dynamic"}),
        ("case1", {"controller.kind": "qp", "internal_loop.kind": "dynamic"}),
        ("case1", {"internal_loop.kind": "dynamic"}),
        ("panda_surgery_rcm", {}),
        ("case2", {"controller.kind": "qp"}),
    ),
)


class _FileLock:
    """An exclusive ``flock`` on an open file, as a context manager."""

    def __init__(self, handle):
        self.handle = handle

    def __enter__(self):
        fcntl.flock(self.handle, fcntl.LOCK_EX)

    def __exit__(self, *exc):
        fcntl.flock(self.handle, fcntl.LOCK_UN)


@contextlib.contextmanager
def _cache_writes_locked():
    """numba's cache writes of this process under a lock file shared by the groups'
    processes of this checkout."""
    from drake_constrained.studies.pool_worker import saving_under

    checkout = hashlib.sha256(str(Path(__file__).resolve().parent).encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"drake_constrained_warm_kernels_{checkout}.lock"
    with open(path, "a") as handle, saving_under(_FileLock(handle)):
        yield


def main(group: int) -> int:
    from drake_constrained.scenario import load_scenario
    from drake_constrained.simulation import simulate

    with _cache_writes_locked():
        for name, overrides in GROUPS[group]:
            try:
                scenario = load_scenario(name, overrides)
                simulate(scenario=scenario.with_overrides({"duration": 2 * scenario.period}))
            except Exception as error:  # the tests of that kind of run say what is wrong
                print(f"warm_kernels: {name} {overrides}: {error!r}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1])))
