"""A sweep's runs and their records on disk: what a run is, its id, where its
files are, and the check a record passes before it is reused (the files and the
checks: :mod:`~drake_constrained.studies.sweep`'s docstring)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from drake_constrained.results import file_sha256, json_sha256
from drake_constrained.run_summary import RunSummary
from drake_constrained.scenario_data import Scenario, to_dict

#: Sample rate of the arrays saved beside each record [Hz].
SAVED_RATE_HZ = 20.0

STATUS_OK = "ok"
STATUS_DEGRADED = "degraded"
STATUS_FAILED = "failed"


class Run(NamedTuple):
    """One simulation of a sweep.

    Attributes:
        id: hash of ``to_dict(scenario)`` (:func:`run_id`).
        label: what the run stands for, e.g. ``{"method": "sqp", "alpha": 0.3}``
            (JSON-able; stored in the record, not part of the id).
        scenario: the full settings.
        compute: how the run is computed, ``(scenario, arm, label) -> result``
            (module-level, so that it pickles by name); ``None``: simulated.
    """

    id: str
    label: dict
    scenario: Scenario
    compute: Callable | None = None


def run_id(scenario: Scenario) -> str:
    """A 16-hex-digit hash of the scenario's full settings (stable across processes)."""
    text = json.dumps(to_dict(scenario), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def make_run(scenario: Scenario, label: dict) -> Run:
    return Run(run_id(scenario), dict(label), scenario)


def runs_dir(directory: str | Path) -> Path:
    return Path(directory) / "runs"


def record_path(directory: str | Path, rid: str) -> Path:
    return runs_dir(directory) / f"{rid}.json"


def arrays_path(directory: str | Path, rid: str) -> Path:
    return runs_dir(directory) / f"{rid}.npz"


def check_record(directory: str | Path, run: Run) -> tuple[dict | None, str | None]:
    """The stored record of ``run``, verified (see the module docstring).

    Returns:
        ``(record, None)`` for an intact record of ``run``'s settings (any status),
        ``(None, None)`` when there is none, ``(None, problem)`` when there is one
        that cannot be used, ``problem`` saying why in a few words.
    """
    path = record_path(directory, run.id)
    name = f"{path.parent.name}/{path.name}"
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None, None
    except (OSError, UnicodeDecodeError) as error:
        return None, f"{name} is unreadable ({type(error).__name__})"
    try:
        record = json.loads(text)
    except ValueError:
        return None, f"{name} is damaged (not valid JSON)"
    if not isinstance(record, dict) or "checksum" not in record:
        return None, f"{name} has no checksum (written by an older version)"
    if record["checksum"] != json_sha256({k: v for k, v in record.items() if k != "checksum"}):
        return None, f"{name} is damaged (does not match its checksum)"
    if record.get("settings") != to_dict(run.scenario):
        return None, f"{name} holds other settings"
    if not is_done(record):
        return record, None
    arrays = arrays_path(directory, run.id)
    expected = (record.get("arrays") or {}).get("sha256")
    try:
        if expected is None or file_sha256(arrays) != expected:
            return (
                None,
                f"{path.parent.name}/{arrays.name} is damaged (does not match "
                "the SHA-256 in its record)",
            )
    except FileNotFoundError:
        return None, f"{path.parent.name}/{arrays.name} is missing"
    return record, None


def record_summary(record: dict | None) -> RunSummary | None:
    """A record's run summary as a :class:`~drake_constrained.run_summary.RunSummary`
    (a record read from disk holds its JSON data; a fresh one may hold the record),
    ``None`` for a failed or missing run."""
    if record is None or record.get("status") == STATUS_FAILED or not record.get("summary"):
        return None
    summary = record["summary"]
    return summary if isinstance(summary, RunSummary) else RunSummary.from_json(summary)


def load_record(directory: str | Path, run: Run) -> dict | None:
    """The stored record of ``run`` if it is intact and has ``run``'s settings."""
    return check_record(directory, run)[0]


def is_done(record: dict | None) -> bool:
    return record is not None and record.get("status") in (STATUS_OK, STATUS_DEGRADED)
