"""Small dense linear algebra without numpy's per-call overhead.

``np.linalg.svd`` costs ~10 us on a 3 x 7 matrix, nearly all of it argument
handling; LAPACK's ``dgesdd`` (the routine numpy calls) takes ~3 us. The
per-step controllers evaluate several such decompositions per solver iterate,
so the indices and the constraint call these instead. Results are numpy's: same
routine, and a failure falls back to numpy, which raises ``LinAlgError``.
"""

from __future__ import annotations

import numpy as np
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
