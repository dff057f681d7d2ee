"""Claims on the runs of a sweep, so that several processes share one folder.

Any number of processes (on one machine, or on several sharing a file system) may
run the same sweep on the same folder ``DIR``. Before computing a run, a process
claims it; a run claimed by another live process is left to it and waited for.

A claim is a small file ``DIR/claims/<run id>.<generation>`` holding its owner
(``host``, ``pid``, ``pid_space``: the machine's boot id and the process's pid
namespace, i.e. whose pids it can see) and a random ``token``. It is created
atomically (``os.link`` of a complete temporary file, which fails if the name
exists, and is safe on NFS; ``O_CREAT | O_EXCL`` where hard links are not
supported), so exactly one process wins each name.

A claim is a lease: its owner refreshes the file's modification time (the
*heartbeat*) every ``stale_after / 6`` seconds from a background thread, so a long
run keeps its claim. A claim is *stale*

- at once, when its owner is on this machine (same host name and pid space) and
  its process is gone;
- otherwise (another machine, or this one rebooted, or the owner's pid now
  someone else's), when this process has seen its modification time unchanged for
  ``stale_after`` seconds of its own clock (no comparison between clocks of
  different machines is ever made).

A stale claim of generation ``g`` is taken over by creating generation ``g + 1``,
which again exactly one process wins. The current claim is the highest generation;
a claimer that finds a higher generation above the one it just created gives its
own up. On release (after the run's record is written) the owner deletes its
claim and the dead ones below it, highest first.

An owner that was only paused for longer than ``stale_after`` (not dead) loses
its claim to the taker and notices it at its next heartbeat; the run may then be
computed twice, which is harmless (same settings, atomic files, a checksum check
on every reuse), only wasted.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import NamedTuple

#: Default time after which a silent claim is taken over [s]. Long enough for a
#: file server's attribute caching and a loaded machine, short against a sweep.
DEFAULT_STALE_AFTER_S = 120.0

#: Heartbeats per ``stale_after``.
HEARTBEATS_PER_LEASE = 6


def _pid_space() -> str:
    """The boot id and pid namespace of this process ("" where unknown): processes
    with the same one (and the same host name) see each other's pids."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
        return f"{boot}/{os.readlink('/proc/self/ns/pid')}"
    except OSError:
        return ""


def _process_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


class Owner(NamedTuple):
    """Who holds a claim (as stored in the claim file)."""

    host: str
    pid_space: str
    pid: int
    token: str

    def describe(self) -> str:
        return f"process {self.pid} on {self.host}"


class Claims:
    """This process's claims on the runs under ``directory`` (see the module docstring).

    Use as a context manager: the heartbeat thread runs inside it, and the claims
    still held on exit are released.
    """

    def __init__(self, directory: str | Path, stale_after: float = DEFAULT_STALE_AFTER_S):
        if not stale_after > 0:
            raise ValueError(f"stale_after must be > 0 s, got {stale_after!r}")
        self.folder = Path(directory) / "claims"
        self.folder.mkdir(parents=True, exist_ok=True)
        self.stale_after = float(stale_after)
        self.me = Owner(socket.gethostname(), _pid_space(), os.getpid(), "")
        self._held: dict[str, tuple[int, str]] = {}  # run id -> (generation, token)
        self._lost: set[str] = set()
        # (run id, generation) -> (token, mtime_ns, when first seen so [monotonic s])
        self._seen: dict[tuple[str, int], tuple[str, int, float]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- the lease -----------------------------------------------------------------

    def __enter__(self) -> Claims:
        self._stop.clear()
        self._thread = threading.Thread(target=self._beat, name="claims-heartbeat", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        for rid in list(self._held):
            self.release(rid)

    def _beat(self) -> None:
        interval = self.stale_after / HEARTBEATS_PER_LEASE
        while not self._stop.wait(interval):
            self.heartbeat()

    def heartbeat(self) -> None:
        """Refresh every claim held; note the ones another process has taken over."""
        with self._lock:
            held = list(self._held.items())
        for rid, (generation, _) in held:
            try:
                os.utime(self._path(rid, generation))
                taken = self._path(rid, generation + 1).exists()
            except FileNotFoundError:
                taken = True
            except OSError:  # e.g. a file server away for a moment: next beat
                continue
            if taken:
                with self._lock:
                    self._lost.add(rid)

    def lost(self, rid: str) -> bool:
        """Whether another process took the claim on ``rid`` over while we held it."""
        with self._lock:
            return rid in self._lost

    def owner_of(self, rid: str) -> dict:
        """This process and its token for the claim it holds on ``rid``."""
        with self._lock:
            _, token = self._held[rid]
        return {"host": self.me.host, "pid": self.me.pid, "token": token}

    def holds(self, rid: str) -> bool:
        with self._lock:
            return rid in self._held

    # --- claiming ------------------------------------------------------------------

    def _path(self, rid: str, generation: int) -> Path:
        return self.folder / f"{rid}.{generation}"

    def _create(self, path: Path, owner: Owner) -> bool:
        """Create ``path`` holding ``owner``, atomically; False if it exists."""
        text = json.dumps(owner._asdict()) + "\n"
        fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as handle:
                handle.write(text)
            try:
                os.link(tmp, path)
                return True
            except FileExistsError:
                return False
            except OSError:  # no hard links here: an exclusive create instead
                try:
                    handle = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
                except FileExistsError:
                    return False
                with os.fdopen(handle, "w") as out:
                    out.write(text)
                return True
        finally:
            Path(tmp).unlink(missing_ok=True)

    def _read(self, rid: str, generation: int) -> tuple[Owner | None, int] | None:
        """The claim's owner (None if unreadable yet) and mtime; None if it is gone."""
        try:
            # open() (not stat) so that a network file system revalidates its cache
            with open(self._path(rid, generation)) as handle:
                mtime = os.fstat(handle.fileno()).st_mtime_ns
                text = handle.read()
        except FileNotFoundError:
            return None
        try:
            owner = Owner(**json.loads(text))
        except (ValueError, TypeError):
            owner = None  # being written (only without hard links)
        return owner, mtime

    def _is_stale(self, rid: str, generation: int, owner: Owner | None, mtime: int) -> bool:
        me = self.me
        if owner is not None and (owner.host, owner.pid_space) == (me.host, me.pid_space):
            if owner.pid == me.pid:
                with self._lock:
                    mine = any(token == owner.token for _, token in self._held.values())
                if not mine:
                    return True  # left by an earlier sweep of this very process
            elif not _process_exists(owner.pid):
                return True
        token = owner.token if owner else ""
        now = time.monotonic()
        key = (rid, generation)
        seen = self._seen.get(key)
        if seen is None or seen[:2] != (token, mtime):
            self._seen[key] = (token, mtime, now)
            return False
        return now - seen[2] > self.stale_after

    def claim(self, rid: str) -> tuple[bool, Owner | None]:
        """Try to claim the run ``rid``.

        Returns:
            ``(True, previous)`` if this process holds the claim now (``previous``
            the owner of the stale claim taken over, else None), or ``(False,
            owner)`` if another live process holds it (``owner`` None while its
            file is being written).
        """
        if self.holds(rid):
            return True, None
        generation, previous = 0, None
        for _ in range(10_000):  # each turn moves up a generation or sees a change
            path = self._path(rid, generation)
            found = self._read(rid, generation)
            if found is not None:
                owner, mtime = found
                if not self._is_stale(rid, generation, owner, mtime):
                    return False, owner
                previous = owner
                generation += 1
                continue
            token = uuid.uuid4().hex
            if not self._create(path, self.me._replace(token=token)):
                continue  # another process was quicker: look at its claim
            if self._path(rid, generation + 1).exists():
                path.unlink(missing_ok=True)  # a later owner sits above this gap
                generation += 1
                continue
            with self._lock:
                self._held[rid] = (generation, token)
                self._lost.discard(rid)
            return True, previous
        raise RuntimeError(f"could not settle the claim on run {rid} under {self.folder}")

    def release(self, rid: str) -> None:
        """Give up the claim on ``rid`` (its record written, or the sweep stopped)."""
        with self._lock:
            generation, _ = self._held.pop(rid, (-1, ""))
            self._lost.discard(rid)
        for g in range(generation, -1, -1):  # highest first: no gap under a live claim
            self._path(rid, g).unlink(missing_ok=True)
            self._seen.pop((rid, g), None)
