"""The workers' warm-up: the compiled kernels of each kind of run compiled (or
loaded) once before a local sweep's first run, the kinds in parts for the workers
to warm at once (:func:`split_settings`), and the stamp that says they are in
numba's cache (why: :mod:`~drake_constrained.studies.sweep`'s docstring,
"Compiled kernels")."""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from drake_constrained.scenario_data import from_dict, to_dict
from drake_constrained.studies.execution import worker_arm
from drake_constrained.studies.records import Run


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


def warm_up(settings: list[dict], stamp: Path | None = None) -> bool:
    """Two control steps of each scenario (in a worker, before its first run);
    whether all went through (then ``stamp`` is written: :func:`warm_stamp`)."""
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
                arm=worker_arm(scenario.robot),
            )
        except Exception:  # never fails the worker: the run itself says what is wrong
            ok = False
    if ok:
        leave_stamp(stamp)
    return ok


def leave_stamp(stamp: Path | None) -> None:
    """Write ``stamp`` (:func:`warm_stamp`), if there is one and it can be written."""
    if stamp is None:
        return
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


#: What each kind's kernels cost to compile on an empty cache, by controller kind
#: and internal loop, with those of :data:`COMMON` (~22 s, every kind's) and of the
#: kinds before it in its family (:data:`FAMILIES`) compiled already [s of numba's
#: compile events, ``benchmarks/compile_profile.py --isolated`` on the slow machine
#: of benchmarks/README.md's i28w section]: the warm-up's parts are ordered by it.
#: A kind not listed costs :data:`UNKNOWN_COST_S`.
COMPILE_COST_S = {
    ("kinematic", "ideal"): 18.0,
    ("kinematic", "dynamic"): 1.0,  # after the ideal loop's, of which it has all
    ("sqp", "ideal"): 45.0,
    ("sqp", "dynamic"): 10.0,
    ("qp", "ideal"): 30.0,
    ("qp", "dynamic"): 10.0,
}

#: The cost of a kind :data:`COMPILE_COST_S` does not list [s].
UNKNOWN_COST_S = 10.0

#: Controller kinds whose kernels are mostly the same: warmed in one part, by one
#: worker (in two at once, the shared kernels would compile twice).
FAMILIES = {
    "kinematic": "kinematic",
    "sqp": "sqp",
    "qp": "qp",
    "diffik": "common",
    "diffik-constrained": "common",
}

#: The family whose kernels every kind compiles too (the chain's kinematics, both
#: indices, the run's series of them: 22-25 s of diffik's 25 s alone are every other
#: kind's): its part goes first, alone (:func:`common_first`), so that the others
#: do not compile those kernels in each worker at once.
COMMON = "common"


def _cost(one: dict) -> float:
    key = (one["controller"]["kind"], one["internal_loop"]["kind"])
    return COMPILE_COST_S.get(key, UNKNOWN_COST_S)


def _family(one: dict, i: int) -> object:
    kind = one["controller"]["kind"]
    return FAMILIES.get(kind, (kind, i))


def split_settings(settings: list[dict]) -> list[list[dict]]:
    """``settings`` (:func:`warm_up_settings`) in parts for the pool's workers to
    take one at a time (:class:`~drake_constrained.studies.pool_worker.SharedWarmUp`):
    one part per family of controller kinds (:data:`FAMILIES`; every other kind a
    part of its own), each kind in exactly one, in a part in ``settings``' order.
    :data:`COMMON`'s part first, then the most costly first
    (:data:`COMPILE_COST_S`: the longest start while the others are free, the
    cheap ones fill in after): workers taking parts as they end balance the
    compile between them."""
    parts: dict[object, list[dict]] = {}
    for i, one in enumerate(settings):
        parts.setdefault(_family(one, i), []).append(one)
    common = parts.pop(COMMON, None)
    rest = sorted(parts.values(), key=lambda part: -sum(_cost(one) for one in part))
    return [common, *rest] if common else rest


def common_first(parts: list[list[dict]]) -> bool:
    """Whether ``parts``' first is :data:`COMMON`'s, to be warmed before the others."""
    return bool(parts) and len(parts) > 1 and _family(parts[0][0], 0) == COMMON


def warm_up_settings(runs: Sequence[Run]) -> list[dict]:
    """The settings of one run of each kind of ``runs`` that needs compiled kernels
    (runs with their own ``compute`` are left out: the horizon optimum's kernels
    are the SQP's)."""
    kinds: dict[tuple, dict] = {}
    for run in runs:
        if run.compute is None:
            kinds.setdefault(_kernel_key(run), to_dict(run.scenario))
    return list(kinds.values())
