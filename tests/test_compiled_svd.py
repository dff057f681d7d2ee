"""The compiled dgesdd (maths/_linalg.gesdd), svd3's LAPACK path, the indices' kernel.

``gesdd`` must give numba's ``np.linalg.svd(J, full_matrices=False)`` bit for bit
(the same LAPACK routine with the same arguments, the workspace query kept): on
matrices like case I's J_kp (sigma_3 / sigma_1 ~ 1e-4, where svd3 defers to LAPACK,
now without rotating first), rank-deficient, exactly singular and zero ones, both
orientations. world_indices must still agree with the numpy reference
(maths/indices.py) on random configurations and on those a run visits.
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from drake_constrained.maths import _compiled_indices
from drake_constrained.maths._linalg import gesdd
from drake_constrained.maths.constraint import Constraint, ConstraintSpec
from drake_constrained.maths.indices import evaluate_indices

#: The compiled kernel against numpy's, relative to the largest entry: 1e-12 as
#: tests/test_fast_evaluation.py, but a state of the run with the point kind has a
#: gradient entry 1.7e-12 off (cancellation near a kink; dd145f4's kernel gave the
#: same bits there, as everywhere: benchmarks/README.md).
AGREEMENT = 1e-11


@njit(cache=True)
def numba_svd(J):
    """numba's own SVD, the reference (what svd3 called before)."""
    return np.linalg.svd(np.ascontiguousarray(J), full_matrices=False)


def matrices(seed: int):
    """Matrices of the kernels' shapes and the conditions the runs meet."""
    rng = np.random.default_rng(seed)
    out = []
    for rows, cols in [(3, 7), (7, 3), (3, 6), (3, 5), (3, 4), (3, 3), (2, 7), (6, 6)]:
        for ratio in (1.0, 0.04, 6e-5, 1e-9, 1e-13):
            J = rng.standard_normal((rows, cols))
            mix = rng.standard_normal(rows - 1) if rows > 1 else np.zeros(0)
            # The last row (or column) nearly a combination of the others.
            if rows <= cols:
                J[-1] = mix @ J[:-1] + ratio * J[-1]
            else:
                J[:, -1] = J[:, :-1] @ rng.standard_normal(cols - 1) + ratio * J[:, -1]
            out.append(J)
        singular = rng.standard_normal((rows, cols))
        singular[0] = 0.0  # exactly rank deficient
        out += [singular, np.zeros((rows, cols)), 1e-150 * rng.standard_normal((rows, cols))]
        duplicate = rng.standard_normal((rows, cols))
        duplicate[-1] = duplicate[0]
        out.append(duplicate)
    return out


def bits(array) -> bytes:
    return np.ascontiguousarray(array).tobytes()


def test_gesdd_is_numbas_svd_bit_for_bit():
    for J in matrices(seed=3):
        got, want = gesdd(J), numba_svd(J)
        for g, w in zip(got, want, strict=True):
            assert g.shape == w.shape
            assert bits(g) == bits(w), J.shape
        # The second call of a shape takes the kept workspace size: the same bits.
        assert all(bits(g) == bits(w) for g, w in zip(gesdd(J), want, strict=True))


def test_gesdd_reads_any_layout():
    rng = np.random.default_rng(5)
    wide = rng.standard_normal((4, 9))
    for J in (wide[:3, 1:8], np.asfortranarray(wide[:3, :7]), wide[:3, ::2]):
        for g, w in zip(gesdd(J), numba_svd(J), strict=True):
            assert bits(g) == bits(w)


def test_gesdd_refuses_what_numba_refuses():
    J = np.ones((3, 7))
    J[1, 2] = np.nan
    with pytest.raises(np.linalg.LinAlgError):
        numba_svd(J)
    with pytest.raises(np.linalg.LinAlgError):
        gesdd(J)


def test_svd3_near_rank_deficiency_is_lapacks_bit_for_bit():
    for J in matrices(seed=6):
        if J.shape[0] != 3 or J.shape[1] < 3:
            continue
        sigma = np.linalg.svd(J, compute_uv=False)
        if not sigma[2] <= 0.5 * _compiled_indices.JACOBI_MIN_RATIO * max(sigma[0], 1e-300):
            continue
        for g, w in zip(_compiled_indices.svd3(J), numba_svd(J), strict=True):
            assert bits(g) == bits(w)


def test_surely_deficient_bounds_the_ratio():
    """sqrt(9 det G / (e2 tr G)) >= sigma_3 / sigma_1 (numpy's SVD): svd3 skips
    its rotations only where they would have ended in LAPACK's answer."""
    rng = np.random.default_rng(10)
    for J in matrices(seed=8) + [rng.standard_normal((3, 7)) for i in range(50)]:
        if J.shape[0] != 3 or J.shape[1] < 3:
            continue
        sigma = np.linalg.svd(J, compute_uv=False)
        ratio = sigma[2] / sigma[0] if sigma[0] > 0 else 0.0
        G = J @ J.T
        if _compiled_indices._surely_deficient(J):
            assert ratio < _compiled_indices.SURELY_DEFICIENT
            assert ratio <= 0.5 * _compiled_indices.JACOBI_MIN_RATIO
        elif 1e-90 < np.trace(G) < 1e90:  # (else the kernel does not test it)
            minors = sum(np.linalg.det(G[np.ix_(p, p)]) for p in ([0, 1], [0, 2], [1, 2]))
            bound = np.sqrt(9 * max(np.linalg.det(G), 0.0) / (minors * np.trace(G)))
            assert bound >= ratio * (1 - 1e-9)
            assert bound >= 0.9 * _compiled_indices.SURELY_DEFICIENT


def test_svd3_skips_its_rotations_on_case_one(kin, q0):
    """At and near theta(0) (case I's start: J_kp 3 x 4, sigma_3 / sigma_1 ~ 1e-4)."""
    rng = np.random.default_rng(13)
    for q in [q0] + [q0 + rng.normal(scale=1e-2, size=q0.size) for _ in range(20)]:
        assert _compiled_indices._surely_deficient(np.ascontiguousarray(kin.at(q).J_kp))


def test_svd3_and_null_basis_keep_their_answers(arm, kin, q0):
    """The allocating wrappers of the *_into kernels: svd3 against numpy's SVD and
    null_basis's columns orthonormal and in null(A)."""
    rng = np.random.default_rng(9)
    for _ in range(20):
        J = rng.standard_normal((3, 7))
        U, s, Vt = _compiled_indices.svd3(J)
        assert np.allclose(s, np.linalg.svd(J, compute_uv=False), rtol=1e-12, atol=0)
        assert np.allclose(U @ np.diag(s) @ Vt, J, rtol=0, atol=1e-12)
        A = rng.standard_normal((2, 7))
        N = _compiled_indices.null_basis(A)
        assert N.shape == (7, 5)
        assert np.allclose(N.T @ N, np.eye(5), atol=1e-13)
        assert np.allclose(A @ N, 0.0, atol=1e-13)


def assert_close(got, want):
    scale = max(np.abs(np.atleast_1d(want)).max(), 1e-300)
    assert np.max(np.abs(np.asarray(got) - want)) <= AGREEMENT * scale


@pytest.fixture(scope="module")
def run_configurations():
    """theta along a short case I run (the configurations the kernels meet)."""
    from drake_constrained.scenario import load_scenario
    from drake_constrained.simulation import simulate

    scenario = load_scenario(
        "case1",
        {
            "controller.kind": "kinematic",
            "controller.K_k": 5.0,
            "controller.K_r": 0.5,
            "duration": 1.0,
        },
    )
    theta = np.asarray(simulate(scenario=scenario).theta)
    return theta[:: max(1, len(theta) // 25)]


@pytest.mark.parametrize("kind", ["plane", "point"])
def test_world_indices_on_run_and_random_configurations(arm, kin, q0, run_configurations, kind):
    constraint = Constraint(ConstraintSpec(kind=kind), kin.at(q0))
    rng = np.random.default_rng(12)
    random = [rng.uniform(arm.q_lower, arm.q_upper) for _ in range(10)]
    for q in [*run_configurations, *random, q0]:
        cfg = kin.at(q)
        for kink_branch in (1, -1, 0):
            fast = evaluate_indices(cfg, constraint, kink_branch=kink_branch, compiled=True)
            reference = evaluate_indices(cfg, constraint, kink_branch=kink_branch)
            for got, want in zip(fast, reference, strict=True):
                assert_close(got, want)
