"""The compiled evaluation against the numpy one and against Drake.

evaluate_indices(compiled=True) (the kernel for plane and point) must give the values
and gradients of evaluate_indices (numpy: the implementation of before, still the
default and the path of the body and rcm kinds) to 1e-12, and gradients that
match central differences of the values; CompiledChain must give Drake's frames
and Jacobians to round-off.
"""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.maths import _compiled_indices, indices
from drake_constrained.maths.chain import CompiledChain
from drake_constrained.maths.constraint import Constraint, ConstraintSpec
from drake_constrained.maths.indices import evaluate_indices

#: Relative agreement asked of the compiled kernel (the issue's 1e-12).
AGREEMENT = 1e-12
KINDS = ("plane", "point")


def configurations(arm, q0, seed):
    """Anywhere in the limits, near theta(0) (a kink of w_k), and theta(0) itself."""
    rng = np.random.default_rng(seed)
    far = [rng.uniform(arm.q_lower, arm.q_upper) for _ in range(20)]
    near = [q0 + rng.normal(scale=s, size=q0.size) for s in (1e-2, 1e-4, 1e-7) for _ in range(5)]
    return far + near + [q0]


def assert_close(got, want):
    scale = max(abs(want), 1e-300) if np.isscalar(want) else max(np.abs(want).max(), 1e-300)
    assert np.max(np.abs(np.asarray(got) - want)) <= AGREEMENT * scale


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("kink_branch", [1, -1, 0])
def test_compiled_indices_equal_the_numpy_implementation(arm, kin, q0, kind, kink_branch):
    constraint = Constraint(ConstraintSpec(kind=kind), kin.at(q0))
    assert constraint.world_directions  # the kernel's domain
    for q in configurations(arm, q0, seed=7):
        cfg = kin.at(q)
        fast = evaluate_indices(cfg, constraint, kink_branch=kink_branch, compiled=True)
        reference = evaluate_indices(cfg, constraint, kink_branch=kink_branch)
        for got, want in zip(fast, reference, strict=True):
            assert_close(got, want)


@pytest.mark.parametrize("which", [("w_k",), ("w_r",), ()])
def test_compiled_which_matches_the_numpy_implementation(arm, kin, q0, which):
    constraint = Constraint(ConstraintSpec(), kin.at(q0))
    for q in configurations(arm, q0, seed=8)[:6]:
        cfg = kin.at(q)
        fast = evaluate_indices(cfg, constraint, which=which, compiled=True)
        reference = evaluate_indices(cfg, constraint, which=which)
        for got, want in zip(fast, reference, strict=True):
            assert_close(got, want)


@pytest.mark.parametrize("kind", KINDS)
def test_compiled_gradients_match_central_differences(arm, kin, q0, kind):
    constraint = Constraint(ConstraintSpec(kind=kind), kin.at(q0))
    rng = np.random.default_rng(11)
    step = 1e-6
    for q in [rng.uniform(arm.q_lower, arm.q_upper) for _ in range(4)]:
        fast = evaluate_indices(kin.at(q), constraint, compiled=True)
        for i in range(arm.n):
            dq = np.zeros(arm.n)
            dq[i] = step
            plus = evaluate_indices(kin.at(q + dq), constraint, compiled=True)
            minus = evaluate_indices(kin.at(q - dq), constraint, compiled=True)
            assert fast.grad_w_k[i] == pytest.approx((plus.w_k - minus.w_k) / (2 * step), abs=1e-9)
            assert fast.grad_w_r[i] == pytest.approx(
                (plus.w_r - minus.w_r) / (2 * step), rel=1e-5, abs=1e-8
            )


def test_kernel_takes_the_same_kink_tolerance():
    assert _compiled_indices.KINK_TOLERANCE == indices.KINK_TOLERANCE


def test_compiled_svd_and_null_basis_against_numpy():
    rng = np.random.default_rng(3)
    for cols in (3, 4, 6, 7):
        J = rng.normal(size=(3, cols))
        U, sigma, Vt = _compiled_indices.svd3(J)
        np.testing.assert_allclose(sigma, np.linalg.svd(J, compute_uv=False), rtol=1e-14)
        np.testing.assert_allclose(U @ np.diag(sigma) @ Vt, J, atol=1e-14)
        np.testing.assert_allclose(U.T @ U, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(Vt @ Vt.T, np.eye(3), atol=1e-14)
    for m, k in ((1, 4), (2, 4), (3, 4), (1, 7)):
        A = rng.normal(size=(m, k))
        N = _compiled_indices.null_basis(A)
        assert N.shape == (k, k - m)
        np.testing.assert_allclose(A @ N, 0.0, atol=1e-14)
        np.testing.assert_allclose(N.T @ N, np.eye(k - m), atol=1e-14)


def test_compiled_chain_equals_drakes_kinematics(arm, kin, q0):
    chain = CompiledChain(arm)
    for q in configurations(arm, q0, seed=9):
        cfg = kin.at(q)
        Z, p_WE, Jv_WE, J_kp, p_WC, Jv_WC = chain.at(q)
        k = cfg.k
        for got, want in (
            (Z, cfg.axes_W),
            (p_WE, cfg.p_WE),
            (Jv_WE, cfg.Jv_WE),
            (J_kp, cfg.J_kp),
            (p_WC, cfg.p_WC),
            (Jv_WC, cfg.Jv_WC[:, :k]),
        ):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)


@pytest.mark.parametrize("kind", ["plane", "point", "body"])
def test_the_monitor_logs_drakes_kinematics_and_the_numpy_indices(arm, q0, kind):
    """The monitor's metrics (compiled for plane and point) at every logged theta of
    a short run, against Drake's kinematics, the numpy indices and Constraint.residual."""
    from drake_constrained.maths.indices import constrained_jacobian, manipulability
    from drake_constrained.scenario import load_scenario
    from drake_constrained.simulation import simulate
    from drake_constrained.systems.controllers import ControlProblem

    scenario = load_scenario("case1").with_overrides(
        {
            "duration": 0.3,
            "constraint.kind": kind,
            "constraint.H": [[1.0, 0, 0, 0, 0, 0]]
            if kind != "point"
            else [[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0, 0]],
        }
    )
    run = simulate(scenario=scenario, arm=arm)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    constraint = problem.constraint
    moving = np.ptp(run.w_r) > 0 and np.ptp(run.p_e[:, 1]) > 1e-4
    assert moving  # the run goes somewhere: the logs are not one configuration
    for i, q in enumerate(run.theta):
        cfg = problem.kinematics.at(q)
        np.testing.assert_allclose(run.p_e[i], cfg.p_WE, rtol=0, atol=1e-14)
        # theta(0) is a kink of w_k (theta3 = pi/2, w_k ~ 1e-14 m^3 of round-off):
        # there the agreement is relative to the index's scale, ~1e-4 m^3.
        assert run.w_k[i] == pytest.approx(
            manipulability(cfg.J_kp), rel=AGREEMENT, abs=AGREEMENT * 1e-4
        )
        assert run.w_r[i] == pytest.approx(
            manipulability(constrained_jacobian(cfg, constraint).J_rp), rel=AGREEMENT
        )
        np.testing.assert_allclose(run.f[i], constraint.residual(cfg), rtol=0, atol=1e-15)


def test_the_velocity_residuals_of_a_run_are_drakes(arm, q0):
    """simulate()'s A(theta_n) theta_dot_d[n] (compiled for plane and point) against
    Drake's kinematics and Constraint.jacobian, sample by sample."""
    from drake_constrained.scenario import load_scenario
    from drake_constrained.simulation import simulate
    from drake_constrained.systems.controllers import ControlProblem

    scenario = load_scenario("case1").with_overrides(
        {"duration": 0.3, "controller.kind": "qp", "controller.qp_constraint": "velocity"}
    )
    run = simulate(scenario=scenario, arm=arm)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    k = arm.k
    expected = np.array(
        [
            problem.constraint.jacobian(problem.kinematics.at(q)) @ qd[:k]
            for q, qd in zip(run.theta[:-1], run.theta_dot_d, strict=True)
        ]
    )
    assert np.max(np.abs(expected)) > 1e-9  # the velocity row is not held exactly
    np.testing.assert_allclose(run.velocity_residual, expected, rtol=0, atol=1e-16)
