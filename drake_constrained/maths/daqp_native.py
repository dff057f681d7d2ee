"""daqp's C interface called from numba: ``daqp.solve`` without Python per solve.

The ``daqp`` wheel's extension module exports daqp's C functions (``nm -D``:
``daqp_quadprog``, ``setup_daqp_main``, ``daqp_solve``, ...). Loaded into LLVM's
symbol table (:func:`llvmlite.binding.load_library_permanently`), they are
numba ``ExternalFunction``\\ s: compiled code calls them by name, so kernels that
do are cached like any other (``cache=True``), and a process resolves the names
when it loads them.

:func:`quadprog` does what ``daqp.solve(H, f, A, bupper, blower, sense,
primal_tol=..., primal_start=...)`` of daqp 0.11.0 does (its ``daqp.pyx``): with
no primal start one ``daqp_quadprog``; with one, the active set read off the
start (``daqp_primal_init_active`` on a copy of ``sense``), a zeroed workspace
set up with the same flags, the start installed as the primal iterate, and
``daqp_solve``. The same C calls on the same arrays give the same numbers, bit
for bit (tests/test_daqp_native.py compares against ``daqp.solve``).

The C structs (``DAQPProblem``, ``DAQPSettings``, ``DAQPResult``, the
workspace's ``settings`` field) are filled by offset, and those offsets are
daqp 0.11.0's (``csrc/include/types.h``, ``api.h`` of its sdist, compiled with
its ``-DPROFILING``: sizes 80, 136, 64 and 328 bytes). Another daqp version may
lay them out differently, so :data:`AVAILABLE` is false for any other version
and the callers keep ``daqp.solve``.
"""

from __future__ import annotations

import importlib.metadata

import daqp
import numpy as np
from numba import njit, types

#: The daqp release whose struct layouts this module writes.
LAYOUT_VERSION = "0.11.0"


def _load() -> bool:
    try:
        if importlib.metadata.version("daqp") != LAYOUT_VERSION:
            return False
        import llvmlite.binding as llvm

        llvm.load_library_permanently(daqp.__file__)
    except Exception:  # no metadata, a static build, no symbols: keep daqp.solve
        return False
    return True


#: Whether :func:`quadprog` may be called (daqp 0.11.0 with its C symbols).
AVAILABLE = _load()

_void_p = types.voidptr
_daqp_quadprog = types.ExternalFunction("daqp_quadprog", types.void(_void_p, _void_p, _void_p))
_daqp_primal_init_active = types.ExternalFunction(
    "daqp_primal_init_active", types.void(_void_p, _void_p)
)
_setup_daqp_main = types.ExternalFunction(
    "setup_daqp_main", types.intc(_void_p, _void_p, _void_p, types.intc)
)
_daqp_set_primal_start = types.ExternalFunction(
    "daqp_set_primal_start", types.void(_void_p, _void_p)
)
_daqp_solve = types.ExternalFunction("daqp_solve", types.void(_void_p, _void_p))
_free_daqp_workspace = types.ExternalFunction("free_daqp_workspace", types.void(_void_p))
_free_daqp_ldp = types.ExternalFunction("free_daqp_ldp", types.void(_void_p))

#: DAQP_UPDATE_unconstrained | DAQP_UPDATE_eliminate: daqp.solve's setup flags.
_SETUP_FLAGS = 64 | 128
#: Sizes of the structs in 8-byte words (DAQPProblem 80, DAQPResult 64 and the
#: workspace 328 bytes), and the workspace's ``settings`` pointer (byte 224).
_PROBLEM_WORDS, _RESULT_WORDS, _WORKSPACE_WORDS = 10, 8, 41
_WORKSPACE_SETTINGS_WORD = 28

#: daqp.solve's keyword defaults in DAQPSettings' order (daqp 0.11.0):
#: name, C type, value.
_SETTINGS = (
    ("primal_tol", "d", 1e-6),
    ("dual_tol", "d", 1e-12),
    ("zero_tol", "d", 1e-11),
    ("pivot_tol", "d", 1e-8),
    ("progress_tol", "d", 1e-14),
    ("cycle_tol", "i", 10),
    ("iter_limit", "i", 10000),
    ("fval_bound", "d", 1e30),
    ("eps_prox", "d", -1e-6),
    ("eta_prox", "d", -1.0),
    ("rho_soft", "d", 1e-6),
    ("rel_subopt", "d", 0.0),
    ("abs_subopt", "d", 0.0),
    ("sing_tol", "d", 3.7e-11),
    ("refactor_tol", "d", 1e-9),
    ("time_limit", "d", 0.0),
    ("w_soft", "d", 0.0),
    ("eq_reduction", "i", 0),
    ("presolve", "i", 1),
)


def settings(primal_tol: float) -> np.ndarray:
    """A DAQPSettings struct (136 bytes, as 17 int64 words) with daqp.solve's
    defaults and ``primal_tol``."""
    words = np.zeros(17, dtype=np.int64)
    raw = words.view(np.uint8)
    offset = 0
    for name, kind, value in _SETTINGS:
        if kind == "i":
            raw[offset : offset + 4] = np.array([value], dtype=np.int32).view(np.uint8)
            offset += 4
        else:
            offset = (offset + 7) // 8 * 8
            value = primal_tol if name == "primal_tol" else value
            raw[offset : offset + 8] = np.array([value], dtype=np.float64).view(np.uint8)
            offset += 8
    assert offset == 136
    return words


class DaqpBuffers:
    """The structs and scratch of one caller's :func:`quadprog` calls, for
    programs of ``n`` variables and ``m`` bounds (box and rows), made once."""

    def __init__(self, n: int, m: int, primal_tol: float):
        #: The solution x (n) and the multipliers lam (m) of the last call.
        self.x, self.lam = np.empty(n), np.empty(m)
        #: The buffers in the order :func:`quadprog` takes them, after its start flag.
        self.arguments = (
            np.zeros(_PROBLEM_WORDS, dtype=np.int64),  # daqp's problem struct
            settings(primal_tol),
            np.zeros(_RESULT_WORDS, dtype=np.int64),  # its result struct
            np.zeros(_WORKSPACE_WORDS, dtype=np.int64),  # its workspace struct
            np.zeros(m, dtype=np.int32),  # the senses of a warm start
            np.zeros(1),  # its setup time
            self.x,
            self.lam,
        )


@njit(cache=True)
def quadprog(
    H,
    f,
    A,
    bupper,
    blower,
    sense,
    primal_start,
    warm,
    problem,
    settings,
    result,
    workspace,
    sense_copy,
    setup_time,
    x,
    lam,
):
    """daqp.solve(H, f, A, bupper, blower, sense, primal_tol, primal_start) into
    x (n) and lam (m); returns daqp's exit flag. ``warm``: use ``primal_start``
    (else it is ignored, as ``primal_start=None``). The arrays must be
    C-contiguous float64 (``sense`` int32), as daqp.solve's memoryviews are, and
    the buffers a :class:`DaqpBuffers`' (``problem`` ... ``setup_time``)."""
    n, m = A.shape[1], bupper.size
    header = problem.view(np.int32)
    header[0] = n
    header[1] = m
    header[2] = m - A.shape[0]  # the simple bounds come first
    problem[2] = H.ctypes.data
    problem[3] = f.ctypes.data
    problem[4] = A.ctypes.data
    problem[5] = bupper.ctypes.data
    problem[6] = blower.ctypes.data
    problem[7] = sense.ctypes.data
    problem[8] = 0  # no break points
    header[18] = 0  # nh
    header[19] = 0  # a QP, not an AVI
    result[0] = x.ctypes.data
    result[1] = lam.ctypes.data
    for i in range(2, result.size):
        result[i] = 0
    if not warm:
        _daqp_quadprog(result.ctypes, problem.ctypes, settings.ctypes)
    else:
        for i in range(m):
            sense_copy[i] = sense[i]
        problem[7] = sense_copy.ctypes.data
        _daqp_primal_init_active(problem.ctypes, primal_start.ctypes)
        for i in range(workspace.size):
            workspace[i] = 0
        workspace[_WORKSPACE_SETTINGS_WORD] = settings.ctypes.data
        setup_time[0] = 0.0
        flag = _setup_daqp_main(problem.ctypes, workspace.ctypes, setup_time.ctypes, _SETUP_FLAGS)
        result.view(np.int32)[8] = flag
        if flag >= 0:
            _daqp_set_primal_start(workspace.ctypes, primal_start.ctypes)
            _daqp_solve(result.ctypes, workspace.ctypes)
        workspace[_WORKSPACE_SETTINGS_WORD] = 0  # settings are ours, not daqp's to free
        _free_daqp_workspace(workspace.ctypes)
        _free_daqp_ldp(workspace.ctypes)
    return result.view(np.int32)[8]


def solve(
    H, f, A, bupper, blower, sense, buffers: DaqpBuffers, primal_start=None
) -> tuple[np.ndarray, int, np.ndarray]:
    """(x, exit flag, lam) of :func:`quadprog` from Python (tests, references);
    x and lam are the buffers' (overwritten by the next call)."""
    warm = primal_start is not None
    start = np.ascontiguousarray(primal_start, dtype=float) if warm else buffers.x
    code = quadprog(
        H,
        f,
        A,
        bupper,
        blower,
        sense,
        start,
        warm,
        *buffers.arguments,
    )
    return buffers.x, int(code), buffers.lam
