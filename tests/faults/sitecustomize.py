"""The tests' fault hook (tests/fault_injection.py): imported first by every Python
process started with this folder on PYTHONPATH; wraps the sweep's ``_compute``
when a fault, gate or counter variable is set, makes SIGINT Python's default when
the Ctrl-C variable says so, and does nothing otherwise."""

from __future__ import annotations

import os

_NAMES = (
    "DRAKE_CONSTRAINED_TEST_FAULT",
    "DRAKE_CONSTRAINED_TEST_GATE",
    "DRAKE_CONSTRAINED_TEST_COUNT",
)


def _label_matches(label: dict, key: str, value: str) -> bool:
    if key not in label:
        return False
    try:
        return abs(float(label[key]) - float(value)) <= 1e-12
    except (TypeError, ValueError):
        return str(label[key]) == value


def _fault(rid: str, label: dict) -> None:
    import signal
    import time
    from pathlib import Path

    for item in filter(None, os.environ.get(_NAMES[0], "").split(",")):
        action, _, condition = item.partition(":")
        key, _, value = condition.partition("=")
        if not _label_matches(label, key.strip(), value.strip()):
            continue
        if action == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        if action == "raise":
            raise RuntimeError(f"test fault: raise at {key}={value}")
        if action == "slow":
            time.sleep(1.0)  # so that a signal sent mid-sweep lands mid-sweep
        if action == "hold":
            gate = Path(os.environ[_NAMES[1]])
            held = gate.with_name(f"{gate.name}.held.{os.getpid()}")
            held.touch()  # so that a test knows this worker is in its run
            while not gate.exists():
                time.sleep(0.05)
            held.unlink(missing_ok=True)
    counter = os.environ.get(_NAMES[2])
    if counter:
        with open(counter, "a") as handle:  # one short append: atomic
            handle.write(f"{rid} {os.getpid()}\n")


def _install() -> None:
    from drake_constrained.studies import execution

    compute = execution._compute

    def faulty_compute(rid, label, scenario, arm, run_compute):
        _fault(rid, label)
        return compute(rid, label, scenario, arm, run_compute)

    execution._compute = faulty_compute


if any(os.environ.get(name) for name in _NAMES):
    _install()
if os.environ.get("DRAKE_CONSTRAINED_TEST_SIGINT") == "default":
    import signal

    # Inherited SIG_IGN (a background job) survives Python's start: undo it here.
    signal.signal(signal.SIGINT, signal.default_int_handler)
