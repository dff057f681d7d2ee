"""One run of a sweep, executed in a worker process: the arm loaded once per
process, the run simulated (or computed by its own function) and its record
returned, a failure of the run recorded rather than raised."""

from __future__ import annotations

import os
import socket
import traceback
from collections.abc import Callable

import numpy as np

from drake_constrained.scenario_data import Scenario, from_dict
from drake_constrained.studies.records import (
    SAVED_RATE_HZ,
    STATUS_DEGRADED,
    STATUS_FAILED,
    STATUS_OK,
)

_ARM = None
_ARM_SPEC = None


def worker_arm(robot_spec):
    """The arm of ``robot_spec``, loaded once per worker process."""
    global _ARM, _ARM_SPEC
    if _ARM is None or _ARM_SPEC != robot_spec:
        from drake_constrained.maths.robot import load_arm

        _ARM = load_arm(robot_spec)
        _ARM_SPEC = robot_spec
    return _ARM


def execute(
    rid: str, settings: dict, label: dict, compute: Callable | None = None, logs: bool = False
) -> dict:
    """Run one simulation (in a worker) and return its record, with ``_arrays``.

    ``compute``: the run's own (``Run.compute``), else the scenario is simulated.
    ``logs``: also return the run's ``t`` and ``theta`` at every sample (t_n = n T)
    as ``_logs`` (a replay from the logs; never saved: the sweep gives them to its
    ``on_record`` only). Never raises for a failure of the run itself: the record
    then has status ``failed``, the error and its traceback.
    """
    record = {
        "id": rid,
        "label": label,
        "settings": settings,
        "status": STATUS_FAILED,
        "summary": None,
        "error": None,
        "traceback": None,
        "worker": {"host": socket.gethostname(), "pid": os.getpid()},
    }
    try:
        from drake_constrained.systems.controllers import importing_allowed

        # The coordinator read the scenario and checked its permission to import a
        # user's controller; what it sends is its own.
        with importing_allowed():
            scenario = from_dict(settings)
        result = _compute(rid, label, scenario, worker_arm(scenario.robot), compute)
    except Exception as error:  # recorded, not lost: the sweep goes on
        record["error"] = f"{type(error).__name__}: {error}"
        record["traceback"] = traceback.format_exc()
        return record
    summary = result.summary
    finite = np.isfinite(summary.W_k) and np.isfinite(summary.W_r)
    record["status"] = STATUS_DEGRADED if summary.degraded or not finite else STATUS_OK
    record["summary"] = summary
    stride = max(1, int(round(1.0 / (SAVED_RATE_HZ * scenario.period))))
    record["_arrays"] = {
        name: getattr(result, name)[::stride] for name in ("t", "p_d", "p_e", "w_k", "w_r")
    }
    if logs:
        record["_logs"] = {"t": result.t, "theta": result.theta}
    return record


def _compute(rid: str, label: dict, scenario: Scenario, arm, compute: Callable | None):
    """The result of one run (the seam where tests inject faults into workers:
    tests/faults/sitecustomize.py)."""
    if compute is not None:
        return compute(scenario, arm, label)
    from drake_constrained.simulation import simulate

    return simulate(scenario=scenario, arm=arm)
