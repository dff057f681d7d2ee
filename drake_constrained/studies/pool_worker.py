"""The start of a sweep's local worker process (the process pool's initializer).

Kept free of heavy imports (numpy, Drake): unpickling the initializer imports this
module first, and the protection below must be in place before the seconds the
worker spends importing the rest, or a coordinator dying then would leave it
running.
"""

from __future__ import annotations

import atexit
import os
import signal
import sys

#: Signals a pool worker leaves to its coordinator (a Ctrl-C, a batch scheduler's
#: SIGTERM to the whole job, a closed terminal): the coordinator stops the workers.
COORDINATOR_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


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


def init(robot_spec, warm=None) -> None:
    """Leave the signals to the coordinator, die with it, then load the arm once.

    ``warm``: ``(lock, done, settings, stamp)`` (a lock and a flag shared by the
    pool's workers, the settings of one run of each kind, the stamp to leave): the
    first worker to take the lock compiles (or loads) the kernels of each kind while
    the others wait for it, then load them from the cache
    (:func:`~drake_constrained.studies.warm_up.warm_up`).
    """
    for name in COORDINATOR_SIGNALS:
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    die_with_parent()
    exit_fast()
    from drake_constrained.studies.execution import worker_arm
    from drake_constrained.studies.warm_up import warm_up

    worker_arm(robot_spec)
    if warm is not None:
        lock, done, settings, stamp = warm
        with lock:
            if not done.value:
                warm_up(settings, stamp)
                done.value = 1
