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
compile the same kernels when their first runs need them (~40-60 s of CPU each for
the kinematic law's and the SQP's on the slow machine). The workers of a local
sweep of several therefore share a warm-up before their first runs
(:class:`~drake_constrained.studies.pool_worker.SharedWarmUp`): the kinds of pending
run in parts, one per family of controller kinds, the most costly first
(:func:`~drake_constrained.studies.warm_up.split_settings`); each worker takes the
next part nobody has taken and runs two control steps of each of its kinds
(:func:`warm_up`), so that the parts compile at once, one per core, and all wait
until every part has ended, then load the kernels of the others' parts from the
cache (~0.4 s). A warm-up that went through leaves a stamp in numba's cache
(:func:`warm_stamp`: named after the package's sources, numba, Python, the CPU and
the kinds warmed); while it is there the workers skip the warm-up and start at once
(a stamp that lies costs time, not results: both workers would compile).

How a run is computed: :func:`~drake_constrained.simulation.simulate` of its
scenario, unless the run names its own ``compute`` function (``Run.compute``: a
module-level callable ``(scenario, arm, label) -> result``, e.g. the horizon optimum
of :func:`~drake_constrained.studies.front.make_optimal_run`); a result has the
``summary`` and the arrays of a :class:`~drake_constrained.simulation.SimulationResult`.
"""

from __future__ import annotations

import concurrent.futures as cf
import sys
import time
from collections import deque
from collections.abc import Callable, Collection, Sequence
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import NamedTuple

from drake_constrained.errors import (
    DrakeConstrainedError,
    OutputError,
    SchedulerLost,
)
from drake_constrained.results import (
    as_stored,
    file_sha256,
    json_sha256,
    write_json,
    write_npz,
)
from drake_constrained.scenario_data import to_dict
from drake_constrained.studies.claims import DEFAULT_STALE_AFTER_S, Claims
from drake_constrained.studies.execution import execute
from drake_constrained.studies.executors import Executors
from drake_constrained.studies.records import (
    STATUS_FAILED,
    Run,
    arrays_path,
    check_record,
    is_done,
    record_path,
    runs_dir,
)
from drake_constrained.studies.warm_up import warm_stamp, warm_up_settings

#: How often a process waiting for runs claimed by others looks again [s].
POLL_S = 0.5

#: How long to wait for the other runs of a broken pool to settle [s].
BROKEN_POOL_GRACE_S = 30.0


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


# --- coordinator side --------------------------------------------------------------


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
    on_record: Callable[[str, dict], None] | None = None,
    keep_logs: Collection[str] = (),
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
        on_record: called with each run's id and record as soon as it is settled
            (found done at the start, computed here or by another process), in
            the coordinating process, so that a caller can use a group of runs
            as soon as the last of them is in.
        keep_logs: ids of runs whose record, when computed here, comes to
            ``on_record`` with the run's ``t`` and ``theta`` at every sample under
            ``_logs`` (:func:`~drake_constrained.studies.execution.execute`; e.g. a
            replay from the run's own logs). Never saved nor in the returned records.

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
    if on_record is not None:
        for rid, record in list(records.items()):
            on_record(rid, record)
    if not pending:
        return SweepOutcome(records, reused, 0, 0, time.perf_counter() - start)

    claims = Claims(directory, stale_after)
    robot_specs = {run.scenario.robot for run in pending}
    warm = None
    if scheduler is None and len(pending) > 1:
        stamp = warm_stamp(pending)
        if stamp is None or not stamp.exists():
            warm = (warm_up_settings(pending), stamp)
    executors = Executors(workers, scheduler, next(iter(robot_specs)), warm)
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
        on_record=on_record,
        keep_logs=keep_logs,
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
        executors: Executors,
        bar,
        *,
        quiet: bool,
        description: str,
        on_start: Callable[[], None] | None = None,
        on_record: Callable[[str, dict], None] | None = None,
        keep_logs: Collection[str] = (),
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
        self.on_record = on_record
        self.keep_logs = frozenset(keep_logs)

    def _settled(self, rid: str, record: dict, logs: dict | None = None) -> None:
        """``record`` is the run's result in this sweep (``logs``: its ``_logs``,
        for ``on_record`` only)."""
        self.records[rid] = record
        if self.on_record is not None:
            self.on_record(rid, record if logs is None else {**record, "_logs": logs})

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
        logs = (True,) if run.id in self.keep_logs else ()
        future = self.executor.submit(
            execute, run.id, to_dict(run.scenario), run.label, run.compute, *logs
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
        self._settled(run.id, record)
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
        logs = record.pop("_logs", None)  # never saved
        run = self.unique[rid]
        if self.claims.lost(rid):
            # Our claim was taken over (we were silent too long): keep the taker's
            # result if it is already there.
            theirs, _ = check_record(self.directory, run)
            if is_done(theirs):
                self._settled(rid, theirs)
                self.shared += 1
                self.claims.release(rid)
                self.bar.update(1)
                return
        self._settled(rid, _save(self.directory, record, self.claims.owner_of(rid)), logs)
        self.claims.release(rid)
        self.computed += 1
        if record["status"] == STATUS_FAILED:
            self.failed += 1
            if not self.quiet:
                self.note(f"run {rid} {record['label']} failed: {record['error']}")
        self.bar.update(1)
