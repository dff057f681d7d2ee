"""Pareto dominance of (W_k, W_r) points, both to be maximised (eqs. 43-44).

Point a dominates point b when

    W_k(a) >= W_k(b)  and  W_r(a) >= W_r(b),  with at least one strictly greater.

Equal points (duplicates) therefore do not dominate each other: two runs with the
same (W_k, W_r) are both on the front or both off it. A point with a non-finite
coordinate (a failed or diverged run) is neither on the front nor dominates
anything; the callers leave failed runs out before this anyway.

Pure maths on arrays: no I/O, no Drake.
"""

from __future__ import annotations

import numpy as np

from drake_constrained.errors import ValidationError


def _points(points, name: str) -> np.ndarray:
    array = np.asarray(points, dtype=float)
    if array.size == 0:
        return array.reshape(0, 2)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValidationError(name, list(np.shape(points)), "an (N, 2) array of (W_k, W_r)")
    return array


def dominates(a, b) -> bool:
    """True when point ``a`` = (W_k, W_r) dominates point ``b`` (both maximised)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return bool(np.all(a >= b) and np.any(a > b))


def _dominated_matrix(candidates: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(N, M) booleans: ``reference[j]`` dominates ``candidates[i]``."""
    geq = reference[None, :, :] >= candidates[:, None, :]  # (N, M, 2)
    gt = reference[None, :, :] > candidates[:, None, :]  # (N, M, 2)
    return geq.all(axis=2) & gt.any(axis=2)


def dominated_by(candidates, reference) -> np.ndarray:
    """For each candidate point, whether some point of ``reference`` dominates it.

    Args:
        candidates: (N, 2) points (W_k, W_r), e.g. the kinematic-control runs.
        reference: (M, 2) points, e.g. the alpha runs; non-finite rows are ignored.

    Returns:
        (N,) booleans. A non-finite candidate is reported as dominated (it is no
        usable result).
    """
    candidates = _points(candidates, "candidates")
    reference = _points(reference, "reference")
    reference = reference[np.all(np.isfinite(reference), axis=1)]
    finite = np.all(np.isfinite(candidates), axis=1)
    if reference.shape[0] == 0:
        return ~finite
    return _dominated_matrix(candidates, reference).any(axis=1) | ~finite


def non_dominated(points) -> np.ndarray:
    """(N,) booleans: the points no other point of the set dominates (the front).

    Duplicates do not dominate each other; non-finite points are never on the
    front and dominate nothing.
    """
    points = _points(points, "points")
    finite = np.all(np.isfinite(points), axis=1)
    return ~dominated_by(points, points[finite]) & finite
