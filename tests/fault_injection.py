"""Faults injected into a sweep's worker processes, for the tests only.

A worker is another process (spawned by the pool, or a dask worker), so a
monkeypatch in the test process cannot reach it. :func:`fault_env` gives the
environment that does: ``tests/faults`` on ``PYTHONPATH``, whose
``sitecustomize.py`` every Python process started with it imports first, and which
(only when one of the variables below is set) wraps the sweep's
``_compute`` in each process:

- :data:`FAULT_ENV` = ``ACTION:KEY=VALUE[,...]`` with ACTION ``kill``, ``raise`` or
  ``slow`` makes the worker SIGKILL itself, raise, or sleep 1 s first, in each run
  whose label has ``KEY == VALUE`` (numbers compared as numbers), e.g.
  ``kill:alpha=0.5,raise:experiment=2``; ACTION ``hold`` makes it wait until the
  file named by :data:`GATE_ENV` exists (with ``<gate>.held.<pid>`` beside it while
  it waits);
- :data:`COUNT_ENV` = a file: each run that passes the hook appends ``<id> <pid>``;
- :data:`SIGINT_ENV` = ``default``: SIGINT raises KeyboardInterrupt in the process
  even when it inherited SIGINT ignored (Python then keeps it ignored: a shell's
  background job, ``nohup ... &``, starts so), for the tests that send Ctrl-C.
"""

from __future__ import annotations

import os
from pathlib import Path

FAULT_ENV = "DRAKE_CONSTRAINED_TEST_FAULT"
GATE_ENV = "DRAKE_CONSTRAINED_TEST_GATE"
COUNT_ENV = "DRAKE_CONSTRAINED_TEST_COUNT"
SIGINT_ENV = "DRAKE_CONSTRAINED_TEST_SIGINT"

#: The folder of the hook's sitecustomize.py.
HOOK_DIR = Path(__file__).resolve().parent / "faults"


def python_path() -> str:
    """``PYTHONPATH`` with the hook's folder first."""
    rest = os.environ.get("PYTHONPATH")
    return os.pathsep.join([str(HOOK_DIR), *([rest] if rest else [])])


def fault_env(
    fault: str | None = None,
    *,
    gate: Path | None = None,
    count: Path | None = None,
    ctrl_c: bool = False,
) -> dict:
    """The variables that inject ``fault`` (and the gate and the counter) into the
    processes started with them (merge into ``os.environ``); ``ctrl_c``: SIGINT as
    Python's default there, whatever the test process inherited."""
    env = {"PYTHONPATH": python_path()}
    sigint = "default" if ctrl_c else None
    for name, value in (
        (FAULT_ENV, fault),
        (GATE_ENV, gate),
        (COUNT_ENV, count),
        (SIGINT_ENV, sigint),
    ):
        if value is not None:
            env[name] = str(value)
    return env
