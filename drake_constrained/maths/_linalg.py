"""Small dense linear algebra without numpy's per-call overhead.

``np.linalg.svd`` costs ~10 us on a 3 x 7 matrix, nearly all of it argument
handling; LAPACK's ``dgesdd`` (the routine numpy calls) takes ~3 us. The
per-step controllers evaluate several such decompositions per solver iterate,
so the indices and the constraint call these instead. Results are numpy's: same
routine, and a failure falls back to numpy, which raises ``LinAlgError``.

In compiled code, :func:`gesdd` is numba's ``np.linalg.svd`` without its
per-call workspace query and its two mallocs: the same ``dgesdd`` (SciPy's, the
one numba calls), the same arguments, the workspace size the query returns
asked once per shape and kept.
"""

from __future__ import annotations

import sys

import llvmlite.binding as llvm
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.core.extending import get_cython_function_address, intrinsic
from scipy.linalg.lapack import dgelsd, dgelsd_lwork, dgesdd

#: skew(z) = z . EPSILON_SKEW reshaped: skew(z)[x, y] = sum_m eps[x, m, y] z_m.
_EPS = np.zeros((3, 3, 3))
for _x, _m, _y, _sign in (
    (0, 1, 2, 1),
    (1, 2, 0, 1),
    (2, 0, 1, 1),
    (0, 2, 1, -1),
    (2, 1, 0, -1),
    (1, 0, 2, -1),
):
    _EPS[_x, _m, _y] = _sign
#: (3, 9): row m holds skew(e_m) flattened, so (z^T @ SKEW_BASIS) is skew(z) flat.
SKEW_BASIS = np.ascontiguousarray(_EPS.transpose(1, 0, 2).reshape(3, 9))


def svd(J: np.ndarray, full_matrices: bool = False):
    """(U, sigma, Vt) of a real matrix, as ``np.linalg.svd`` returns them."""
    U, sigma, Vt, info = dgesdd(J, compute_uv=1, full_matrices=int(full_matrices))
    if info != 0:
        return np.linalg.svd(J, full_matrices=full_matrices)
    return U, sigma, Vt


def singular_values(J: np.ndarray) -> np.ndarray:
    """sigma of a real matrix, descending, as ``np.linalg.svd(compute_uv=False)``."""
    _, sigma, _, info = dgesdd(J, compute_uv=0)
    if info != 0:
        return np.linalg.svd(J, compute_uv=False)
    return sigma


def pinv(J: np.ndarray) -> np.ndarray:
    """``np.linalg.pinv(J)`` (its default cutoff, 1e-15 of the largest singular
    value) on :func:`svd`: numpy's own steps after the decomposition, so the same
    numbers (checked on 30,000 random matrices of the laws' shapes) in about half
    the time."""
    U, sigma, Vt = svd(J)
    large = sigma > 1e-15 * sigma.max()
    sigma = np.divide(1.0, sigma, where=large, out=sigma)
    sigma[~large] = 0
    return Vt.T @ (sigma[:, None] * U.T)


#: np.finfo(float).eps (np.finfo costs microseconds a call).
_DOUBLE_EPS = float(np.finfo(float).eps)

#: (rows, columns) -> dgelsd's (lwork, liwork), from its workspace query.
_LSTSQ_WORK: dict[tuple[int, int], tuple[int, int]] = {}


def lstsq(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.lstsq(A, b, rcond=None)[0]`` for a vector ``b``: LAPACK's
    ``dgelsd`` (numpy's routine) with numpy's cutoff and the optimal workspace
    numpy asks for, so the same numbers; a failure falls back to numpy."""
    m, n = A.shape
    rcond = _DOUBLE_EPS * max(m, n)
    work = _LSTSQ_WORK.get((m, n))
    if work is None:
        lwork, liwork, info = dgelsd_lwork(m, n, 1, rcond)
        if info != 0:
            return np.linalg.lstsq(A, b, rcond=None)[0]
        work = _LSTSQ_WORK[(m, n)] = (int(lwork), int(liwork))
    B = np.zeros((max(m, n), 1))
    B[:m, 0] = b
    x, _, _, info = dgelsd(A, B, work[0], work[1], cond=rcond)
    if info != 0:
        return np.linalg.lstsq(A, b, rcond=None)[0]
    return x[:n, 0]


def skew_stack(z: np.ndarray) -> np.ndarray:
    """(c, 3, 3) stack of [z_a]x for the columns z_a of a (3, c) array."""
    return (z.T @ SKEW_BASIS).reshape(-1, 3, 3)


# --- dgesdd from compiled code ------------------------------------------------
#
# numba's np.linalg.svd (numba/np/linalg.py, numba/_lapack.c numba_ez_rgesdd) copies
# the matrix to Fortran order, allocates U^T, sigma, V (C order: U and Vt in
# Fortran order), then calls dgesdd twice: a workspace query (lwork = -1) and the
# decomposition with lwork = the query's answer (truncated to an int) and
# 8 min(m, n) ints of iwork, both malloc'ed and freed. :func:`gesdd` passes the same
# routine the same arguments; only the query is made once per (m, n) and the
# scratch is one array of each kind.

#: The symbol compiled code calls: SciPy's ``cython_lapack.dgesdd``, the function
#: numba's own svd calls. A symbol (not a ctypes pointer, which numba bakes into
#: the code as an address) keeps the kernels cacheable; it is registered at import,
#: before any kernel of this package is loaded from the cache.
_DGESDD = "drake_constrained_dgesdd"
llvm.add_symbol(_DGESDD, get_cython_function_address("scipy.linalg.cython_lapack", "dgesdd"))


def _scipy_lapack_is_ilp64() -> bool:
    """Whether SciPy's cython_lapack takes 64-bit ints (numba's own test, in
    numba/np/linalg.py: such a SciPy records it in its build config)."""
    try:
        from scipy.__config__ import CONFIG

        return bool(CONFIG["Build Dependencies"]["blas"]["cython blas ilp64"])
    except (ImportError, KeyError, TypeError):
        return False


if _scipy_lapack_is_ilp64():  # gesdd passes int32s (as numba's wrappers, which refuse too)
    raise ImportError("drake_constrained needs SciPy's LP64 (32-bit int) cython_lapack")

# void dgesdd(char *jobz, int *m, int *n, double *a, int *lda, double *s, double *u,
#             int *ldu, double *vt, int *ldvt, double *work, int *lwork, int *iwork,
#             int *info): LP64 ints, as numba's wrappers (which refuse an ILP64 SciPy).
_dgesdd = types.ExternalFunction(_DGESDD, types.void(*([types.voidptr] * 14)))

#: Kept workspace sizes for m < _KEPT_ROWS and n < _KEPT_COLUMNS (0: not queried yet).
_KEPT_ROWS, _KEPT_COLUMNS = 8, 64

#: Positions in gesdd's int32 scratch (iwork follows).
_M, _N, _LDA, _LDU, _LDVT, _LWORK, _INFO, _JOBZ, _IWORK = range(9)


@intrinsic
def _address(typingctx, array, index):
    """void* to element ``index`` of a C-contiguous array (its flat buffer)."""
    signature = types.voidptr(array, index)

    def codegen(context, builder, sig, args):
        view = context.make_array(sig.args[0])(context, builder, args[0])
        pointer = builder.gep(view.data, [args[1]])
        return builder.bitcast(pointer, cgutils.voidptr_t)

    return signature, codegen


@intrinsic
def _kept_lwork_table(typingctx):
    """int32* to this module's table of kept workspace sizes, an LLVM global
    (zero at load, per compiled library: each kernel queries once per shape). Not
    a numpy global, which numba would freeze into a constant."""
    signature = types.CPointer(types.int32)()

    def codegen(context, builder, sig, args):
        table_type = ir.ArrayType(ir.IntType(32), _KEPT_ROWS * _KEPT_COLUMNS)
        module = builder.module
        table = module.globals.get("drake_constrained_gesdd_lwork")
        if table is None:
            table = ir.GlobalVariable(module, table_type, "drake_constrained_gesdd_lwork")
            table.linkage = "internal"
            table.initializer = ir.Constant(table_type, None)
        return builder.bitcast(table, ir.IntType(32).as_pointer())

    return signature, codegen


#: jobz = 'S' (U and Vt of r = min(m, n) vectors) as the int32 whose first byte is
#: 'S': gesdd passes that element's address as the char*.
_JOBZ_S = int.from_bytes(b"S\0\0\0", sys.byteorder)


@njit(cache=True)
def _finite(J):
    """Whether every entry of J is finite (numba's svd refuses the others)."""
    for i in range(J.shape[0]):
        for j in range(J.shape[1]):
            if not np.isfinite(J[i, j]):
                return False
    return True


@njit(cache=True)
def _call(ints, a, s, u, vt, work):
    """One dgesdd on the buffers, its arguments read from ``ints``."""
    _dgesdd(
        _address(ints, _JOBZ),
        _address(ints, _M),
        _address(ints, _N),
        _address(a, 0),
        _address(ints, _LDA),
        _address(s, 0),
        _address(u, 0),
        _address(ints, _LDU),
        _address(vt, 0),
        _address(ints, _LDVT),
        _address(work, 0),
        _address(ints, _LWORK),
        _address(ints, _IWORK),
        _address(ints, _INFO),
    )


@njit(cache=True)
def _decompose(J, a, u, s, vt, ints, spare):
    """dgesdd of J (m, n) as numba's svd makes it, on the caller's buffers: ``a``
    (n, m), ``u`` (r, m), ``s`` (r,), ``vt`` (n, r) (C order: J, U, Vt in Fortran
    order), ``ints`` (int32, >= 9 + 8 r), ``spare`` the workspace if it holds
    lwork doubles (else one is allocated). Returns dgesdd's info (or -1 for a
    failed query)."""
    m, n = J.shape
    r = min(m, n)
    ints[_M], ints[_N], ints[_LDA], ints[_LDU], ints[_LDVT] = m, n, m, m, r
    ints[_INFO] = 0
    ints[_JOBZ] = _JOBZ_S
    for i in range(m):
        for j in range(n):
            a[j, i] = J[i, j]
    kept = m < _KEPT_ROWS and n < _KEPT_COLUMNS
    table = _kept_lwork_table()
    lwork = table[m * _KEPT_COLUMNS + n] if kept else 0
    if lwork <= 0:
        query = np.empty(1)
        ints[_LWORK] = -1
        _call(ints, a, s, u, vt, query)
        if ints[_INFO] != 0:
            return -1
        lwork = np.int32(query[0])  # numba's cast: (F_INT) of the double
        if kept:
            table[m * _KEPT_COLUMNS + n] = lwork
    work = spare if spare.size >= lwork else np.empty(lwork)
    ints[_LWORK] = lwork
    _call(ints, a, s, u, vt, work)
    return ints[_INFO]


@njit(cache=True)
def gesdd(J):
    """(U (m, r), sigma (r,), Vt (r, n)), r = min(m, n), of J (m, n): numba's
    ``np.linalg.svd(J, full_matrices=False)``, the same numbers (the same dgesdd
    call: jobz 'S', J copied to Fortran order, lda = ldu = m, ldvt = r, lwork
    the workspace query's, 8 r ints of iwork), without the query after the
    first call of a shape; and its errors (raised here, not by calling it: its
    compilation costs seconds)."""
    m, n = J.shape
    r = min(m, n)
    if m == 0 or n == 0:
        raise np.linalg.LinAlgError("Arrays cannot be empty")
    if not _finite(J):
        raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")
    u, s, vt = np.empty((r, m)), np.empty(r), np.empty((n, r))
    ints = np.empty(_IWORK + 8 * r, dtype=np.int32)
    info = _decompose(J, np.empty((n, m)), u, s, vt, ints, np.empty(0))
    if info > 0:
        raise ValueError("Internal algorithm failed to converge.")
    if info < 0:  # numba's wrapper aborts the process here
        raise ValueError("dgesdd refused an argument")
    return u.T, s, vt.T
