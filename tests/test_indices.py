"""Manipulability indices: values, invariances, the theta3 structure, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from drake_constrained.maths.constraint import Constraint, ConstraintKind, ConstraintSpec
from drake_constrained.maths.indices import (
    constrained_jacobian,
    evaluate_indices,
    manipulability,
    w_k,
    w_r,
)

KINDS = list(ConstraintKind)
H_STEP = 1e-6
#: w_k's peak over theta3 (about 1.64e-4 m^3, ``baxter_right_arm.md``).
W_K_PEAK = 1.64e-4


def random_configurations(arm, count, seed):
    rng = np.random.default_rng(seed)
    return [rng.uniform(arm.q_lower, arm.q_upper) for _ in range(count)]


def make(kin, kind, q_anchor):
    return Constraint(ConstraintSpec(kind=kind), kin.at(q_anchor))


def drake_w_k(arm, q):
    """sqrt(det(J J^T)) of Drake's translational Jacobian of F_k over theta1..k."""
    plant, W = arm.plant, arm.world_frame
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(q))
    J = plant.CalcJacobianTranslationalVelocity(
        context, JacobianWrtVariable.kV, arm.constraint_link_frame, np.zeros(3), W, W
    )[:, arm.v_indices][:, : arm.k]
    return math.sqrt(max(np.linalg.det(J @ J.T), 0.0))


def test_manipulability_is_sqrt_det_for_a_wide_matrix():
    J = np.random.default_rng(0).normal(size=(3, 5))
    assert manipulability(J) == pytest.approx(math.sqrt(np.linalg.det(J @ J.T)))


def test_w_k_matches_an_independent_drake_computation(arm, kin):
    for q in random_configurations(arm, 6, seed=20):
        assert w_k(kin.at(q)) == pytest.approx(drake_w_k(arm, q), rel=1e-9)


def test_w_k_depends_on_theta3_alone(arm, kin):
    rng = np.random.default_rng(21)
    for theta3 in (-2.5, -1.0, 0.3, 1.2, 2.9):
        values = []
        for _ in range(5):
            q = rng.uniform(arm.q_lower, arm.q_upper)
            q[2] = theta3
            values.append(w_k(kin.at(q)))
        assert np.ptp(values) <= 1e-8 * max(values)
    # ... and does depend on theta3.
    assert abs(values[0] - w_k(kin.at(q + np.eye(7)[2] * 0.1))) > 1e-6


@pytest.mark.parametrize("theta3", [0.0, math.pi / 2, -math.pi / 2])
def test_w_k_is_zero_where_the_paper_says(kin, q0, theta3):
    q0[2] = theta3
    assert w_k(kin.at(q0)) < 1e-12
    # sqrt(det) carries ~1e-10 of round-off at a zero (why indices uses sigmas).
    assert drake_w_k(kin.arm, q0) < 1e-8


@pytest.mark.parametrize("odd", [-3, -1, 1, 3])
def test_w_k_peaks_at_odd_multiples_of_pi_over_4(arm, kin, q0, odd):
    theta3 = odd * math.pi / 4
    q0[2] = theta3
    peak = w_k(kin.at(q0))
    assert peak == pytest.approx(W_K_PEAK, rel=5e-3)
    assert peak == pytest.approx(drake_w_k(arm, q0), rel=1e-9)
    for offset in (-0.05, 0.05):  # a local maximum
        q0[2] = theta3 + offset
        assert w_k(kin.at(q0)) < peak


def test_w_k_follows_abs_sin_2_theta3(kin, q0):
    """The shape behind the zeros and peaks: w_k = peak |sin 2 theta3|."""
    q0[2] = math.pi / 4
    peak = w_k(kin.at(q0))
    for theta3 in np.linspace(-3.0, 3.0, 25):
        q0[2] = theta3
        assert w_k(kin.at(q0)) == pytest.approx(
            peak * abs(math.sin(2 * theta3)), rel=1e-8, abs=1e-13
        )


@pytest.mark.parametrize("kind", KINDS)
def test_theta7_changes_neither_index(arm, kin, q0, kind):
    constraint = make(kin, kind, q0)
    for q in random_configurations(arm, 3, seed=22):
        reference = evaluate_indices(kin.at(q), constraint)
        for theta7 in (-3.0, 1.0, 3.0):
            q[6] = theta7
            moved = evaluate_indices(kin.at(q), constraint)
            assert moved.w_k == pytest.approx(reference.w_k, rel=1e-10)
            assert moved.w_r == pytest.approx(reference.w_r, rel=1e-10)
            assert abs(moved.grad_w_k[6]) < 1e-12
            assert abs(moved.grad_w_r[6]) < 1e-12


@pytest.mark.parametrize("kind", KINDS)
def test_w_r_does_not_depend_on_the_null_space_basis(arm, kin, q0, kind):
    constraint = make(kin, kind, q0)
    rng = np.random.default_rng(23)
    k, n, m = constraint.k, 7, constraint.m
    for q in [q0, *random_configurations(arm, 4, seed=24)]:
        cfg = kin.at(q)
        N = constrained_jacobian(cfg, constraint).N
        Q, _ = np.linalg.qr(rng.normal(size=(k - m, k - m)))
        S = np.zeros((n, n - m))
        S[:k, : k - m] = N @ Q
        S[k:, k - m :] = np.eye(n - k)
        J_rp = cfg.Jv_WE @ S
        by_hand = math.sqrt(np.linalg.det(J_rp @ J_rp.T))
        assert w_r(cfg, constraint) == pytest.approx(by_hand, rel=1e-9)


def test_w_r_at_theta0_is_positive_and_of_the_expected_scale(kin, q0):
    w = w_r(kin.at(q0), make(kin, "plane", q0))
    assert 0.05 < w < 0.12  # ~0.08 m^3 (formulation.md)


def finite_difference_gradients(kin, constraint, q):
    grad_k, grad_r = np.zeros(7), np.zeros(7)
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = H_STEP
        plus, minus = kin.at(q + dq), kin.at(q - dq)
        plus_k, plus_r = w_k(plus), w_r(plus, constraint)
        minus_k, minus_r = w_k(minus), w_r(minus, constraint)
        grad_k[i] = (plus_k - minus_k) / (2 * H_STEP)
        grad_r[i] = (plus_r - minus_r) / (2 * H_STEP)
    return grad_k, grad_r


@pytest.mark.parametrize("kind", KINDS)
def test_gradients_match_central_differences(arm, kin, q0, kind):
    constraint = make(kin, kind, q0)
    for q in random_configurations(arm, 6, seed=25):
        indices = evaluate_indices(kin.at(q), constraint)
        grad_k, grad_r = finite_difference_gradients(kin, constraint, q)
        np.testing.assert_allclose(indices.grad_w_k, grad_k, atol=1e-9)
        np.testing.assert_allclose(indices.grad_w_r, grad_r, atol=1e-8, rtol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("offset", [1e-4, -1e-4])
def test_gradients_near_theta0_where_w_k_vanishes(kin, q0, kind, offset):
    constraint = make(kin, kind, q0)
    q = q0.copy()
    q[2] += offset
    indices = evaluate_indices(kin.at(q), constraint)
    grad_k, grad_r = finite_difference_gradients(kin, constraint, q)
    np.testing.assert_allclose(indices.grad_w_k, grad_k, atol=1e-9)
    np.testing.assert_allclose(indices.grad_w_r, grad_r, atol=1e-8, rtol=1e-5)
    # w_k = peak |sin 2 theta3| grows away from pi/2 on both sides.
    assert np.sign(indices.grad_w_k[2]) == np.sign(offset)
    assert abs(indices.grad_w_k[2]) == pytest.approx(2 * W_K_PEAK, rel=5e-3)


@pytest.mark.parametrize("kind", KINDS)
def test_gradients_exactly_at_theta0_follow_the_kink_branch(kin, q0, kind):
    constraint = make(kin, kind, q0)
    cfg = kin.at(q0)
    by_branch = {b: evaluate_indices(cfg, constraint, kink_branch=b) for b in (1, -1, 0)}
    for indices in by_branch.values():
        assert np.all(np.isfinite(indices.grad_w_k))
        assert np.all(np.isfinite(indices.grad_w_r))
        assert indices.w_k < 1e-12
    up, down, none = (by_branch[b].grad_w_k[2] for b in (1, -1, 0))
    assert up > 0 > down
    assert up == pytest.approx(-down)
    assert abs(none) < 1e-12  # zero up to the other sigmas' round-off
    # The +1 branch is the one-sided derivative towards theta3 > pi/2.
    q = q0.copy()
    q[2] += H_STEP
    assert up == pytest.approx((w_k(kin.at(q)) - w_k(cfg)) / H_STEP, rel=1e-4)
    # w_r is smooth at theta(0): the branch does not touch its gradient.
    np.testing.assert_array_equal(by_branch[1].grad_w_r, by_branch[-1].grad_w_r)
    _, grad_r = finite_difference_gradients(kin, constraint, q0)
    np.testing.assert_allclose(by_branch[1].grad_w_r, grad_r, atol=1e-8, rtol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("which", [("w_k",), ("w_r",), ()])
def test_which_skips_only_the_gradients_left_out(arm, kin, q0, kind, which):
    constraint = make(kin, kind, q0)
    for q in random_configurations(arm, 3, seed=31):
        full = evaluate_indices(kin.at(q), constraint)
        part = evaluate_indices(kin.at(q), constraint, which=which)
        assert part.w_k == pytest.approx(full.w_k, rel=1e-13, abs=1e-300)
        assert part.w_r == pytest.approx(full.w_r, rel=1e-13, abs=1e-300)
        for name, got, want in (
            ("w_k", part.grad_w_k, full.grad_w_k),
            ("w_r", part.grad_w_r, full.grad_w_r),
        ):
            if name in which:
                np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-18)
            else:
                assert not got.any()
    with pytest.raises(ValueError, match="which"):
        evaluate_indices(kin.at(q0), constraint, which=("w_x",))
