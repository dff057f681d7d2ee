"""The executor a sweep submits its runs to: a local process pool of spawned
workers (:mod:`~drake_constrained.studies.pool_worker`) or a dask cluster's,
made again after a worker died, stopped at once on a stop."""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
from pathlib import Path

from drake_constrained.errors import ValidationError
from drake_constrained.studies import pool_worker
from drake_constrained.studies.warm_up import common_first, split_settings

#: How long to try to reach a dask scheduler [s].
SCHEDULER_TIMEOUT_S = 15.0


class Executors:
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
        #: The local workers' warm-up (pool_worker.SharedWarmUp), ``warm``'s
        #: (settings, stamp) split between the workers.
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
                settings, stamp = warm
                parts = split_settings(settings)
                self.warm_state = pool_worker.SharedWarmUp(
                    multiprocessing.get_context("spawn"), parts, stamp, common_first(parts)
                )
        self.executor = None
        self.made = False

    def kernels_warm(self) -> bool:
        """Whether the workers' warm-up is over (or there is none)."""
        return self.warm_state is None or self.warm_state.done()

    def new(self):
        if self.client is not None:
            self.executor = self.client.get_executor(pure=False)
        else:
            if self.made and self.warm_state is not None:
                self.warm_state.abandon()  # a renewed pool: see SharedWarmUp
            self.made = True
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
