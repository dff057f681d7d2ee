"""Writing results to disk: atomically, so a kill at any moment leaves either the
old file or the new one, never half of one.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


def _atomic(path: Path, write: Callable[[Path], None]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(tmp)
    # mkstemp makes the file private (0600); results are ordinary files.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        write(tmp)
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_json(path: str | Path, data) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    text = json.dumps(data, indent=2, allow_nan=True, default=_jsonable) + "\n"
    return _atomic(Path(path), lambda tmp: tmp.write_text(text))


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8), atomically."""
    return _atomic(Path(path), lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write arrays to a compressed ``.npz``, atomically."""

    def write(tmp: Path):
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, **arrays)

    return _atomic(Path(path), write)


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, as 64 hex digits."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def as_stored(data):
    """``data`` as :func:`write_json` stores it and ``json.load`` reads it back
    (lists for tuples and arrays, Python numbers for numpy scalars)."""
    return json.loads(json.dumps(data, allow_nan=True, default=_jsonable))


def json_sha256(data) -> str:
    """The SHA-256 of ``data``'s canonical JSON (sorted keys, no spaces) as stored
    (:func:`as_stored`): ``data`` and the same data read back from its file give
    the same digest."""
    text = json.dumps(as_stored(data), sort_keys=True, separators=(",", ":"),
                      allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save a matplotlib figure atomically (the format from the suffix)."""
    path = Path(path)
    return _atomic(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=path.suffix[1:]))


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_simulation(result, out_dir: str | Path, *, q_lower, q_upper,
                     plots: bool = True) -> dict[str, Path]:
    """Write one run: ``summary.json``, ``timeseries.npz`` and its figures.

    Returns the paths written, by name. The summary is written last, so its
    presence means the run's files are complete.
    """
    out = Path(out_dir)
    written = {"timeseries": write_npz(out / "timeseries.npz", result.arrays())}
    if plots:
        import matplotlib.pyplot as plt

        from drake_constrained.figures import simulation as plot_simulation

        figures = {
            "path": (plot_simulation.path_3d(result), "path_3d.png"),
            "time_series": (plot_simulation.time_series(result), "time_series.png"),
            "joint_limits": (plot_simulation.joint_limits(result, q_lower, q_upper),
                             "joint_limits.png"),
        }
        for name, (fig, filename) in figures.items():
            written[name] = save_figure(fig, out / filename)
            plt.close(fig)
    written["summary"] = write_json(out / "summary.json", result.summary)
    return written
