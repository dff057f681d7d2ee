"""The start of a sweep's local worker process (the process pool's initializer).

Kept free of heavy imports (numpy, Drake): unpickling the initializer imports this
module first, and the protection below must be in place before the seconds the
worker spends importing the rest, or a coordinator dying then would leave it
running.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import sys
import time

#: Signals a pool worker leaves to its coordinator (a Ctrl-C, a batch scheduler's
#: SIGTERM to the whole job, a closed terminal): the coordinator stops the workers.
COORDINATOR_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")

#: How often a worker done with its part of the warm-up looks at the others' [s].
WAIT_S = 0.05


def die_with_parent() -> None:
    """On Linux, have the kernel SIGKILL this process when its parent dies (even by
    SIGKILL): a pool worker never outlives its coordinator."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the call: nobody will kill us
        os._exit(1)


def _exit_now() -> None:
    os._exit(0)


def exit_fast() -> None:
    """Skip the interpreter's teardown when this pool process ends (~0.3-0.5 s of
    CPU with Drake, numba and matplotlib loaded, on the reproduction's critical
    path for its helper process): at the first exit handler, stdout and stderr
    flushed, the process ends at once. By then the pool's worker loop has returned
    (its last result sent: the pool reads no exit code of its processes) and
    multiprocessing has run its own exit function (``_bootstrap``'s ``finally``);
    nothing of a pool process is left to write."""

    def flush_and_exit() -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError, AttributeError):
                pass
        _exit_now()

    # atexit runs the last registered first: this one before any registered earlier.
    atexit.register(flush_and_exit)


class SharedWarmUp:
    """The warm-up of a local pool's workers, shared between them: ``parts`` (lists
    of settings: :func:`~drake_constrained.studies.warm_up.split_settings`), whether
    the first is to end before any other starts (``first_alone``: its kernels are
    every part's, :func:`~drake_constrained.studies.warm_up.common_first`), locks
    and four counters shared by the workers (made by the coordinator in
    ``context``, passed to each worker at its start).

    Each worker takes the next part nobody has taken, warms it
    (:func:`~drake_constrained.studies.warm_up.warm_up`: compiles or loads its
    kernels), and so on until none is left, then waits until every part has ended
    (a run started earlier would compile a kind another worker is compiling, a
    second time): the parts compile at once, one per worker, however many workers
    the pool starts. The last part to end leaves ``stamp`` if every part went
    through. A renewed pool (a worker died, maybe in its part, which then never
    ends) abandons what is left (:meth:`abandon`): its workers start at once and
    compile where a run needs to.
    """

    def __init__(self, context, parts: list[list[dict]], stamp, first_alone: bool = False):
        self.parts = parts
        self.stamp = stamp
        self.first_alone = first_alone
        self.lock = context.Lock()
        #: Held while a worker writes a kernel to numba's cache (:func:`saving_under`).
        self.saving = context.Lock()
        # [parts taken, parts ended, parts that did not go through, abandoned]
        self.counts = context.Array("i", 4, lock=False)

    def done(self) -> bool:
        """Whether the warm-up is over: every part ended, or abandoned."""
        return self.counts[1] >= len(self.parts) or bool(self.counts[3])

    def abandon(self) -> None:
        """In the coordinator, before a pool is renewed (its workers all gone)."""
        self.counts[3] = 1

    def run(self) -> None:
        """In a worker: warm the parts left, one at a time, then wait for the others."""
        with saving_under(self.saving):
            self._warm_parts()
        while not self.done():
            time.sleep(WAIT_S)

    def _warm_parts(self) -> None:
        from drake_constrained.studies.warm_up import leave_stamp, warm_up

        while True:
            with self.lock:
                part = self.counts[0]
                if part >= len(self.parts) or self.counts[3]:
                    break
                # The first part's kernels are every part's: wait until they are in.
                held = part > 0 and self.first_alone and not self.counts[1]
                if not held:
                    self.counts[0] += 1
            if held:
                time.sleep(WAIT_S)
                continue
            ok = warm_up(self.parts[part])
            with self.lock:
                self.counts[1] += 1
                self.counts[2] += not ok
                if self.counts[1] == len(self.parts) and not self.counts[2]:
                    leave_stamp(self.stamp)


@contextlib.contextmanager
def saving_under(lock):
    """numba's writes of a kernel to its on-disk cache made under ``lock`` (shared
    by the pool's workers). A write reads the kernel's index, adds its signature
    under the first free data file's name, and writes both back, with no lock of
    its own: two workers writing signatures of one kernel at once (a kernel both
    their parts compile) could each take the same name, one index then naming
    the other's machine code."""
    from numba.core import caching

    save = caching.IndexDataCacheFile.save

    def locked(cache_file, key, data):
        with lock:
            save(cache_file, key, data)

    caching.IndexDataCacheFile.save = locked
    try:
        yield
    finally:
        caching.IndexDataCacheFile.save = save


def init(robot_spec, warm: SharedWarmUp | None = None) -> None:
    """Leave the signals to the coordinator, die with it, then load the arm once
    and take the workers' warm-up's share of this worker (:class:`SharedWarmUp`)."""
    for name in COORDINATOR_SIGNALS:
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    die_with_parent()
    exit_fast()
    from drake_constrained.studies.execution import worker_arm

    worker_arm(robot_spec)
    if warm is not None:
        warm.run()
