"""The kinematic law's compiled step (maths/kinematic_step.py) against the numpy
law it replaces (laws/kinematic.py, ``compiled=False``): the same command to
round-off, in and out of the closed loop; the kinds it does not cover stay on numpy."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from drake_constrained.laws import kinematic as law
from drake_constrained.laws.kinematic import KinematicLaw
from drake_constrained.laws.problem import ControlProblem, speed_limit
from drake_constrained.maths.constraint import ConstraintSpec
from drake_constrained.maths.kinematic_step import min_norm_solve, pseudo_inverse
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers.kinematic import KinematicController

#: Constraints the compiled step covers: the paper's plane, a line (m = 2), a point.
WORLD_KINDS = {
    "plane": ConstraintSpec(kind="plane"),
    "line": ConstraintSpec(kind="point", H=((1, 0, 0, 0, 0, 0), (0, 0, 1, 0, 0, 0))),
    "point": ConstraintSpec(kind="point"),
}


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("case1")


@pytest.fixture(scope="module")
def problems(arm, scenario):
    return {
        name: ControlProblem.create(arm, spec, scenario.q0) for name, spec in WORLD_KINDS.items()
    }


def configurations(problem, rng, count):
    """theta [rad]: theta(0) (a kink of w_k: J_kp singular, the paper's start),
    1e-6 rad from it (the kink branch's tolerance), a straightened elbow (theta_4
    ~ 0) and draws well inside the limits."""
    arm, q0 = problem.arm, problem.q0
    out = [q0.copy(), q0 + 1e-6 * rng.standard_normal(arm.n)]
    elbow = q0.copy()
    elbow[3] = 1e-3
    out.append(elbow)
    mid, half = 0.5 * (arm.q_lower + arm.q_upper), 0.5 * (arm.q_upper - arm.q_lower)
    out += [mid + 0.6 * half * rng.uniform(-1, 1, arm.n) for _ in range(count)]
    return out


def desired(problem, theta, rng):
    """p_d [m] a few mm off p_e(theta), p_d_dot [m/s] (W)."""
    p_e = problem.kinematics.at(theta).p_WE
    return p_e + 0.003 * rng.standard_normal(3), 0.02 * rng.standard_normal(3)


def relative_difference(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def own_round_off(problem, reference, theta, p_d, p_d_dot, previous, expected, rng):
    """How far the numpy law's command moves [rad/s] when theta moves by round-off
    (a few ulps, three draws): the size of a difference that is round-off. The
    command is often small against its parts (theta_c, the position correction,
    u_p through J_rp^+ cancel to ~0.02 rad/s near theta(0)), so ~1e-12 of it."""
    return max(
        np.max(
            np.abs(
                law.command(
                    problem,
                    reference,
                    theta * (1.0 + 4e-16 * rng.standard_normal(theta.size)),
                    p_d,
                    p_d_dot,
                    previous,
                )
                - expected
            )
        )
        for _ in range(3)
    )


#: (K_k, K_r): the paper's Table 2 and a large K_r (the bounded law's domain).
GAINS = [(0.0, 0.0), (1.0, 0.0), (0.0, 0.3), (5.0, 0.5), (0.0, 20.0)]


@pytest.mark.parametrize("kind", sorted(WORLD_KINDS))
@pytest.mark.parametrize(
    "null_space, rate_limit, servo",
    [
        ("gradient", False, False),
        ("bounded", False, False),
        ("bounded", True, False),
        ("bounded", True, True),
        ("bounded", False, True),
    ],
)
def test_compiled_command_is_the_numpy_law(problems, kind, null_space, rate_limit, servo):
    problem = problems[kind]
    rng = np.random.default_rng(11)
    limit = speed_limit(problem.arm, 0.5)
    for theta in configurations(problem, rng, 12):
        p_d, p_d_dot = desired(problem, theta, rng)
        previous = 0.2 * rng.standard_normal(problem.arm.n) if rate_limit else None
        for K_k, K_r in GAINS:
            reference = KinematicLaw(
                period=0.01,
                K_p=np.array(law.PAPER_KP),
                speed_limit=limit,
                K_k=K_k,
                K_r=K_r,
                null_space=null_space,
                acceleration_bound=3.0 if rate_limit else np.inf,
                servo=(100.0, 0.001) if servo else None,
                compiled=False,
            )
            fast = replace(reference, compiled=True)
            expected = law.command(problem, reference, theta, p_d, p_d_dot, previous)
            got = law.command(problem, fast, theta, p_d, p_d_dot, previous)
            # 1e-12 of the command, or within 10x of what round-off in theta
            # alone does to the numpy law (measured: the differences are 0.1-3x it).
            spread = own_round_off(problem, reference, theta, p_d, p_d_dot, previous, expected, rng)
            tolerance = max(1e-12 * np.max(np.abs(expected)), 10.0 * spread)
            assert np.max(np.abs(got - expected)) <= tolerance, (theta, K_k, K_r)


def test_pieces_agree_with_numpy():
    rng = np.random.default_rng(5)
    for shape in ((1, 7), (2, 7), (3, 4), (6, 7), (4, 7)):
        M = rng.standard_normal(shape)
        r = rng.standard_normal(shape[0])
        expected = np.linalg.lstsq(M, r, rcond=None)[0]
        assert np.allclose(min_norm_solve(M, r), expected, rtol=1e-13, atol=1e-14)
    for columns in (3, 4, 6):
        J = rng.standard_normal((3, columns))
        assert np.allclose(pseudo_inverse(J), np.linalg.pinv(J), rtol=1e-13, atol=1e-14)
    # Rank deficient: numpy's cutoff drops the zero singular value as pinv does.
    J = rng.standard_normal((3, 2)) @ rng.standard_normal((2, 5))
    assert np.allclose(pseudo_inverse(J), np.linalg.pinv(J), rtol=1e-9, atol=1e-9)


def test_the_gains_are_read_every_step(problems):
    """set_gain (the K_k / K_r ports, MeshCat's sliders) between two compiled steps."""
    problem = problems["plane"]
    rng = np.random.default_rng(2)
    fast = KinematicController(problem, 0.01, null_space="bounded")
    numpy_law = KinematicController(problem, 0.01, null_space="bounded")
    numpy_law.compiled = False
    theta = problem.q0 + 0.05 * rng.standard_normal(7)
    p_d, p_d_dot = desired(problem, theta, rng)
    before = fast.command(theta, p_d, p_d_dot)
    for controller in (fast, numpy_law):
        controller.set_gain("K_r", 2.0)
    after = fast.command(theta, p_d, p_d_dot)
    assert np.max(np.abs(after - before)) > 1e-3  # the gain moved the command
    assert relative_difference(after, numpy_law.command(theta, p_d, p_d_dot)) < 1e-12


def run(arm, scenario, compiled, monkeypatch, **overrides):
    with monkeypatch.context() as patch:
        if not compiled:
            patch.setattr(law, "compiled_applies", lambda problem, law: False)
        return simulate(scenario=load_scenario("case1", overrides), arm=arm)


@pytest.mark.parametrize(
    "overrides",
    [
        {"controller.K_k": 5.0, "controller.K_r": 0.5},
        {
            "controller.null_space": "bounded",
            "controller.K_r": 4.0,
            "internal_loop.kind": "dynamic",
        },
    ],
    ids=["gradient-ideal", "bounded-dynamic"],
)
def test_closed_loop_runs_agree(arm, scenario, monkeypatch, overrides):
    """A 3 s run compiled against the numpy law: per-step differences of ~1e-15
    rad/s, integrated over 300 steps of a contracting loop (K_p, k_c > 0) and the
    indices' ascent (not contracting along the self-motion), stay far below the
    1e-9 rad asked here (a lost step or a changed branch would move theta by
    ~1e-3)."""
    overrides = {"duration": 3.0, "controller.kind": "kinematic", **overrides}
    fast = run(arm, scenario, True, monkeypatch, **overrides)
    reference = run(arm, scenario, False, monkeypatch, **overrides)
    assert np.max(np.abs(fast.theta - reference.theta)) < 1e-9
    assert fast.summary.W_r == pytest.approx(reference.summary.W_r, rel=1e-9)


@pytest.mark.parametrize("kind", ["body", "rcm"])
def test_other_kinds_stay_on_numpy(arm, scenario, monkeypatch, kind):
    spec = ConstraintSpec(kind=kind) if kind == "body" else ConstraintSpec(kind="rcm")
    problem = ControlProblem.create(arm, spec, scenario.q0)
    controller = KinematicController(problem, 0.01, K_r=0.3, null_space="bounded")
    assert not law.compiled_applies(problem, controller.law)

    def fail(*arguments):
        raise AssertionError("the compiled step ran")

    monkeypatch.setattr(law, "kinematic_step", fail)
    theta = scenario.q0
    command = controller.command(theta, problem.kinematics.at(theta).p_WE, np.zeros(3))
    assert np.all(np.isfinite(command))


def test_python_servo_stays_on_numpy(problems, monkeypatch):
    """Behind ``dynamic-python`` the Coriolis feed-forward needs Drake's plant."""
    controller = KinematicController(problems["plane"], 0.01, K_r=0.3, null_space="bounded")
    controller.feed_forward_servo(100.0, 0.001, compensates_coriolis=False)
    assert not law.compiled_applies(controller.problem, controller.law)
    controller.feed_forward_servo(100.0, 0.001, compensates_coriolis=True)
    assert law.compiled_applies(controller.problem, controller.law)
