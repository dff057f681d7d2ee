"""Constraint: A against eq. 10 and finite differences, dA, N, and H validation."""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.errors import ValidationError
from drake_constrained.maths.constraint import (
    Constraint,
    ConstraintKind,
    ConstraintSpec,
    adjoint,
    check_H,
    null_space_basis,
    skew,
)
from drake_constrained.maths.kinematics import body_jacobian

KINDS = list(ConstraintKind)
H_STEP = 1e-6


def random_configurations(arm, count, seed):
    rng = np.random.default_rng(seed)
    return [rng.uniform(arm.q_lower, arm.q_upper) for _ in range(count)]


def make(kin, kind, q_anchor):
    return Constraint(ConstraintSpec(kind=kind), kin.at(q_anchor))


def test_adjoint_moves_a_twist_to_a_rigidly_attached_frame():
    rng = np.random.default_rng(0)
    v, omega, r = rng.normal(size=(3, 3))
    # Same orientation: omega unchanged, v_c = v_k + omega x r.
    twist = adjoint(np.eye(3), r) @ np.concatenate([v, omega])
    np.testing.assert_allclose(twist, np.concatenate([v + np.cross(omega, r), omega]))
    np.testing.assert_allclose(skew(r) @ omega, np.cross(r, omega))


def test_body_jacobian_of_c_is_the_adjoint_of_link_k(kin, q0):
    cfg = kin.at(q0)
    Phi = adjoint(np.eye(3), np.array(kin.arm.spec.constraint_offset))
    np.testing.assert_allclose(body_jacobian(cfg, "C"), Phi @ body_jacobian(cfg, "K"), atol=1e-14)


@pytest.mark.parametrize("kind", KINDS)
def test_jacobian_is_the_literal_eq10_product(arm, kin, q0, kind):
    constraint = make(kin, kind, q0)
    Phi = adjoint(np.eye(3), np.array(arm.spec.constraint_offset))
    for q in [q0, *random_configurations(arm, 5, seed=10)]:
        cfg = kin.at(q)
        eq10 = constraint.H_at(cfg) @ Phi @ body_jacobian(cfg, "K")[:, : cfg.k]
        A = constraint.jacobian(cfg)
        assert A.shape == (constraint.m, cfg.k)
        np.testing.assert_allclose(A, eq10, atol=1e-13)


def test_body_kind_uses_an_angular_row_of_H(arm, kin, q0):
    """A body-kind H with angular parts goes through the same eq. 10 product."""
    H = ((1.0, 0, 0, 0, 0, 0), (0, 0, 0, 0.3, 0, 1.0))
    constraint = Constraint(ConstraintSpec(kind="body", H=H), kin.at(q0))
    Phi = adjoint(np.eye(3), np.array(arm.spec.constraint_offset))
    for q in random_configurations(arm, 3, seed=11):
        cfg = kin.at(q)
        eq10 = np.array(H) @ Phi @ body_jacobian(cfg, "K")[:, : cfg.k]
        np.testing.assert_allclose(constraint.jacobian(cfg), eq10, atol=1e-13)


@pytest.mark.parametrize("kind", [ConstraintKind.PLANE, ConstraintKind.POINT])
def test_jacobian_is_the_derivative_of_the_residual(arm, kin, q0, kind):
    """For the holonomic kinds A = d f / d theta_1..k, f = D^T (p_WC - p_WC0)."""
    constraint = make(kin, kind, q0)
    for q in [q0, *random_configurations(arm, 5, seed=12)]:
        A = constraint.jacobian(kin.at(q))
        for i in range(q.size):
            dq = np.zeros(7)
            dq[i] = H_STEP
            f_plus = constraint.residual(kin.at(q + dq))
            f_minus = constraint.residual(kin.at(q - dq))
            column = (f_plus - f_minus) / (2 * H_STEP)
            expected = A[:, i] if i < constraint.k else np.zeros(constraint.m)
            np.testing.assert_allclose(column, expected, atol=1e-8)


def test_plane_jacobian_is_p_wc_along_the_plane_normal(arm, kin, q0):
    """Plane kind: A is the FD of p_WC projected on F_c's x axis at theta(0)."""
    constraint = make(kin, "plane", q0)
    normal = kin.at(q0).R_WC[:, 0].copy()
    q = random_configurations(arm, 1, seed=13)[0]
    A = constraint.jacobian(kin.at(q))
    for i in range(constraint.k):
        dq = np.zeros(7)
        dq[i] = H_STEP
        dp = kin.at(q + dq).p_WC - kin.at(q - dq).p_WC
        assert A[0, i] == pytest.approx(normal @ dp / (2 * H_STEP), abs=1e-8)


def test_residual_is_zero_at_the_anchor_and_not_elsewhere(kin, q0):
    constraint = make(kin, "plane", q0)
    assert constraint.residual(kin.at(q0)) == pytest.approx([0.0], abs=1e-15)
    q = q0.copy()
    q[0] += 0.1
    assert abs(constraint.residual(kin.at(q))[0]) > 1e-3
    body = make(kin, "body", q0)
    assert np.all(body.residual(kin.at(q)) == 0.0)


def test_plane_H_at_the_anchor_is_the_papers_H(kin, q0):
    constraint = make(kin, "plane", q0)
    np.testing.assert_allclose(constraint.H_at(kin.at(q0)), [[1, 0, 0, 0, 0, 0]], atol=1e-15)


@pytest.mark.parametrize("kind", KINDS)
def test_jacobian_derivative_matches_central_differences(arm, kin, q0, kind):
    constraint = make(kin, kind, q0)
    for q in random_configurations(arm, 4, seed=14):
        dA = constraint.jacobian_derivative(kin.at(q))
        assert dA.shape == (constraint.m, constraint.k, 7)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = H_STEP
            fd = (constraint.jacobian(kin.at(q + dq)) - constraint.jacobian(kin.at(q - dq))) / (
                2 * H_STEP
            )
            np.testing.assert_allclose(dA[:, :, i], fd, atol=1e-8)


@pytest.mark.parametrize("kind", KINDS)
def test_null_space_basis_is_orthonormal_and_annihilated(arm, kin, q0, kind):
    constraint = make(kin, kind, q0)
    for q in [q0, *random_configurations(arm, 5, seed=15)]:
        A = constraint.jacobian(kin.at(q))
        N = null_space_basis(A)
        assert N.shape == (constraint.k, constraint.k - constraint.m)
        np.testing.assert_allclose(A @ N, 0.0, atol=1e-13)
        np.testing.assert_allclose(N.T @ N, np.eye(N.shape[1]), atol=1e-13)


@pytest.mark.parametrize(
    ("kind", "H", "complaint"),
    [
        ("plane", [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]], "one row"),
        ("plane", [[0, 0, 0, 1, 0, 0]], "no angular part"),
        ("point", [[1, 0, 0, 0, 0, 0], [2, 0, 0, 0, 0, 0]], "independent"),
        ("body", [[1, 0, 0, 0, 0]], "m x 6"),
        ("body", [[np.nan, 0, 0, 0, 0, 0]], "finite"),
        ("body", np.eye(6)[:5].tolist(), "at most k = 4"),
    ],
)
def test_check_H_rejects_bad_matrices(kind, H, complaint):
    with pytest.raises(ValidationError, match=complaint):
        check_H(ConstraintKind(kind), np.array(H, dtype=float), 4)
