"""The start of a sweep's local worker process (the process pool's initializer).

Kept free of heavy imports (numpy, Drake): unpickling the initializer imports this
module first, and the protection below must be in place before the seconds the
worker spends importing the rest, or a coordinator dying then would leave it
running.
"""

from __future__ import annotations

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
    from drake_constrained.studies.execution import worker_arm
    from drake_constrained.studies.warm_up import warm_up

    worker_arm(robot_spec)
    if warm is not None:
        lock, done, settings, stamp = warm
        with lock:
            if not done.value:
                warm_up(settings, stamp)
                done.value = 1
