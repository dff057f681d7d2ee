"""Kinematics: positions, world Jacobians and body Jacobians against Drake and FD."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from drake_constrained.maths.kinematics import (
    angular_jacobian_derivative,
    body_jacobian,
    position_jacobian_derivative,
)

H = 1e-6  # central-difference step [rad]


def random_configurations(arm, count, seed):
    rng = np.random.default_rng(seed)
    return [rng.uniform(arm.q_lower, arm.q_upper) for _ in range(count)]


def central_difference(f, q, h=H):
    """d f / d q (f's shape + (n,)) by central differences."""
    columns = []
    for i in range(q.size):
        dq = np.zeros_like(q)
        dq[i] = h
        columns.append((np.asarray(f(q + dq)) - np.asarray(f(q - dq))) / (2 * h))
    return np.stack(columns, axis=-1)


def test_end_effector_at_theta0_is_the_nominal_model_point(kin, q0):
    p_WE_mm = kin.at(q0).p_WE * 1e3
    np.testing.assert_allclose(p_WE_mm, [966.4, -414.6, 602.1], atol=1.0)


@pytest.mark.parametrize("point", ["p_WE", "p_WK", "p_WC"])
def test_position_jacobians_match_central_differences(arm, kin, q0, point):
    jacobian = {"p_WE": "Jv_WE", "p_WK": "Jv_WK", "p_WC": "Jv_WC"}[point]
    for q in [q0, *random_configurations(arm, 5, seed=1)]:
        J = getattr(kin.at(q), jacobian).copy()
        J_fd = central_difference(lambda x: getattr(kin.at(x), point).copy(), q)
        np.testing.assert_allclose(J, J_fd, atol=1e-8)


def test_columns_past_k_of_link_k_jacobians_are_zero(kin, q0):
    cfg = kin.at(q0)
    for J in (cfg.Jv_WK, cfg.Jv_WC, cfg.Jw_WC):
        assert np.all(J[:, cfg.k :] == 0.0)


def _drake_body_jacobian(arm, q, frame, p_FoP):
    """Drake's J of point P on ``frame`` in W, expressed in ``frame``, as [v; omega]."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(q))
    J = plant.CalcJacobianSpatialVelocity(
        context, JacobianWrtVariable.kV, frame, p_FoP, plant.world_frame(), frame
    )[:, arm.v_indices]
    return np.vstack([J[3:], J[:3]])


@pytest.mark.parametrize("which", ["E", "K", "C"])
def test_body_jacobians_match_drake(arm, kin, q0, which):
    frames = {
        "E": (arm.end_effector_frame, np.zeros(3)),
        "K": (arm.constraint_link_frame, np.zeros(3)),
        # F_c has F_k's orientation, so "expressed in F_k" is "expressed in F_c".
        "C": (arm.constraint_link_frame, np.array(arm.spec.constraint_offset)),
    }
    frame, p_FoP = frames[which]
    for q in [q0, *random_configurations(arm, 4, seed=2)]:
        expected = _drake_body_jacobian(arm, q, frame, p_FoP)
        np.testing.assert_allclose(body_jacobian(kin.at(q), which), expected, atol=1e-12)


def test_body_jacobian_rejects_unknown_frame(kin, q0):
    with pytest.raises(ValueError, match="frame"):
        body_jacobian(kin.at(q0), "X")


def test_jacobian_derivatives_match_central_differences(arm, kin):
    for q in random_configurations(arm, 3, seed=3):
        cfg = kin.at(q)
        dJv = position_jacobian_derivative(cfg.Jv_WE, cfg.axes_W)
        dJv_fd = central_difference(lambda x: kin.at(x).Jv_WE.copy(), q)
        np.testing.assert_allclose(dJv, dJv_fd, atol=1e-8)
        cfg = kin.at(q)
        k = cfg.k
        dJw = angular_jacobian_derivative(cfg.Jw_WC[:, :k], cfg.axes_W[:, :k])
        dJw_fd = central_difference(lambda x, k=k: kin.at(x).Jw_WC[:, :k].copy(), q)
        np.testing.assert_allclose(dJw, dJw_fd[:, :, :k], atol=1e-8)
        np.testing.assert_allclose(dJw_fd[:, :, k:], 0.0, atol=1e-8)


def test_theta7_moves_neither_the_end_effector_point_nor_link_k(kin, q0):
    before = kin.at(q0)
    p_WE, p_WC = before.p_WE.copy(), before.p_WC.copy()
    q = q0.copy()
    q[6] = 2.5
    after = kin.at(q)
    np.testing.assert_allclose(after.p_WE, p_WE, atol=1e-12)
    np.testing.assert_allclose(after.p_WC, p_WC, atol=1e-15)


def test_at_caches_the_last_configuration_only(kin, q0):
    first = kin.at(q0)
    assert kin.at(q0.copy()) is first
    q = q0.copy()
    q[1] += 0.1
    moved = kin.at(q)
    assert moved is not first
    assert not np.allclose(moved.p_WE, first.p_WE)
