"""Many simulations in parallel, each saved the moment it ends, resumable.

A sweep is a list of :class:`Run` s (a scenario and a label saying what it stands
for, e.g. ``{"method": "sqp", "alpha": 0.3}``) executed through a
``concurrent.futures`` executor:

- locally, a ``ProcessPoolExecutor`` on ``workers`` processes (all cores by
  default), each initialised once with the arm loaded into a module global;
- or, with ``scheduler=ADDRESS``, the ``dask.distributed`` cluster at that address
  through ``Client(ADDRESS).get_executor()`` (workers load the arm lazily, once).

Files, under the sweep's folder ``DIR``:

- ``runs/<id>.json``: one record per finished run, written atomically by the
  coordinating process as soon as the run ends (``status`` ``ok``, ``degraded``
  (finished with failed solver steps or non-finite angles) or ``failed`` with the
  error). ``<id>`` is a hash of the run's full settings
  (:func:`~drake_constrained.scenario_data.to_dict`), so the same settings always map
  to the same file and changed settings to another one. The record carries the
  SHA-256 of its ``.npz`` (``arrays``), the claim it was computed under
  (``claimed_by``: host, pid, token) and its own SHA-256 (``checksum``, over its
  canonical JSON without that key).
- ``runs/<id>.npz``: the run's t, p_d, p_e, w_k, w_r at about 20 Hz (for path
  figures), written before the JSON; the JSON's presence marks a complete run.
- ``claims/<id>.<generation>``: the claim of the process computing the run now
  (:mod:`~drake_constrained.studies.claims`), deleted once its record is written.

Resuming: every record is verified before it is reused (:func:`check_record`):
the JSON parses, matches its checksum and holds the run's exact settings, and
for a finished run the ``.npz`` exists and matches the record's SHA-256. A run
whose record is ``ok`` or ``degraded`` and verified is not run again; a failed run
is retried; a damaged record or ``.npz`` is recomputed, with one line on stderr
saying what was wrong. Records of other settings stay in ``runs/`` but are never
read by a sweep that does not list them.

Sharing a folder: several processes (on one machine, or on several sharing the
file system) may run the same sweep on one ``DIR`` at once; each claims a run
before computing it, leaves runs claimed by live others to them and waits for
their records, and takes over a claim whose owner died (see
:mod:`~drake_constrained.studies.claims`: at once on the same machine, after
``stale_after`` seconds of silence otherwise). Every process ends with every
record, so all write the same results. A failure recorded by another process
during this sweep is taken as it is (so that all agree); the next sweep retries it.

Failures: an exception inside a run is caught in the worker and recorded. A worker
process that dies (``BrokenProcessPool``) takes every run then in flight with it:
the pool is recreated and those runs are retried one at a time, so that only the
run that kills a worker on its own is recorded as failed. On ``KeyboardInterrupt``
(Ctrl-C, or SIGTERM/SIGHUP turned into one by the CLI), on a result that cannot be
written (:class:`~drake_constrained.errors.OutputError`) and when the dask
scheduler goes away (:class:`~drake_constrained.errors.SchedulerLost`, its
cancelled futures are not failures) the pending runs are cancelled, the worker
processes killed, the claims released and the exception re-raised with
``saved`` ("N of M runs saved under DIR/runs"; the CLI prints it in its one line);
finished runs are already on disk, and the same call resumes. Pool workers
ignore SIGINT, SIGTERM and SIGHUP (the coordinator stops them) and, on Linux, are
SIGKILLed by the kernel when the coordinator dies.

Compiled kernels: numba compiles them in the first process that needs them and
caches them on disk; a fresh install's workers, started together, would each
compile the same kernels (~27 s of CPU each for the kinematic, QP and SQP ones).
The workers of a local sweep of several therefore warm up in turn: the first to
start runs two control steps of each kind of pending run (:func:`warm_up`) while
the others wait for it, then they load the cache (~0.4 s). A warm-up that went
through leaves a stamp in numba's cache (:func:`warm_stamp`: named after the
package's sources, numba, Python, the CPU and the kinds warmed); while it is there
the workers skip the warm-up and start at once (a stamp that lies costs time, not
results: both workers would compile).

How a run is computed: :func:`~drake_constrained.simulation.simulate` of its
scenario, unless the run names its own ``compute`` function (``Run.compute``: a
module-level callable ``(scenario, arm, label) -> result``, e.g. the horizon optimum
of :func:`~drake_constrained.studies.front.make_optimal_run`); a result has the
``summary`` and the arrays of a :class:`~drake_constrained.simulation.SimulationResult`.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import logging
import multiprocessing
import os
import socket
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import NamedTuple

import numpy as np

from drake_constrained.errors import (
    DrakeConstrainedError,
    OutputError,
    SchedulerLost,
    ValidationError,
)
from drake_constrained.results import (
    as_stored,
    file_sha256,
    json_sha256,
    write_json,
    write_npz,
)
from drake_constrained.scenario_data import Scenario, from_dict, to_dict
from drake_constrained.studies import pool_worker
from drake_constrained.studies.claims import DEFAULT_STALE_AFTER_S, Claims

#: How often a process waiting for runs claimed by others looks again [s].
POLL_S = 0.5

#: How long to try to reach a dask scheduler [s].
SCHEDULER_TIMEOUT_S = 15.0

#: How long to wait for the other runs of a broken pool to settle [s].
BROKEN_POOL_GRACE_S = 30.0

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


class SweepOutcome(NamedTuple):
    """What :func:`run_sweep` did.

    Attributes:
        records: run id -> record (as in ``runs/<id>.json``) for every run asked for.
        reused: runs found already done on disk.
        computed: runs executed now by this process (including the failed ones).
        failed: runs recorded as failed now by this process.
        wall_time_s: duration of the sweep [s].
        shared: runs finished during the sweep by other processes on the folder.
    """

    records: dict[str, dict]
    reused: int
    computed: int
    failed: int
    wall_time_s: float
    shared: int = 0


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


def load_record(directory: str | Path, run: Run) -> dict | None:
    """The stored record of ``run`` if it is intact and has ``run``'s settings."""
    return check_record(directory, run)[0]


def is_done(record: dict | None) -> bool:
    return record is not None and record.get("status") in (STATUS_OK, STATUS_DEGRADED)


# --- worker side -------------------------------------------------------------------

_ARM = None
_ARM_SPEC = None


def _worker_arm(robot_spec):
    """The arm of ``robot_spec``, loaded once per worker process."""
    global _ARM, _ARM_SPEC
    if _ARM is None or _ARM_SPEC != robot_spec:
        from drake_constrained.maths.robot import load_arm

        _ARM = load_arm(robot_spec)
        _ARM_SPEC = robot_spec
    return _ARM


def execute(rid: str, settings: dict, label: dict, compute: Callable | None = None) -> dict:
    """Run one simulation (in a worker) and return its record, with ``_arrays``.

    ``compute``: the run's own (``Run.compute``), else the scenario is simulated.
    Never raises for a failure of the run itself: the record then has status
    ``failed``, the error and its traceback.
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
        result = _compute(rid, label, scenario, _worker_arm(scenario.robot), compute)
    except Exception as error:  # recorded, not lost: the sweep goes on
        record["error"] = f"{type(error).__name__}: {error}"
        record["traceback"] = traceback.format_exc()
        return record
    summary = result.summary
    finite = np.isfinite(summary["W_k"]) and np.isfinite(summary["W_r"])
    record["status"] = STATUS_DEGRADED if summary["degraded"] or not finite else STATUS_OK
    record["summary"] = summary
    stride = max(1, int(round(1.0 / (SAVED_RATE_HZ * scenario.period))))
    record["_arrays"] = {
        name: getattr(result, name)[::stride] for name in ("t", "p_d", "p_e", "w_k", "w_r")
    }
    return record


def _compute(rid: str, label: dict, scenario: Scenario, arm, compute: Callable | None):
    """The result of one run (the seam where tests inject faults into workers:
    tests/faults/sitecustomize.py)."""
    if compute is not None:
        return compute(scenario, arm, label)
    from drake_constrained.simulation import simulate

    return simulate(scenario=scenario, arm=arm)


def _kernel_key(run: Run) -> tuple:
    """What decides which compiled kernels a run needs."""
    c = run.scenario.controller
    return (
        c.kind,
        c.solver,
        c.qp_solver,
        run.scenario.constraint.kind,
        run.scenario.internal_loop.kind,
        run.compute,
    )


def warm_up(settings: list[dict], stamp: Path | None = None) -> None:
    """Two control steps of each scenario (in a worker, before its first run); if
    all went through, ``stamp`` is written (:func:`warm_stamp`)."""
    from drake_constrained.simulation import simulate
    from drake_constrained.systems.controllers import importing_allowed

    ok = True
    for one in settings:
        try:
            # As in execute: the coordinator checked the permission to import a
            # user's controller; these settings are its own.
            with importing_allowed():
                scenario = from_dict(one)
            simulate(
                scenario=scenario.with_overrides({"duration": 2 * scenario.period}),
                arm=_worker_arm(scenario.robot),
            )
        except Exception:  # never fails the worker: the run itself says what is wrong
            ok = False
    if ok and stamp is not None:
        try:
            stamp.touch()
        except OSError:  # no stamp: the next sweep warms up again
            pass


def warm_stamp(runs: Sequence[Run]) -> Path | None:
    """The stamp that says the kernels of ``runs``' kinds are in numba's cache:
    in ``NUMBA_CACHE_DIR`` if set, else in ``maths/__pycache__`` (where numba
    caches the kernels, all in ``maths/``); ``None`` where that folder does not
    exist yet or cannot be written."""
    import platform

    import llvmlite.binding
    import numba

    import drake_constrained

    package = Path(drake_constrained.__file__).resolve().parent
    folder = Path(os.environ.get("NUMBA_CACHE_DIR") or package / "maths" / "__pycache__")
    if not (folder.is_dir() and os.access(folder, os.W_OK)):
        return None
    digest = hashlib.sha256()
    for part in (
        numba.__version__,
        sys.version,
        platform.machine(),
        llvmlite.binding.get_host_cpu_name(),
        repr(sorted({repr(_kernel_key(r)) for r in runs if r.compute is None})),
    ):
        digest.update(part.encode() + b"\0")
    for source in sorted(package.rglob("*.py")):
        status = source.stat()
        digest.update(
            f"{source.relative_to(package)} {status.st_mtime_ns} {status.st_size}\0".encode()
        )
    return folder / f"warm-{digest.hexdigest()[:16]}.stamp"


def warm_up_settings(runs: Sequence[Run]) -> list[dict]:
    """The settings of one run of each kind of ``runs`` that needs compiled kernels
    (runs with their own ``compute`` are left out: the horizon optimum's kernels
    are the SQP's)."""
    kinds: dict[tuple, dict] = {}
    for run in runs:
        if run.compute is None:
            kinds.setdefault(_kernel_key(run), to_dict(run.scenario))
    return list(kinds.values())


# --- coordinator side --------------------------------------------------------------


class _Executors:
    """Makes (and remakes, after a worker died) the executor a sweep submits to."""

    def __init__(
        self,
        workers: int | None,
        scheduler: str | None,
        robot_spec,
        warm: tuple[list[dict], Path | None] | None = None,
    ):
        self.scheduler = scheduler
        self.robot_spec = robot_spec
        self.client = None
        #: (lock, done, settings, stamp) of the local workers' warm-up
        #: (pool_worker.init); ``warm`` is (settings, stamp).
        self.warm_state = None
        if scheduler:
            from dask.distributed import Client

            try:
                self.client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
            except TypeError as error:  # dask's words for a tls:// without its context
                raise ValidationError(
                    "--scheduler",
                    scheduler,
                    "a scheduler this process "
                    "can reach: a tls:// address needs the cluster's "
                    "certificates in the dask configuration, e.g. "
                    "DASK_DISTRIBUTED__COMM__TLS__CA_FILE, "
                    "..._TLS__CLIENT__CERT, ..._TLS__CLIENT__KEY "
                    f"(docs/cluster.md; dask: {error})",
                ) from error
            except (OSError, TimeoutError, ValueError) as error:
                raise ValidationError(
                    "--scheduler",
                    scheduler,
                    f"the address of a running dask scheduler (could not connect: {error})",
                ) from error
            # The client logs each failed reconnection with a traceback when the
            # scheduler goes away; the sweep says it in one line (SchedulerLost).
            self._client_log = logging.getLogger("distributed.client")
            self._client_level = self._client_log.level
            self._client_log.setLevel(logging.CRITICAL)
            threads = sum(self.client.nthreads().values()) or 1
            self.workers = workers or threads
        else:
            self.workers = workers or os.cpu_count() or 1
            if warm and warm[0] and self.workers > 1:
                context = multiprocessing.get_context("spawn")
                self.warm_state = (context.Lock(), context.Value("b", 0), *warm)
        self.executor = None

    def kernels_warm(self) -> bool:
        """Whether the workers' warm-up is done (or there is none)."""
        return self.warm_state is None or bool(self.warm_state[1].value)

    def new(self):
        if self.client is not None:
            self.executor = self.client.get_executor(pure=False)
        else:
            # spawn: workers start clean (no inherited threads or Drake state).
            self.executor = cf.ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=pool_worker.init,
                initargs=(self.robot_spec, self.warm_state),
            )
        return self.executor

    def stop(self, *, now: bool) -> None:
        """Shut the executor down; ``now`` also stops runs in progress."""
        executor, self.executor = self.executor, None
        if executor is not None:
            if now and isinstance(executor, cf.ProcessPoolExecutor):
                # The pool has no public way to stop a running task; its processes are
                # ours, so kill them (they ignore SIGTERM, left to us; cancel_futures
                # drops the queued ones).
                processes = list((getattr(executor, "_processes", None) or {}).values())
                for process in processes:
                    process.kill()
                for process in processes:
                    process.join(timeout=10)
            if isinstance(executor, cf.ProcessPoolExecutor):
                executor.shutdown(wait=not now, cancel_futures=True)
            else:  # dask's ClientExecutor: shutdown(wait) cancels what is pending
                for future in list(getattr(executor, "_futures", ())):
                    future.cancel()
                executor.shutdown(wait=False)

    def close(self) -> None:
        if self.client is not None:
            client, self.client = self.client, None
            try:
                client.close(timeout=SCHEDULER_TIMEOUT_S)
            except Exception:  # a scheduler already gone: nothing left to close
                pass
            self._client_log.setLevel(self._client_level)

    def lost(self) -> bool:
        """Whether this sweep's dask client has lost its scheduler."""
        return self.client is not None and self.client.status != "running"


def _progress(total: int, initial: int, quiet: bool, description: str):
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        unit="run",
        desc=description,
        disable=quiet or not sys.stderr.isatty(),
        dynamic_ncols=True,
    )


def _scheduler_lost(address: str | None) -> SchedulerLost:
    return SchedulerLost(
        f"the dask scheduler at {address} went away mid-sweep; start a "
        "scheduler and workers (docs/cluster.md) and give the same "
        "command its address"
    )


def _failed_record(run: Run, error: str) -> dict:
    return {
        "id": run.id,
        "label": run.label,
        "settings": to_dict(run.scenario),
        "status": STATUS_FAILED,
        "summary": None,
        "error": error,
        "traceback": None,
    }


def _save(directory: Path, record: dict, claimed_by: dict) -> dict:
    """Write the run's ``.npz``, then its record with the checksums; return the
    record as stored (as another process reading the file gets it)."""
    arrays = record.pop("_arrays", None)
    if arrays is not None:
        path = write_npz(arrays_path(directory, record["id"]), arrays)
        record["arrays"] = {"file": path.name, "sha256": file_sha256(path)}
    record["claimed_by"] = claimed_by
    record["checksum"] = json_sha256(record)
    write_json(record_path(directory, record["id"]), record)
    return as_stored(record)


def _token(record: dict | None) -> str | None:
    """The claim a record was computed under (None for none)."""
    return ((record or {}).get("claimed_by") or {}).get("token")


def run_sweep(
    runs: Sequence[Run],
    directory: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    quiet: bool = False,
    description: str = "runs",
    stale_after: float = DEFAULT_STALE_AFTER_S,
    on_start: Callable[[], None] | None = None,
) -> SweepOutcome:
    """Execute the runs not yet done under ``directory`` and return every record.

    Other processes may run sweeps on the same ``directory`` at the same time: the
    runs are split between them (see the module docstring).

    Args:
        runs: the sweep; runs with the same id are executed once.
        directory: the sweep's folder (records go to ``directory/runs``).
        workers: local worker processes (default: all cores); with ``scheduler``,
            the number of runs kept in flight (default: the cluster's threads).
        scheduler: address of a ``dask.distributed`` scheduler, e.g.
            ``tcp://127.0.0.1:8786``; ``None`` runs locally.
        quiet: no progress bar (it is also off when stderr is not a terminal).
        description: the progress bar's label.
        stale_after: a claim of another process silent for this long (its owner
            lost, on another machine) is taken over [s].
        on_start: called once the kernels are warm (the workers' warm-up done),
            before the first record is written (not called when every run is done
            already).

    Raises:
        KeyboardInterrupt: after cancelling and stopping the workers.
        OutputError: a record could not be written (the same, then).
        SchedulerLost: the dask scheduler went away (the same, then).
    """
    start = time.perf_counter()
    directory = Path(directory)
    try:
        runs_dir(directory).mkdir(parents=True, exist_ok=True)
    except OSError as error:  # a file in the way, no permission: one line, not a trace
        raise OutputError(runs_dir(directory), error) from error
    unique: dict[str, Run] = {}
    for run in runs:
        unique.setdefault(run.id, run)
    records, pending, found = _scan(directory, unique)
    reused = len(records)
    if not pending:
        return SweepOutcome(records, reused, 0, 0, time.perf_counter() - start)

    claims = Claims(directory, stale_after)
    robot_specs = {run.scenario.robot for run in pending}
    warm = None
    if scheduler is None and len(pending) > 1:
        stamp = warm_stamp(pending)
        if stamp is None or not stamp.exists():
            warm = (warm_up_settings(pending), stamp)
    executors = _Executors(workers, scheduler, next(iter(robot_specs)), warm)
    bar = _progress(len(unique), reused, quiet, description)
    sweep = _Sweep(
        directory,
        unique,
        records,
        pending,
        found,
        claims,
        executors,
        bar,
        quiet=quiet,
        description=description,
        on_start=on_start,
    )
    sweep.run()
    return SweepOutcome(
        records, reused, sweep.computed, sweep.failed, time.perf_counter() - start, sweep.shared
    )


def _scan(
    directory: Path, unique: dict[str, Run]
) -> tuple[dict[str, dict], deque[Run], dict[str, str | None]]:
    """The verified records of the runs done, the runs still to do, and for those
    the claim token of a failed record found (None for none)."""
    records: dict[str, dict] = {}
    pending: deque[Run] = deque()
    found: dict[str, str | None] = {}
    for run in unique.values():
        record, _ = check_record(directory, run)
        if is_done(record):
            records[run.id] = record
        else:
            pending.append(run)
            found[run.id] = _token(record)
    return records, pending, found


class _Sweep:
    """The loop of one :func:`run_sweep` over its pending runs: claims them, keeps
    the workers busy, saves each record as it comes, retries the runs of a broken
    pool one at a time, and waits for the runs other processes hold."""

    def __init__(
        self,
        directory: Path,
        unique: dict[str, Run],
        records: dict[str, dict],
        pending: deque[Run],
        found: dict[str, str | None],
        claims: Claims,
        executors: _Executors,
        bar,
        *,
        quiet: bool,
        description: str,
        on_start: Callable[[], None] | None = None,
    ):
        self.directory = directory
        self.unique = unique
        self.records = records  # filled in place: run_sweep returns it
        self.pending = pending
        self.found = found
        self.claims = claims
        self.executors = executors
        self.bar = bar
        self.quiet = quiet
        self.description = description
        self.executor = None
        self.computed = self.failed = self.shared = 0
        self.suspects: deque[Run] = deque()  # in flight when a worker died: retried alone
        self.in_flight: dict[cf.Future, Run] = {}
        self.waiting: list[Run] = []  # claimed by other live processes
        self.said_waiting = False
        self.on_start = on_start  # None once called

    def note(self, message: str) -> None:
        self.bar.write(message, file=sys.stderr)

    def run(self) -> None:
        with self.claims:
            try:
                self.executor = self.executors.new()
                self._started()
                while self.pending or self.waiting or self.suspects or self.in_flight:
                    self._step()
                if self.on_start is not None:  # no worker of ours started (all others')
                    on_start, self.on_start = self.on_start, None
                    on_start()
            except (KeyboardInterrupt, DrakeConstrainedError) as error:
                # Ctrl-C, SIGTERM/SIGHUP (the CLI's Stopped), a result that cannot be
                # written, a lost scheduler: stop every run in flight now; the runs
                # written are kept (the claims are released on leaving `with claims`).
                self._stop_now(error)
                raise
            finally:
                self.executors.stop(now=False)
                self.executors.close()
                self.bar.close()

    def _started(self) -> None:
        """Call ``on_start`` once the workers' kernels are warm."""
        if self.on_start is not None and self.executors.kernels_warm():
            on_start, self.on_start = self.on_start, None
            on_start()

    def _step(self) -> None:
        broken = self._fill()
        if not broken and self.in_flight:
            broken = self._collect()
        elif not broken and self.waiting:
            if not self.said_waiting and not self.pending and not self.suspects:
                self.said_waiting = True
                self.note(
                    f"{self.description}: waiting for {len(self.waiting)} runs "
                    "claimed by other processes"
                )
            time.sleep(POLL_S)  # every run left is another process's
        if broken:
            self._renew_pool()
        # Look again at the runs of others: finished, released or stale?
        self.pending.extend(self.waiting)
        self.waiting.clear()

    def _fill(self) -> bool:
        """Submit what the workers can take; True if the pool broke meanwhile."""
        try:
            if self.suspects:
                if not self.in_flight:
                    self._submit(self.suspects)
            else:
                while self.pending and len(self.in_flight) < self.executors.workers:
                    mine = self._take(self.pending[0])
                    if mine:
                        self._submit(self.pending)
                    elif mine is None:
                        self.waiting.append(self.pending.popleft())
                    else:
                        self.pending.popleft()
        except BrokenProcessPool:
            # A worker died after the last wait: the run stays queued.
            return True
        return False

    def _submit(self, queue: deque[Run]) -> None:
        run = queue[0]
        future = self.executor.submit(
            execute, run.id, to_dict(run.scenario), run.label, run.compute
        )
        self.in_flight[future] = queue.popleft()  # only once submitted

    def _collect(self) -> bool:
        """Wait for runs to end and take their records; True if a worker died."""
        polling = self.waiting or self.on_start is not None
        done, _ = cf.wait(
            list(self.in_flight),
            timeout=POLL_S if polling else None,
            return_when=cf.FIRST_COMPLETED,
        )
        # A run ends after the warm-up: on_start comes before the first record.
        self._started()
        alone = len(self.in_flight) == 1
        broken = False
        for future in done:
            broken |= self._take_result(future, alone)
        return broken

    def _take_result(self, future: cf.Future, alone: bool) -> bool:
        """The record of one finished future; True if its worker died."""
        run = self.in_flight.pop(future)
        try:
            record = future.result()
        except BrokenProcessPool as error:
            if alone:
                self._finish(
                    _failed_record(
                        run,
                        f"worker process died while running this run (BrokenProcessPool: {error})",
                    )
                )
            else:
                self.suspects.append(run)
            return True
        except cf.CancelledError:
            # Not by us: dask cancels every future when its scheduler goes away. The
            # run is not failed, it is still to do.
            raise _scheduler_lost(self.executors.scheduler) from None
        except Exception as error:  # the executor's own failure (dask)
            if self.executors.lost():
                raise _scheduler_lost(self.executors.scheduler) from None
            self._finish(_failed_record(run, f"{type(error).__name__}: {error}"))
            return False
        self._finish(record)  # outside the try: a failed write (OutputError) stops all
        return False

    def _renew_pool(self) -> None:
        """Every run in flight went down with the pool: retry each alone."""
        for future, run in list(self.in_flight.items()):
            try:
                record = future.result(timeout=BROKEN_POOL_GRACE_S)
            except Exception:  # BrokenProcessPool, or never settled
                self.suspects.append(run)
            else:
                self._finish(record)
        self.in_flight.clear()
        self.executors.stop(now=True)
        self.executor = self.executors.new()

    def _stop_now(self, error: BaseException) -> None:
        for future in self.in_flight:
            future.cancel()
        self.executors.stop(now=True)
        self.bar.close()
        done_now = sum(1 for r in self.records.values() if is_done(r))
        error.saved = (
            f"{done_now} of {len(self.unique)} runs saved under {runs_dir(self.directory)}"
        )

    def _settle(self, run: Run, record: dict | None) -> bool:
        """Take a record on disk as the run's result if it is one: finished, or
        failed in another process during this sweep (not the failure found at start)."""
        if record is None or not (is_done(record) or _token(record) != self.found[run.id]):
            return False
        self.records[run.id] = record
        self.shared += 1
        self.bar.update(1)
        return True

    def _take(self, run: Run) -> bool | None:
        """True if ``run`` is this process's to compute now (claimed), False if
        another process finished it, None if another live process has it."""
        if self._settle(run, check_record(self.directory, run)[0]):
            return False
        ours, previous = self.claims.claim(run.id)
        if not ours:
            return None
        record, problem = check_record(self.directory, run)  # finished before our claim?
        if self._settle(run, record):
            self.claims.release(run.id)
            return False
        if previous is not None:
            self.note(
                f"run {run.id} {run.label}: took over the stale claim of {previous.describe()}"
            )
        if problem is not None:
            self.note(f"run {run.id} {run.label}: {problem}; recomputing it")
        return True

    def _finish(self, record: dict) -> None:
        rid = record["id"]
        run = self.unique[rid]
        if self.claims.lost(rid):
            # Our claim was taken over (we were silent too long): keep the taker's
            # result if it is already there.
            theirs, _ = check_record(self.directory, run)
            if is_done(theirs):
                self.records[rid] = theirs
                self.shared += 1
                self.claims.release(rid)
                self.bar.update(1)
                return
        self.records[rid] = _save(self.directory, record, self.claims.owner_of(rid))
        self.claims.release(rid)
        self.computed += 1
        if record["status"] == STATUS_FAILED:
            self.failed += 1
            if not self.quiet:
                self.note(f"run {rid} {record['label']} failed: {record['error']}")
        self.bar.update(1)
