"""Small dense linear algebra without numpy's per-call overhead.

``np.linalg.svd`` costs ~10 us on a 3 x 7 matrix, nearly all of it argument
handling; LAPACK's ``dgesdd`` (the routine numpy calls) takes ~3 us. The
per-step controllers evaluate several such decompositions per solver iterate,
so the indices and the constraint call these instead. Results are numpy's: same
routine, and a failure falls back to numpy, which raises ``LinAlgError``.

In compiled code, :func:`gesdd` is numba's ``np.linalg.svd`` without its
per-call workspace query and its two mallocs: the same ``dgesdd`` (SciPy's, the
one numba calls), the same arguments, the workspace size the query returns
asked once per shape and kept; :func:`gesdd_into` the same on a caller's
scratch, with no allocation. :func:`svd3` (3 x c by one-sided Jacobi rotations,
LAPACK's answer near rank deficiency) is the indices' SVD.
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
    first call of a shape. A non-finite J or a failure goes to numba's svd,
    which raises its error."""
    m, n = J.shape
    r = min(m, n)
    if m == 0 or n == 0 or not _finite(J):
        return np.linalg.svd(np.ascontiguousarray(J), full_matrices=False)
    u, s, vt = np.empty((r, m)), np.empty(r), np.empty((n, r))
    ints = np.empty(_IWORK + 8 * r, dtype=np.int32)
    if _decompose(J, np.empty((n, m)), u, s, vt, ints, np.empty(0)) != 0:
        return np.linalg.svd(np.ascontiguousarray(J), full_matrices=False)
    return u.T, s, vt.T


#: Doubles of gesdd_into's scratch beyond its matrices: the workspace (dgesdd's
#: optimum is 201-402 for the kernels' 3 x c and 6 x 6; a larger one is allocated).
GESDD_SPARE = 512


@njit(cache=True)
def gesdd_scratch_size(m, n):
    """Doubles of scratch :func:`gesdd_into` takes for an (m, n) matrix."""
    r = min(m, n)
    return 5 * 8 + n * m + r * m + r + n * r + (_IWORK + 8 * r + 1) // 2 + GESDD_SPARE


@njit(cache=True)
def _segment(scratch, start, size):
    """scratch[start:start + size] and the next start, rounded up to 8 doubles
    (64 bytes: each buffer as aligned as an allocation's)."""
    end = start + size
    return scratch[start:end], (end + 7) // 8 * 8


@njit(cache=True)
def _numbas_into(J, U_out, s_out, Vt_out):
    """numba's svd of J copied out (where gesdd defers to it: it raises)."""
    U, s, Vt = np.linalg.svd(np.ascontiguousarray(J), full_matrices=False)
    for i in range(s.size):
        s_out[i] = s[i]
        for x in range(U.shape[0]):
            U_out[x, i] = U[x, i]
        for j in range(Vt.shape[1]):
            Vt_out[i, j] = Vt[i, j]


@njit(cache=True)
def gesdd_into(J, U_out, s_out, Vt_out, scratch):
    """:func:`gesdd`'s U (m, r), sigma (r,), Vt (r, n) of J (m, n) written into
    U_out, s_out, Vt_out, the buffers dgesdd needs taken from ``scratch``
    (float64, contiguous, >= :func:`gesdd_scratch_size`, else one is allocated;
    its start as aligned as an array's): no allocation once the shape's
    workspace size is kept."""
    m, n = J.shape
    r = min(m, n)
    if m == 0 or n == 0 or not _finite(J):
        _numbas_into(J, U_out, s_out, Vt_out)
        return
    if scratch.size < gesdd_scratch_size(m, n):
        scratch = np.empty(gesdd_scratch_size(m, n))
    a, o = _segment(scratch, 0, n * m)
    u, o = _segment(scratch, o, r * m)
    s, o = _segment(scratch, o, r)
    vt, o = _segment(scratch, o, n * r)
    ints, o = _segment(scratch, o, (_IWORK + 8 * r + 1) // 2)
    arrays = (a.reshape((n, m)), u.reshape((r, m)), s, vt.reshape((n, r)))
    if _decompose(J, *arrays, ints.view(np.int32), scratch[o:]) != 0:
        _numbas_into(J, U_out, s_out, Vt_out)
        return
    for i in range(r):  # out of Fortran order
        s_out[i] = s[i]
        for x in range(m):
            U_out[x, i] = u[i * m + x]
        for j in range(n):
            Vt_out[i, j] = vt[j * r + i]


# --- svd3: 3 x c by rotations, LAPACK's near rank deficiency ------------------

#: Below this ratio of the smallest to the largest singular value, :func:`svd3`
#: defers to LAPACK (numpy's routine), so that at and near a kink the values and the
#: kink branch are exactly those of the numpy path.
JACOBI_MIN_RATIO = 0.05


@njit(cache=True)
def _row_ratio(R):
    """Smallest over largest row norm of R (3, c)."""
    smallest, largest = np.inf, 0.0
    for i in range(3):
        acc = 0.0
        for j in range(R.shape[1]):
            acc += R[i, j] * R[i, j]
        smallest, largest = min(smallest, acc), max(largest, acc)
    return np.sqrt(smallest / largest) if largest > 0.0 else 0.0


@njit(cache=True)
def _descending3(values):
    """The indices (a, b, c) that sort three values in descending order
    (np.argsort(-values) up to ties; a sorting network: numba's argsort alone costs
    ~3 s to compile)."""
    a, b, c = 0, 1, 2
    if values[a] < values[b]:
        a, b = b, a
    if values[b] < values[c]:
        b, c = c, b
    if values[a] < values[b]:
        a, b = b, a
    return a, b, c


#: Below this bound on sigma_3 / sigma_1, svd3 goes to LAPACK without rotating:
#: every path of the rotations would end there (their ratio is the true one to
#: round-off, ~1e-15, against JACOBI_MIN_RATIO = 0.05), so the answer is the same,
#: bit for bit. Case I's J_kp: bound <= 0.003 at every state (ratio <= 0.0012).
SURELY_DEFICIENT = 0.02


@njit(cache=True)
def _surely_deficient(J):
    """Whether sigma_3 / sigma_1 of J (3, c) is surely below SURELY_DEFICIENT.

    With G = J J^T (eigenvalues l1 >= l2 >= l3, l = sigma^2; e2 the sum of its
    principal 2 x 2 minors, l1 l2 + l1 l3 + l2 l3 <= 3 l1 l2): l1 >= tr G / 3 and
    l3 = det G / (l1 l2) <= 3 det G / e2, so (sigma_3 / sigma_1)^2 = l3 / l1 <=
    9 det G / (e2 tr G). Round-off: where the ratio is >= 0.05, l2 >= 0.0025 l1,
    so e2 >= 0.0025 (tr G / 3)^2 and det's error (~1e-15 tr^3) moves the bound by
    < 1e-10: no false answer. False (the rotations' path) where unsure."""
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    for j in range(J.shape[1]):
        a, b, c = J[0, j], J[1, j], J[2, j]
        g00 += a * a
        g01 += a * b
        g02 += a * c
        g11 += b * b
        g12 += b * c
        g22 += c * c
    trace = g00 + g11 + g22
    if not 1e-90 < trace < 1e90:  # J ~ 0, huge, or not finite: the rotations' path
        return False  # (else tr^3 and det neither overflow nor wrongly underflow)
    minors = (g00 * g11 - g01 * g01) + (g00 * g22 - g02 * g02) + (g11 * g22 - g12 * g12)
    det = g00 * (g11 * g22 - g12 * g12) - g01 * (g01 * g22 - g12 * g02)
    det += g02 * (g01 * g12 - g11 * g02)
    return 9.0 * max(det, 0.0) < SURELY_DEFICIENT**2 * minors * trace


@njit(cache=True)
def svd3(J):
    """(U (3, 3), sigma (3,), Vt (3, c)) of J (3, c), c >= 3, sigma descending:
    :func:`svd3_into` on new arrays."""
    c = J.shape[1]
    U, s, Vt = np.empty((3, 3)), np.empty(3), np.empty((3, c))
    svd3_into(J, np.empty((3, c)), np.empty((3, 3)), U, s, Vt, np.empty(0))
    return U, s, Vt


@njit(cache=True)
def svd3_into(J, R, U, U_out, s_out, Vt_out, scratch):
    """U_out (3, 3), s_out (3,), Vt_out (3, c) of J (3, c), c >= 3, sigma
    descending; R (3, c), U (3, 3) and ``scratch`` (LAPACK's, see
    :func:`~drake_constrained.maths._linalg.gesdd_into`) are scratch.

    One-sided Jacobi on J's rows (rotations from the left until the rows are
    orthogonal: J = U R, sigma_i = |R_i|, Vt_i = R_i / sigma_i). A 3 x c matrix
    takes ~2 sweeps of 3 rotations, ~1 us; LAPACK's dgesdd ~4 us (3 x 4, this
    machine: benchmarks/svd_cost.py) for the same answer to round-off. Near rank
    deficiency the answer is LAPACK's (:data:`JACOBI_MIN_RATIO`)."""
    c = J.shape[1]
    if _surely_deficient(J):  # case I's J_kp, at every state: no rotations
        gesdd_into(J, U_out, s_out, Vt_out, scratch)
        return
    for x in range(3):
        for j in range(c):
            R[x, j] = J[x, j]
    set_identity(U)
    converged = False
    for sweep in range(8):  # quadratic convergence: 3-4 sweeps at most in practice
        rotated = False
        for p in range(2):
            for q in range(p + 1, 3):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for j in range(c):
                    alpha += R[p, j] * R[p, j]
                    beta += R[q, j] * R[q, j]
                    gamma += R[p, j] * R[q, j]
                if abs(gamma) <= 1e-15 * np.sqrt(alpha * beta) or gamma == 0.0:
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = np.sign(zeta) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                if zeta == 0.0:
                    t = 1.0
                cs = 1.0 / np.sqrt(1.0 + t * t)
                sn = cs * t
                for j in range(c):
                    rp, rq = R[p, j], R[q, j]
                    R[p, j] = cs * rp - sn * rq
                    R[q, j] = sn * rp + cs * rq
                for x in range(3):
                    up, uq = U[x, p], U[x, q]
                    U[x, p] = cs * up - sn * uq
                    U[x, q] = sn * up + cs * uq
        if not rotated:
            converged = True
            break
        if sweep == 0 and _row_ratio(R) <= 0.5 * JACOBI_MIN_RATIO:
            break  # clearly near rank deficiency: LAPACK's answer, without more sweeps
    if not converged:
        gesdd_into(J, U_out, s_out, Vt_out, scratch)
    else:
        _sorted_svd(J, R, U, U_out, s_out, Vt_out, scratch)


# Inlined into svd3_into (numba IR): a call there costs ~10 % of its time.
@njit(cache=True, inline="always")
def _sorted_svd(J, R, U, U_out, s_out, Vt_out, scratch):
    """svd3_into's answer from its converged rotation J = U R (rows of R
    orthogonal): sigma the row norms, descending; LAPACK's when sigma_3 / sigma_1 is
    too small (:data:`JACOBI_MIN_RATIO`)."""
    c = J.shape[1]
    for i in range(3):  # the row norms, in s_out until sorted
        acc = 0.0
        for j in range(c):
            acc += R[i, j] * R[i, j]
        s_out[i] = np.sqrt(acc)
    a, b, d = _descending3(s_out)
    s_out[0], s_out[1], s_out[2] = s_out[a], s_out[b], s_out[d]
    if s_out[2] <= JACOBI_MIN_RATIO * s_out[0]:
        gesdd_into(J, U_out, s_out, Vt_out, scratch)
        return
    # Element loops, not slice assignments, here and below: numba compiles each
    # array-to-array slice assignment with its shape-check error path (~7 s of a
    # fresh process's compilation, benchmarks/README.md).
    for i in range(3):
        o = a if i == 0 else (b if i == 1 else d)
        for x in range(3):
            U_out[x, i] = U[x, o]
        for j in range(c):
            Vt_out[i, j] = R[o, j] / s_out[i]


@njit(cache=True)
def set_identity(Q):
    """Q (k, k) = I, as np.eye."""
    for i in range(Q.shape[0]):
        for j in range(Q.shape[1]):
            Q[i, j] = 1.0 if i == j else 0.0
