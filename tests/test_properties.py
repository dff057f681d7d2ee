"""Properties on random configurations within the joint limits (hypothesis).

The constraint is anchored at the paper's theta(0), so at a random q the holonomic
residual f(q) is in general far from zero: the controllers' drift feedback is
exercised with large errors, not only the small ones of a closed loop.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from drake_constrained.laws.problem import ControlProblem, StepStatus
from drake_constrained.maths.constraint import (
    Constraint,
    ConstraintKind,
    ConstraintSpec,
    null_space_basis,
)
from drake_constrained.maths.indices import constrained_jacobian, evaluate_indices, manipulability
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import PAPER_THETA0, load_arm
from drake_constrained.systems.controllers.kinematic import KinematicController

ARM = load_arm()
KINDS = [ConstraintKind.PLANE, ConstraintKind.POINT, ConstraintKind.BODY]
# derandomize: CI draws the same examples every run (a failure is reproducible,
# never a coin toss); set derandomize=False locally to explore further.
PROPERTY_SETTINGS = settings(
    max_examples=50,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)

#: A configuration drawn joint by joint between q_lower and q_upper [rad].
configurations = st.tuples(
    *[
        st.floats(float(lo), float(hi), allow_nan=False, allow_infinity=False)
        for lo, hi in zip(ARM.q_lower, ARM.q_upper, strict=True)
    ]
).map(np.array)

#: A small Cartesian vector [m] or [m/s].
small_vectors = st.tuples(*[st.floats(-0.05, 0.05) for _ in range(3)]).map(np.array)


def _problem(kind: ConstraintKind) -> ControlProblem:
    return ControlProblem.create(ARM, ConstraintSpec(kind=kind), PAPER_THETA0)


PROBLEMS = {kind: _problem(kind) for kind in KINDS}


def random_orthogonal(size: int, seed: int) -> np.ndarray:
    """A Haar-random orthogonal matrix (QR of a Gaussian matrix, signs fixed)."""
    rng = np.random.default_rng(seed)
    Q, R = np.linalg.qr(rng.standard_normal((size, size)))
    return Q * np.sign(np.diag(R))


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.value)
@PROPERTY_SETTINGS
@given(q=configurations)
def test_indices_are_finite_and_nonnegative(kind, q):
    problem = PROBLEMS[kind]
    cfg = problem.kinematics.at(q)
    ind = evaluate_indices(cfg, problem.constraint)
    assert np.isfinite(ind.w_k) and ind.w_k >= 0.0
    assert np.isfinite(ind.w_r) and ind.w_r >= 0.0
    assert np.all(np.isfinite(ind.grad_w_k)) and np.all(np.isfinite(ind.grad_w_r))
    # The product of singular values is sqrt(det(J J^T)) (to round-off at scale).
    J_rp = constrained_jacobian(cfg, problem.constraint).J_rp
    assert ind.w_r == pytest.approx(
        np.sqrt(max(np.linalg.det(J_rp @ J_rp.T), 0.0)), rel=1e-6, abs=1e-9
    )


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.value)
@PROPERTY_SETTINGS
@given(q=configurations)
def test_null_space_basis_is_annihilated_and_orthonormal(kind, q):
    problem = PROBLEMS[kind]
    cj = constrained_jacobian(problem.kinematics.at(q), problem.constraint)
    k, m = ARM.k, problem.constraint.m
    assert cj.N.shape == (k, k - m)
    scale = max(1.0, np.abs(cj.A).max())
    np.testing.assert_allclose(cj.A @ cj.N, 0.0, atol=1e-12 * scale)
    np.testing.assert_allclose(cj.N.T @ cj.N, np.eye(k - m), atol=1e-12)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.value)
@PROPERTY_SETTINGS
@given(q=configurations, seed=st.integers(0, 2**32 - 1))
def test_w_r_does_not_depend_on_the_null_space_basis(kind, q, seed):
    """w_r from N Q, Q a random orthogonal (k-m) x (k-m), built here by hand."""
    problem = PROBLEMS[kind]
    cfg = problem.kinematics.at(q)
    constraint = problem.constraint
    k, n, m = ARM.k, ARM.n, constraint.m
    N = null_space_basis(constraint.jacobian(cfg))
    Q = random_orthogonal(k - m, seed)
    S = np.zeros((n, n - m))
    S[:k, : k - m] = N @ Q
    S[k:, k - m :] = np.eye(n - k)
    # Product of singular values: sqrt(det) carries ~1e-10 of round-off at a
    # singularity (q = 0 with the point kind), more than w_r itself there.
    w_r_rotated = float(np.prod(np.linalg.svd(cfg.Jv_WE @ S, compute_uv=False)))
    w_r = evaluate_indices(cfg, constraint).w_r
    assert w_r_rotated == pytest.approx(w_r, rel=1e-9, abs=1e-14)
    # Q really changed the basis (not a test of N against itself).
    if k - m > 1:
        assert not np.allclose(N @ Q, N)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.value)
@PROPERTY_SETTINGS
@given(
    q=configurations,
    offset=small_vectors,
    p_d_dot=small_vectors,
    K_k=st.floats(0.0, 5.0),
    K_r=st.floats(0.0, 0.5),
)
def test_kinematic_command_meets_the_constraint(kind, q, offset, p_d_dot, K_k, K_r):
    """A theta_dot[:k] = -k_c f exactly (and 0 for body), whatever q, p_d and gains."""
    problem = _problem(kind)  # a fresh one: the controller owns its kinematics
    controller = KinematicController(problem, 0.01, K_k=K_k, K_r=K_r)
    cfg = problem.kinematics.at(q)
    theta_dot = controller.command(q, cfg.p_WE + offset, p_d_dot)
    assert np.all(np.isfinite(theta_dot))
    constraint = problem.constraint
    cfg = problem.kinematics.at(q)
    A = constraint.jacobian(cfg)
    f = constraint.residual(cfg)
    residual = A @ theta_dot[: ARM.k] + constraint.gain * f
    # Round-off grows with the command: near a singular J_rp the pseudo-inverse
    # gives huge joint rates (see test_robustness for that failure mode).
    scale = max(1.0, float(np.abs(theta_dot).max()))
    np.testing.assert_allclose(residual, 0.0, atol=1e-9 * scale)
    if kind is ConstraintKind.BODY:
        assert np.all(f == 0.0)
    else:
        assert np.abs(f).max() > 0.0 or np.allclose(q, PAPER_THETA0)


@PROPERTY_SETTINGS
@given(q=configurations)
def test_constraint_anchored_at_q_has_zero_residual_there(q):
    """f(q) = 0 at the anchor, for every anchor (not only theta(0))."""
    kinematics = Kinematics(ARM)
    cfg = kinematics.at(q)
    for kind in (ConstraintKind.PLANE, ConstraintKind.POINT):
        constraint = Constraint(ConstraintSpec(kind=kind), cfg)
        np.testing.assert_array_equal(constraint.residual(cfg), 0.0)
    assert manipulability(cfg.J_kp) >= 0.0


# --- the optimising controllers' commands, called directly through compute(...) ---

#: Anchors near q (so f(q) is small but non-zero) and desired points near p_e(q).
offsets_rad = st.tuples(*[st.floats(-1e-3, 1e-3) for _ in range(7)]).map(np.array)
offsets_m = st.tuples(*[st.floats(-1e-3, 1e-3) for _ in range(3)]).map(np.array)

#: (controller kind, solver, tolerance): every holonomic kind is checked as
#: f(theta + T x) = 0 [m], evaluated here at the next configuration. The sqp holds it
#: to SNOPT's / IPOPT's feasibility tolerance (1e-9 m); the qp's row is its second-order
#: model, so what is left is the third-order term (~1e-8 m) plus OSQP's eps_abs =
#: 1e-6 m/s times T when polishing is unsuccessful. body: the sqp's A(theta~) x = 0,
#: the qp's A(theta) x = 0 [m/s] (OSQP's tolerance: 1e-6).
OPTIMISERS = [
    ("qp", "osqp", 1e-6),
    ("qp", "clarabel", 1e-7),
    ("sqp", "snopt", 1e-8),
    ("sqp", "ipopt", 1e-8),
]


def make_optimiser(kind: str, solver: str, problem: ControlProblem):
    if kind == "qp":
        module = pytest.importorskip("drake_constrained.systems.controllers.qp")
        return module.QpController(problem, 0.01, alpha=0.9, qp_solver=solver)
    module = pytest.importorskip("drake_constrained.systems.controllers.sqp")
    return module.SqpController(problem, 0.01, alpha=0.9, solver=solver)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.value)
@pytest.mark.parametrize(
    "controller, solver, tolerance", OPTIMISERS, ids=[f"{c}-{s}" for c, s, _ in OPTIMISERS]
)
@PROPERTY_SETTINGS
@given(q=configurations, anchor_offset=offsets_rad, target_offset=offsets_m)
def test_optimiser_command_meets_the_constraint(
    kind, controller, solver, tolerance, q, anchor_offset, target_offset
):
    anchor = np.clip(q + anchor_offset, ARM.q_lower, ARM.q_upper)
    problem = ControlProblem.create(ARM, ConstraintSpec(kind=kind), anchor)
    system = make_optimiser(controller, solver, problem)
    constraint, T = problem.constraint, system.period
    cfg = problem.kinematics.at(q)
    A, f, p_e = constraint.jacobian(cfg), constraint.residual(cfg), cfg.p_WE.copy()
    result = system.compute(0.0, q, p_e, np.zeros(3), p_e + target_offset)
    x = result.theta_dot
    assert np.all(np.isfinite(x))
    assume(result.status == StepStatus.OK)  # fallbacks: see test_robustness.py
    k = ARM.k
    if controller == "qp" and not constraint.holonomic:
        residual = A @ x[:k] + constraint.gain * f
    else:
        cfg_next = problem.kinematics.at(q + T * x)
        residual = (
            constraint.residual(cfg_next)
            if constraint.holonomic
            else constraint.jacobian(cfg_next) @ x[:k]
        )
    assert np.abs(residual).max() <= tolerance
