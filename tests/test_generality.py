"""Nothing assumes Baxter: the same properties on Baxter and the Panda, for m = 1, 2, 3,
several constraint joints k and all three constraint kinds.

Each case is (robot, k, kind, m); the constraint point C sits at a generic offset
p_KC on link k (off joint k's axis), H takes m independent rows. Checked: A against
eq. 10 and A N = 0 with N orthonormal, w_r independent of the basis N, the index
gradients against central differences, the serial-chain and q0 checks, and short
closed-loop runs (constraint held, path tracked) through ``simulate``.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from drake_constrained.errors import ValidationError
from drake_constrained.maths.constraint import (
    Constraint,
    ConstraintKind,
    ConstraintSpec,
    adjoint,
)
from drake_constrained.maths.indices import (
    constrained_jacobian,
    evaluate_indices,
    manipulability,
    w_k,
    w_r,
)
from drake_constrained.maths.kinematics import Kinematics, body_jacobian
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import check_scenario, load_scenario
from drake_constrained.scenario_data import from_dict, to_dict
from drake_constrained.simulation import simulate

#: The scenario file each robot's spec and q0 come from.
ROBOT_SCENARIOS = {"baxter": "case1", "panda": "panda_case1"}
ROBOTS = list(ROBOT_SCENARIOS)

#: Generic p_KC [m]: off joint k's axis and off every axis of F_k.
OFFSET = (0.04, 0.03, 0.05)

#: H rows per kind: linear rows for the holonomic kinds, mixed rows for ``body``.
LINEAR_ROWS = ((1, 0, 0, 0, 0, 0), (0, 1, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0))
BODY_ROWS = ((1, 0, 0, 0, 0, 0), (0, 0, 0, 0, 0, 1), (0, 1, 0, 0.2, 0, 0))

#: (k, kind, m): every m, k from 3 to n = 7, each kind.
CASES = [
    (4, "plane", 1),
    (6, "plane", 1),
    (3, "point", 2),
    (5, "point", 2),
    (7, "point", 2),
    (4, "point", 3),
    (4, "body", 1),
    (5, "body", 3),
    (7, "body", 2),
]
CASE_IDS = [f"k{k}-{kind}-m{m}" for k, kind, m in CASES]
FD_STEP = 1e-6


def H_rows(kind: str, m: int) -> tuple[tuple[float, ...], ...]:
    return (BODY_ROWS if kind == "body" else LINEAR_ROWS)[:m]


@functools.cache
def base_scenario(robot: str):
    return load_scenario(ROBOT_SCENARIOS[robot])


def scenario_for(robot: str, k: int, kind: str, m: int, **settings):
    """The robot's scenario with C on link k at OFFSET and the (kind, m) constraint."""
    data = to_dict(base_scenario(robot))
    data["robot"].update(constraint_joint=k, constraint_offset=list(OFFSET))
    data["constraint"].update(kind=kind, H=[list(r) for r in H_rows(kind, m)])
    for path, value in settings.items():
        node = data
        *sections, key = path.split("__")
        for section in sections:
            node = node[section]
        node[key] = value
    return from_dict(data)


@functools.cache
def kinematics_for(robot: str, k: int) -> Kinematics:
    spec = replace(base_scenario(robot).robot, constraint_joint=k, constraint_offset=OFFSET)
    return Kinematics(load_arm(spec))


def test_points(robot: str, count: int = 4) -> list[np.ndarray]:
    """q0 moved by up to 0.3 rad per joint, inside the limits, off every kink of q0."""
    kin_arm = kinematics_for(robot, 4).arm
    q0 = np.array(base_scenario(robot).q0)
    rng = np.random.default_rng(7)
    return [
        np.clip(
            q0 + rng.uniform(-0.3, 0.3, q0.size), kin_arm.q_lower + 0.05, kin_arm.q_upper - 0.05
        )
        for _ in range(count)
    ]


test_points.__test__ = False  # a helper, not a test


def make_constraint(robot: str, k: int, kind: str, m: int) -> tuple[Kinematics, Constraint]:
    kin = kinematics_for(robot, k)
    q0 = np.array(base_scenario(robot).q0)
    spec = ConstraintSpec(kind=ConstraintKind(kind), H=H_rows(kind, m))
    return kin, Constraint(spec, kin.at(q0))


robots = pytest.mark.parametrize("robot", ROBOTS)
cases = pytest.mark.parametrize(("k", "kind", "m"), CASES, ids=CASE_IDS)


@robots
@cases
def test_A_is_eq10_and_N_spans_its_null_space(robot, k, kind, m):
    kin, constraint = make_constraint(robot, k, kind, m)
    Phi = adjoint(np.eye(3), np.array(OFFSET))
    for q in test_points(robot):
        cfg = kin.at(q)
        A = constraint.jacobian(cfg)
        assert A.shape == (m, k)
        eq10 = constraint.H_at(cfg) @ Phi @ body_jacobian(cfg, "K")[:, :k]
        np.testing.assert_allclose(A, eq10, atol=1e-13)
        assert np.linalg.matrix_rank(A) == m
        cj = constrained_jacobian(cfg, constraint)
        assert cj.N.shape == (k, k - m)
        assert cj.S.shape == (cfg.n, cfg.n - m)
        assert cj.J_rp.shape == (3, cfg.n - m)
        np.testing.assert_allclose(A @ cj.N, 0.0, atol=1e-13)
        np.testing.assert_allclose(cj.N.T @ cj.N, np.eye(k - m), atol=1e-13)
        # The joints past k are untouched by S: theta_dot_k+1..n = z's last n - k.
        np.testing.assert_array_equal(cj.S[k:, k - m :], np.eye(cfg.n - k))


@robots
@cases
def test_w_r_does_not_depend_on_the_null_space_basis(robot, k, kind, m):
    kin, constraint = make_constraint(robot, k, kind, m)
    rng = np.random.default_rng(k + 10 * m)
    for q in test_points(robot):
        cfg = kin.at(q)
        cj = constrained_jacobian(cfg, constraint)
        Q, _ = np.linalg.qr(rng.normal(size=(k - m, k - m)))
        Q[:, 0] *= -1.0  # include a reflection: any orthonormal basis
        J_other = np.hstack([cfg.Jv_WE[:, :k] @ cj.N @ Q, cfg.Jv_WE[:, k:]])
        reference = w_r(cfg, constraint)
        assert reference > 1e-4
        assert manipulability(J_other) == pytest.approx(reference, rel=1e-10)


@robots
@cases
def test_gradients_match_central_differences(robot, k, kind, m):
    kin, constraint = make_constraint(robot, k, kind, m)
    for q in test_points(robot, 2):
        indices = evaluate_indices(kin.at(q), constraint)
        fd_k, fd_r = np.empty(q.size), np.empty(q.size)
        for i in range(q.size):
            step = np.zeros(q.size)
            step[i] = FD_STEP
            hi, lo = kin.at(q + step), kin.at(q - step)
            fd_k[i] = (w_k(hi) - w_k(lo)) / (2 * FD_STEP)
            fd_r[i] = (w_r(hi, constraint) - w_r(lo, constraint)) / (2 * FD_STEP)
        scale_k = max(np.abs(fd_k).max(), 1e-6)
        np.testing.assert_allclose(indices.grad_w_k, fd_k, rtol=0, atol=1e-6 * scale_k)
        np.testing.assert_allclose(indices.grad_w_r, fd_r, rtol=0, atol=1e-6 * np.abs(fd_r).max())
        # Joints past k do not move F_k.
        np.testing.assert_array_equal(indices.grad_w_k[k:], 0.0)


@robots
@pytest.mark.parametrize("k", [1, 2, 3])
def test_w_k_vanishes_when_k_is_at_most_3(robot, k):
    # F_k's origin lies on joint k's axis, so J_kp (3 x k) has a zero column: with
    # k <= 3 it has rank < 3 and w_k = 0 for every arm.
    kin = kinematics_for(robot, k)
    for q in test_points(robot):
        cfg = kin.at(q)
        np.testing.assert_array_equal(cfg.J_kp[:, k - 1], 0.0)
        assert w_k(cfg) < 1e-15


@robots
@pytest.mark.parametrize("k", [6, 7])
def test_pinning_a_point_of_link_6_or_7_leaves_the_end_effector_on_a_sphere(robot, k):
    # m = 3 pins C: links 1..k can only turn about C, and on both arms the end-effector
    # lies on joint 7's axis, so p_E moves as omega x (p_E - p_C): J_rp has rank 2.
    kin, constraint = make_constraint(robot, k, "point", 3)
    for q in test_points(robot):
        cfg = kin.at(q)
        J_rp = constrained_jacobian(cfg, constraint).J_rp
        sigma = np.linalg.svd(J_rp, compute_uv=False)
        assert sigma[1] > 1e-2 and sigma[2] < 1e-12
        assert w_r(cfg, constraint) < 1e-13


def test_panda_w_k_vanishes_at_k4_but_not_at_k5():
    # The Panda's shoulder is spherical (axes 1-3 meet at one point S) and F_4's
    # origin is on joint 4's axis: p_4 moves as omega x (p_4 - S), rank 2.
    # Baxter's shoulder offsets (69 mm) give it a nonzero w_k at k = 4.
    for q in test_points("panda"):
        assert w_k(kinematics_for("panda", 4).at(q)) < 1e-15
        assert w_k(kinematics_for("panda", 5).at(q)) > 1e-3
        assert w_k(kinematics_for("baxter", 4).at(test_points("baxter")[0])) > 1e-5


@robots
@cases
def test_kinematic_closed_loop_holds_the_constraint_and_tracks(robot, k, kind, m):
    scenario = scenario_for(robot, k, kind, m, duration=2.0, controller__K_r=0.3)
    arm = check_scenario(scenario)
    result = simulate(scenario=scenario, arm=arm)
    summary = result.summary
    assert summary.steps == 200
    assert summary.solver_failures == 0
    assert summary.joint_limit_violations == 0
    # Every command satisfies the constraint at velocity level exactly:
    # A theta_dot = -k_c f (holonomic kinds) or A theta_dot = 0 (body).
    target = -scenario.constraint.gain * result.f[:-1] if kind != "body" else 0.0
    np.testing.assert_allclose(result.velocity_residual, target, rtol=0, atol=1e-10)
    # Holonomic kinds: |f| [m] is then the Euler step's O(T^2) drift that k_c keeps
    # down, ~T |a_C| / (2 k_c) <= 10 um at these speeds; body: |A theta_dot| [m/s].
    assert summary.constraint_violation_max < (2e-5 if kind != "body" else 1e-10)
    # The path moves ~10 mm in 2 s; exact Cartesian velocity tracking leaves only the
    # Euler error of one step.
    assert summary.tracking_error_max_m < 1e-4
    assert summary.W_r > 0


@robots
def test_the_trajectory_starts_at_the_robots_own_end_effector(robot):
    scenario = replace(base_scenario(robot), duration=0.05)
    result = simulate(scenario=scenario)
    kin = kinematics_for(robot, scenario.robot.constraint_joint)
    np.testing.assert_allclose(result.p_d[0], kin.at(np.array(scenario.q0)).p_WE, atol=1e-12)


def test_joints_out_of_chain_order_are_refused():
    spec = base_scenario("panda").robot
    names = list(spec.joint_names)
    names[2], names[3] = names[3], names[2]
    with pytest.raises(ValidationError, match=r"robot\.joint_names\[4\].*serial chain"):
        load_arm(replace(spec, joint_names=tuple(names)))


def test_an_end_effector_upstream_of_the_last_joint_is_refused():
    spec = replace(base_scenario("panda").robot, end_effector_frame="panda_link5")
    with pytest.raises(ValidationError, match="robot.end_effector_frame"):
        load_arm(spec)


def test_another_robot_must_give_its_own_q0():
    data = to_dict(base_scenario("panda"))
    del data["q0"]
    with pytest.raises(ValidationError, match="q0"):
        from_dict(data)


@pytest.mark.parametrize("name", ["panda_case1", "panda_surgery"])
def test_inspect_reads_the_robot_q0_and_constraint_from_a_scenario(name, capsys):
    import json

    from drake_constrained.cli import run

    assert run(["inspect", "--json", "--scenario", name]) == 0
    info = json.loads(capsys.readouterr().out)
    scenario = load_scenario(name)
    kin = Kinematics(load_arm(scenario.robot))
    cfg = kin.at(np.array(scenario.q0))
    np.testing.assert_allclose(info["q"], scenario.q0)
    np.testing.assert_allclose(info["p_e"], cfg.p_WE, atol=1e-12)
    np.testing.assert_allclose(info["p_c"], cfg.p_WC, atol=1e-12)
    m = len(scenario.constraint.H)
    assert info["constraint_kind"] == scenario.constraint.kind.value
    assert np.array(info["constraint_jacobian"]).shape == (m, scenario.robot.constraint_joint)


@robots
@pytest.mark.parametrize(("k", "kind", "m"), [(4, "plane", 1), (5, "point", 2), (4, "point", 3)])
def test_sqp_closed_loop_holds_the_constraint_in_its_tube(robot, k, kind, m):
    scenario = scenario_for(robot, k, kind, m, duration=1.0, controller__kind="sqp")
    summary = simulate(scenario=scenario, arm=check_scenario(scenario)).summary
    assert summary.solver_failures == 0
    # Position-level constraint (40) at every step: no drift at all.
    assert summary.constraint_violation_max < 1e-8
    # Inside the per-axis tube of half-width delta (39), so |e| <= sqrt(3) delta.
    delta = scenario.controller.delta
    assert summary.tracking_error_max_axis_m <= delta + 1e-8  # solver feasibility tol
    assert summary.tracking_error_max_m <= np.sqrt(3) * (delta + 1e-8)
