"""Writing results to disk: atomically, so a kill at any moment leaves either the
old file or the new one, never half of one; an OS error while writing (ENOSPC,
EFBIG, EACCES, EROFS, EIO, ...) is one :class:`~drake_constrained.errors.OutputError`
naming the file; :func:`check_output_folder` refuses an unwritable ``--out`` before
any work.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from drake_constrained.errors import OutputError


def _atomic(path: Path, write: Callable[[Path], None]) -> Path:
    """Write ``path`` through a temporary file beside it, renamed over it at the end.

    Any OS error (no room, file too large, no permission, a read-only or failing
    file system, a file where a folder should be) raises
    :class:`~drake_constrained.errors.OutputError` naming ``path`` and the reason;
    the temporary file is removed, so nothing partial is left.
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        tmp = Path(name)
        # mkstemp makes the file private (0600); results are ordinary files.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        write(tmp)
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as error:
        raise OutputError(path, error) from error
    finally:
        if tmp is not None:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass  # the folder itself failing: the OutputError says so
    return path


def check_output_folder(folder: str | Path, field: str = "--out") -> Path:
    """Refuse, before any work, a folder that cannot be created or written.

    ``folder`` must be a folder or not exist; the nearest existing folder above
    (or ``folder`` itself) must take a new file (a probe file is created there and
    removed at once; nothing else is created). Raises
    :class:`~drake_constrained.errors.ValidationError` naming ``field``.
    """
    from drake_constrained.errors import ValidationError

    folder = Path(folder)
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        where = "" if existing == folder else f" ({existing} is a file)"
        raise ValidationError(
            field,
            str(folder),
            f"a folder that can be created, not a path through a file{where}"
            if where
            else "a folder, not a file",
        )
    try:
        fd, probe = tempfile.mkstemp(dir=existing, prefix=".write-probe.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        raise ValidationError(
            field,
            str(folder),
            f"a folder this process can write ({existing}: {error.strerror or error})",
        ) from None
    return folder


def check_output_file(path: str | Path, field: str) -> Path:
    """:func:`check_output_folder` for the folder of the file ``path`` (and ``path``
    not a folder)."""
    from drake_constrained.errors import ValidationError

    path = Path(path)
    if path.is_dir():
        raise ValidationError(field, str(path), "a file name, not a folder")
    check_output_folder(path.parent if str(path.parent) else Path("."), field)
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
    text = json.dumps(as_stored(data), sort_keys=True, separators=(",", ":"), allow_nan=True)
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
    if callable(getattr(value, "to_json", None)):
        # A record that gives its own JSON data (run_summary.RunSummary: a sibling of
        # this layer, so by its method, not its type).
        return value.to_json()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_simulation(
    result, out_dir: str | Path, *, figures: Callable[[Path], dict[str, Path]] | None = None
) -> dict[str, Path]:
    """Write one run: ``timeseries.npz``, then what ``figures(out_dir)`` saves (e.g.
    :func:`drake_constrained.figures.simulation.save_figures`: a figure saves
    itself), then ``summary.json``.

    Returns the paths written, by name. The summary is written last, so its
    presence means the run's files are complete.
    """
    out = Path(out_dir)
    written = {"timeseries": write_npz(out / "timeseries.npz", result.arrays())}
    if figures is not None:
        written.update(figures(out))
    written["summary"] = write_json(out / "summary.json", result.summary.to_json())
    return written
