"""controller.reconfigure: the search, the decision, the heading step, the settings.

The decision is checked on case I at alpha = 0.5, where docs/optimal.md's global
search found a family 13 % above the SQP's (theta2 ~ +0.45, theta3 ~ 2.72, theta5
~ +1.97 rad at t = 1 s), and at alpha = 1, where the SQP's own family is optimal;
the heading's journey is checked with the horizon program's own feasibility check
(horizon/task.check_feasibility: tube, f, speeds, limits on every knot); the
Context tests of tests/test_systems.py run with ``reconfigure: auto`` too (KINDS).
The 40 s runs against the global optimum are behind ``-m long``.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pydrake.systems.analysis import InitializeParams, ResetIntegratorFromFlags, Simulator

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.starts import arrival_distance, estimate_start
from drake_constrained.horizon.task import check_feasibility, restrict
from drake_constrained.laws import reconfigure as law
from drake_constrained.laws.reconfigure import Prediction, decide
from drake_constrained.laws.step_problem import StepBox, Tube
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram, simulate
from drake_constrained.systems.controllers import reconfigure_plan as planning
from drake_constrained.systems.step_times import StepTimes

#: docs/optimal.md: the family the global search lands in (case I, t = 1 s) [rad].
PAYING_FAMILY_AT_1S = {1: 0.45, 2: 2.72, 4: 1.97}
#: docs/optimal.md: the SQP's J over 40 s, case I, alpha 0.5 [m^3 s].
SQP_J_CASE1_HALF = 1.682411


def reconfiguring(case="case1", alpha=0.5, **more):
    """The scenario of the reconfiguring SQP on daqp, ``more`` overrides on top."""
    overrides = {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.alpha": alpha,
        "controller.reconfigure": "auto",
        **more,
    }
    return load_scenario(case, overrides)


def controller(case="case1", alpha=0.5, **more):
    return build_diagram(reconfiguring(case, alpha, **more)).wiring.controller


@pytest.fixture(scope="module")
def plan_half():
    """The search and the first decision of case I, alpha 0.5, over the whole task."""
    c = controller()
    steps = int(round(c.task_duration / c.period))
    plan = planning.plan_reconfiguration(
        c.step_problem, c._heading, c.path_preview, 0.0, c.problem.q0, steps
    )
    return c, plan


def test_the_decision_heads_for_the_family_that_pays(plan_half):
    c, plan = plan_half
    choice = decide(plan.predictions, 0)
    assert choice != 0
    family = plan.families[choice]
    at_1s = family.at(int(round(1.0 / c.period)))
    for joint, value in PAYING_FAMILY_AT_1S.items():
        assert abs(at_1s[joint] - value) < 0.1, (joint, at_1s)
    # Staying is predicted as the SQP's own run (docs/optimal.md), within 0.5 %,
    # and the family's prediction is the ~13 % the global optimum gains, within 2 %.
    stay = plan.predictions[0].value
    assert abs(stay / SQP_J_CASE1_HALF - 1) < 5e-3
    assert 1.11 < plan.predictions[choice].value / stay < 1.15
    # The two parts of the search are timed within its whole.
    parts = plan.families_wall_time_s + plan.rollouts_wall_time_s
    assert 0 < plan.rollouts_wall_time_s and parts <= plan.search_wall_time_s
    assert 0 < plan.search_cpu_time_s


def test_a_journey_keeps_every_constraint_at_every_knot(plan_half):
    c, plan = plan_half
    choice = decide(plan.predictions, 0)
    family = plan.families[choice]
    steps = int(round(c.task_duration / c.period))
    task = planning.horizon_task(c.step_problem, c.path_preview, 0.0, c.problem.q0, steps)
    target = np.where(family.active, family.at(100), task.q0)
    journey = law.rollout(c._heading, task, target, family.active)
    assert journey is not None and len(journey) > 100
    piece = restrict(task, 0, len(journey) - 1)
    feasibility = check_feasibility(piece, journey)
    assert feasibility.ok, feasibility
    # It moved a long way (docs/optimal.md: theta3 1.57 -> 2.9 rad in ~3 s).
    assert np.abs(journey[-1] - journey[0]).max() > 1.0


def test_a_spread_revisit_predicts_what_the_whole_rollouts_predict(plan_half):
    # The revisit spread over steps (a few rollout steps per call, its progress a
    # plain vector) against the whole rollouts of the search (law.rollout's knots,
    # starts.estimate_start's trapezoid): the same journeys, J to rounding, the
    # same decision; a family whose ridge is below a prediction already made is
    # not rolled out, and a journey whose J so far plus its ridge after falls
    # below what it must beat is dropped (neither could be the best).
    c, plan = plan_half
    spread = planning.SpreadRevisit(c.step_problem, c._heading, c.path_preview)
    r = spread.begin(plan, 0.0, c.problem.q0)
    slices = 0
    while not spread.done(r):
        before = r.copy()
        advanced = spread.advance(plan, r, 3)
        np.testing.assert_array_equal(r, before)  # a new vector: the Context's own
        r = advanced
        slices += 1
    assert slices > 100  # spread indeed: the journeys are hundreds of steps
    predictions = spread.predictions(plan, r)
    assert decide(predictions, 0) == decide(plan.predictions, 0) != 0
    skipped = 0
    for whole, part in zip(plan.predictions, predictions, strict=True):
        if part.reason in ("ridge below a prediction", "cannot pay"):
            # Not rolled out, or not to its end: the whole journey could not win.
            skipped += 1
            assert whole.value < max(p.value for p in predictions)
            continue
        assert part.reason == whole.reason
        np.testing.assert_array_equal(part.arrival, whole.arrival)
        if np.isfinite(whole.value):
            assert abs(part.value / whole.value - 1) < 1e-12
    assert skipped >= 1


def test_a_revisits_ridge_tails_are_ridge_after(plan_half):
    # The journeys' bound (SpreadRevisit._cannot_pay) takes each family's ridge
    # from knot M on from suffix sums made once: horizon.starts.ridge_after's
    # interpolation and trapezoid, asked at every M.
    from drake_constrained.horizon.starts import ridge_after

    c, plan = plan_half
    spread = planning.SpreadRevisit(c.step_problem, c._heading, c.path_preview)
    r = spread.begin(plan, 0.0, c.problem.q0)
    task, families = spread._task(plan, r)
    checked = 0
    for i, family in enumerate(families):
        if not np.isfinite(family.values).any():
            continue
        for M in (1, 7, 100, task.N // 2, task.N - 1):
            expected = ridge_after(task, M, family)
            assert spread._ridge_tail(task, families, i, M) == pytest.approx(expected, rel=1e-12)
            checked += 1
    assert checked >= 10


@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_the_revisits_index_score_and_end_effector_are_the_numpy_ones(plan_half, alpha):
    # What a spread revisit's journeys evaluate per knot, compiled: g = a_k w_k +
    # a_r w_r against horizon.task.index_values (Drake's kinematics, numpy's SVDs),
    # and the look-ahead tube's p_WE against Drake's kinematics, on configurations
    # around theta(0).
    import dataclasses

    from drake_constrained.horizon.task import index_values

    c, plan = plan_half
    task = dataclasses.replace(
        planning.horizon_task(c.step_problem, c.path_preview, 0.0, c.problem.q0, 10),
        alpha=alpha,
        weights=(alpha, 1.0 - alpha),
    )
    score = law.IndexScore(task.problem, task.weights, task.kink_branch)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = c.problem.q0 + rng.uniform(-0.6, 0.6, c.problem.arm.n)
        wk, wr = index_values(task, q[None, :])
        expected = alpha * wk[0] + (1.0 - alpha) * wr[0]
        assert expected > 0
        assert score(q) == pytest.approx(expected, rel=1e-10)
        np.testing.assert_allclose(
            c._heading.end_effector(q), c.problem.kinematics.at(q).p_WE, rtol=0, atol=1e-14
        )


def test_a_heading_step_keeps_a_rate_limited_box_and_the_exact_tube(problem):
    # As behind the dynamic loop's servo: the rate limit a_max T per step, and the
    # look-ahead tube that lets a rate-limited arm stop at the tube's wall.
    from drake_constrained.laws.problem import IndexScales, ServoLag, lookahead_time
    from drake_constrained.laws.step_problem import StepObjective, StepProblem

    T, a_max, delta = 0.01, 1.2, 1e-3
    step_problem = StepProblem.create(
        problem, T, np.full(7, 0.5), delta, StepObjective(0.5, IndexScales(1.0, 1.0)), a_max
    )
    tau = lookahead_time(problem, T, delta, a_max, ServoLag.of(100.0, 0.001, T))
    tube = Tube(delta, tau)
    heading = law.HeadingStep(step_problem)
    kin = problem.kinematics
    q = problem.q0.copy()
    target = q + np.array([0.5, 1.0, 1.2, 0.1, 3.0, -0.5, 0.0])
    active = np.array([True] * 6 + [False])
    previous = np.zeros(7)
    p_d = kin.at(q).p_WE.copy()  # a fixed point: the tube does not move
    box = StepBox(problem.arm, T, np.full(7, 0.5), a_max)
    kept = 0
    for _ in range(200):
        lower, upper, _ = box.bounds(q, T, previous)
        bounds = tube.position_bounds(kin.at(q).p_WE, p_d, np.zeros(3), T)
        x = heading.step(q, T, target, active, bounds, (lower, upper))
        if x is None:
            break
        kept += 1
        assert np.all(x >= lower) and np.all(x <= upper)
        assert np.abs(x - previous).max() <= a_max * T * (1 + 1e-9)
        q = q + T * x
        cfg = kin.at(q)
        assert np.abs(cfg.p_WE - p_d).max() <= delta
        assert np.abs(problem.constraint.residual(cfg)).max() <= law.RESIDUAL_LIMIT
        previous = x
    assert kept == 200
    # It did move towards the target.
    assert (
        np.linalg.norm((q - target)[active]) < np.linalg.norm((problem.q0 - target)[active]) - 0.1
    )


@pytest.mark.parametrize("with_guess", [False, True])
def test_the_compiled_heading_step_is_the_numpy_loop_to_round_off(problem, with_guess):
    # maths/heading_qp.heading_step against HeadingStep's numpy loop (daqp.solve,
    # numpy's products and einsum): the same command at every step of a journey in
    # the plain tube, with and without the previous command as the guess of the
    # first solve's second-order row, and each kept step inside the tube and on
    # the plane by Drake's own kinematics.
    from drake_constrained.laws.problem import IndexScales
    from drake_constrained.laws.step_problem import StepObjective, StepProblem

    T, delta = 0.01, 1e-3
    step_problem = StepProblem.create(
        problem, T, np.full(7, 0.5), delta, StepObjective(0.5, IndexScales(1.0, 1.0))
    )
    compiled, numpy_loop = law.HeadingStep(step_problem), law.HeadingStep(step_problem)
    if not compiled.compiled:
        pytest.skip("daqp's C interface is not available")
    numpy_loop.compiled = False
    kin = problem.kinematics
    q = problem.q0.copy()
    target = q + np.array([0.5, 1.0, 1.2, 0.1, 3.0, -0.5, 0.0])
    active = np.array([True] * 6 + [False])
    p_d = kin.at(q).p_WE.copy()
    box = StepBox(problem.arm, T, np.full(7, 0.5))
    steps, previous = 0, np.zeros(7)
    for _ in range(150):
        lower, upper, _ = box.bounds(q, T)
        bounds = Tube(delta).plain(p_d)
        guess = previous if with_guess else None
        aimed = np.where(active, target, q)  # as the controller aims: theta where inactive
        x = compiled.step(q, T, aimed, active, bounds, (lower, upper), guess=guess)
        reference = numpy_loop.step(q, T, aimed, active, bounds, (lower, upper), guess=guess)
        assert (x is None) == (reference is None)
        if x is None:
            break
        np.testing.assert_allclose(x, reference, rtol=0, atol=1e-12)
        # The ideal loop's whole heading in one call: the box, tube and target made
        # inside it, and the distance to the target.
        plain, distance = compiled.plain_step(q, box, target, active, p_d, delta, guess)
        np.testing.assert_allclose(plain, reference, rtol=0, atol=1e-12)
        assert distance == pytest.approx(np.linalg.norm((q - target)[active]), rel=1e-12)
        q, previous = q + T * x, x
        cfg = kin.at(q)
        assert np.abs(cfg.p_WE - p_d).max() <= delta
        assert np.abs(problem.constraint.residual(cfg)).max() <= law.RESIDUAL_LIMIT
        steps += 1
    assert steps == 150


@pytest.fixture(scope="module")
def behind_servo():
    """The controller behind Drake's servo (its torque rows), case I, alpha 0.5, and
    the families of the search over the whole task."""
    from drake_constrained.horizon.families import find_families

    c = controller(**{"internal_loop.kind": "dynamic"})
    steps = int(round(c.task_duration / c.period))
    task = planning.horizon_task(c.reconfigure_problem, c.path_preview, 0.0, c.problem.q0, steps)
    reference = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    families = find_families(task, reference, times=[1.0, 0.5 * task.N * task.period], cheap=True)
    return c, task, families


def _s1_gravity_share(arm, q):
    """|gravity's torque| / effort limit on Baxter's s1 at q, from the plant itself."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(q))
    tau_g = plant.CalcGravityGeneralizedForces(context)[arm.v_indices]
    limits = np.array(
        [plant.get_joint_actuator(i).effort_limit() for i in plant.GetJointActuatorIndices()]
    )
    return abs(tau_g[1]) / limits[1]


def test_behind_the_servo_the_effort_limits_stop_the_heading_to_the_paying_family(behind_servo):
    # docs/reconfigure.md: the paying family's ridge asks ~0.99 of s1's limit for
    # gravity alone; gravity's rows (0.95 of it) stop the heading before it.
    c, task, families = behind_servo
    servo = c._servo_model()
    assert servo is not None and np.isfinite(servo[1]) and servo[2].lookahead > 0
    paying = [
        f
        for f in families[1:]
        if np.isfinite(f.values).any()
        and estimate_start(task, task.q0[None, :], f)
        > 1.02 * estimate_start(task, task.q0[None, :], families[0])
    ]
    assert paying
    for f in paying:
        ridge = f.ridge[np.all(np.isfinite(f.ridge), axis=1)]
        assert max(_s1_gravity_share(c.problem.arm, q) for q in ridge) > 0.95
    f = paying[0]
    target = np.where(f.active, f.at(100), task.q0)
    # In the ideal loop it arrives; as behind the servo the rows stop it.
    assert law.rollout(c._heading, task, target, f.active) is not None
    with pytest.raises(law.EffortLimited) as stop:
        law.rollout(c._heading, task, target, f.active, None, servo)
    assert 0 < stop.value.time < 5.0
    assert _s1_gravity_share(c.problem.arm, stop.value.configuration) > 0.9


def _gravity_shares(arm, q):
    """|gravity's torque| / effort limit per actuator at q: Drake's
    CalcGravityGeneralizedForces at each actuated joint's velocity index."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(q))
    tau_g = plant.CalcGravityGeneralizedForces(context)
    shares = []
    for i in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(i)
        if actuator.effort_limit() > 0 and np.isfinite(actuator.effort_limit()):
            shares.append(abs(tau_g[actuator.joint().velocity_start()]) / actuator.effort_limit())
    return np.array(shares)


def test_behind_the_servo_the_search_returns_only_families_gravity_allows(behind_servo):
    # find_families with gravity as a constraint of its slices (the servo's
    # ServoTorque gravity, 0.95 of each limit): every ridge point of every family
    # returned keeps it (checked on Drake's plant, not through ServoTorque), where
    # the search without it returns families that do not.
    from drake_constrained.horizon.families import find_families
    from drake_constrained.laws.servo_torque import GRAVITY_MARGIN

    c, task, unconstrained = behind_servo
    arm = c.problem.arm

    def worst(family):
        ridge = family.ridge[np.all(np.isfinite(family.ridge), axis=1)]
        return max(_gravity_shares(arm, q).max() for q in ridge)

    assert max(worst(f) for f in unconstrained) > 1.0 - GRAVITY_MARGIN
    load = planning.gravity_load(c._servo_torque())
    reference = np.repeat(task.q0[None, :], task.N + 1, axis=0)
    families = find_families(
        task, reference, times=[1.0, 0.5 * task.N * task.period], cheap=True, load=load
    )
    assert families[0].label == "sqp" and np.isfinite(families[0].values).any()
    for f in families:
        assert worst(f) <= (1.0 - GRAVITY_MARGIN) * (1 + 1e-6), f.label


def test_a_heading_step_behind_the_servo_keeps_its_torque_rows(behind_servo):
    c, task, families = behind_servo
    torque, a_max, tube = c._servo_model()
    f = families[1]
    target = np.where(f.active, f.at(100), task.q0)
    box = StepBox(c.problem.arm, task.period, task.speed, a_max)
    q, previous, T = task.q0.copy(), np.zeros(7), task.period
    for n in range(60):
        lower, upper, _ = box.bounds(q, T, previous)
        rows = torque.rows_for(q, previous, q, T)
        p_e = c.problem.kinematics.at(q).p_WE
        bounds = tube.position_bounds(p_e, task.p_d[n + 1], (task.p_d[n + 1] - task.p_d[n]) / T, T)
        x = c._heading.step(q, T, target, f.active, bounds, (lower, upper), rows)
        assert x is not None
        # The servo's request for x, from Drake's M, C v and gravity at its first
        # plant step (ServoTorque.request, not the rows): within the limits.
        request = torque.request(q + torque.time_step * previous, previous, x)
        assert np.all(np.abs(request) <= torque.limits * (1 + 1e-9))
        value = rows.matrix @ x
        assert np.all(value <= rows.upper + 1e-6) and np.all(value >= rows.lower - 1e-6)
        q, previous = q + T * x, x
    assert np.linalg.norm((q - target)[f.active]) < np.linalg.norm((task.q0 - target)[f.active])


def test_the_rollouts_keep_a_torque_reserve_where_the_step_margin_alone_passes():
    # Case I, alpha 0.5, 1.03x Baxter's limits, gravity's margin 0.01: the journey
    # to family-1 passes the rows at the step's own margin (0.005) with the request
    # at its bound for seconds; the real loop then fell back for 5.8 s and left the
    # tube by 65 delta. The rollouts' model keeps ROLLOUT_TORQUE_MARGIN and refuses
    # it, so the decision stays.
    from drake_constrained.laws.servo_torque import TORQUE_MARGIN

    c = controller(
        **{
            "internal_loop.kind": "dynamic",
            "internal_loop.effort_limit_scale": 1.03,
            "internal_loop.gravity_margin": 0.01,
        }
    )
    steps = int(round(c.task_duration / c.period))
    plan = c.search_plan(0.0, c.problem.q0, steps)
    labels = [f.label for f in plan.families]
    family = plan.families[labels.index("family-1")]
    by_label = {p.label: p for p in plan.predictions}
    assert by_label["family-1"].reason == "effort limits"
    assert law.decide(plan.predictions, 0, c.reconfigure_margin) == 0

    torque, a_max, tube = c._servo_model()
    own = c._servo_torque()
    assert own.margin == TORQUE_MARGIN and torque.margin == law.ROLLOUT_TORQUE_MARGIN
    q, v = c.problem.q0, np.full(c.problem.arm.n, 0.1)
    own_rows, reserved = own.rows_for(q, v, q, c.period), torque.rows_for(q, v, q, c.period)
    r = own.rows.size
    shift = (law.ROLLOUT_TORQUE_MARGIN - TORQUE_MARGIN) * own.limits
    np.testing.assert_allclose(reserved.upper[:r], own_rows.upper[:r] - shift, atol=1e-9)
    np.testing.assert_allclose(reserved.lower[:r], own_rows.lower[:r] + shift, atol=1e-9)
    np.testing.assert_array_equal(reserved.upper[r:], own_rows.upper[r:])

    task = planning.horizon_task(c.reconfigure_problem, c.path_preview, 0.0, c.problem.q0, steps)
    target, active = planning.heading_target(task, family)
    climb = law.climbing_law(c.reconfigure_problem)
    journey = law.rollout(c._heading, task, target, active, climb, (own, a_max, tube))
    assert journey is not None
    assert arrival_distance(journey[-1], family, len(journey) - 1) <= law.ARRIVAL_DISTANCE
    with pytest.raises(law.EffortLimited):
        law.rollout(c._heading, task, target, active, climb, (torque, a_max, tube))


def _recorded_torque_steps(c, run):
    """The heading steps with torque rows that ``run()`` makes ``c``'s HeadingStep
    take: (theta, v1) of the rows (ServoTorque.rows_for's: the law's, which the
    controller's own heading steps read, and the rollouts' stricter model), the
    step's arguments, its command or None."""
    heading, step = c._heading, c._heading.step
    torques = {id(t): t for t in (c._servo_torque(), c._servo_model()[0])}.values()
    made, calls = {}, []

    def recording(torque):
        rows_for = torque.rows_for

        def recording_rows(theta, v1, theta_0, period):
            rows = rows_for(theta, v1, theta_0, period)
            made[id(rows)] = rows, np.array(theta, dtype=float), np.array(v1, dtype=float)
            return rows

        return recording_rows

    def recording_step(*args, **kwargs):
        x = step(*args, **kwargs)
        if len(args) > 6 and args[6] is not None:
            rows, theta, v1 = made.pop(id(args[6]))
            copied = [np.array(a, dtype=float) if isinstance(a, np.ndarray) else a for a in args]
            copied[4] = tuple(np.array(b, dtype=float) for b in args[4])
            copied[5] = tuple(np.array(b, dtype=float) for b in args[5])
            guess = kwargs.get("guess")
            calls.append((theta, v1, copied, None if guess is None else guess.copy(), x))
        return x

    for torque in torques:
        torque.rows_for = recording(torque)
    heading.step = recording_step
    try:
        run()
    finally:
        for torque in torques:
            del torque.rows_for
        del heading.step
    return calls


def _drake_request(arm, torque, q1, v1, x):
    """The servo's first request [N m] on the limited actuators for the command x
    from (q1, v1): B^+ (M vd + C v - tau_g), vd = K_v (x - v1), by Drake's
    CalcInverseDynamics with gravity as the applied force elements."""
    from pydrake.multibody.tree import MultibodyForces

    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(q1))
    v_full = np.zeros(plant.num_velocities())
    v_full[arm.v_indices] = v1
    plant.SetVelocities(context, v_full)
    vd = np.zeros(plant.num_velocities())
    vd[arm.v_indices] = torque.gain * (x - v1)
    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(context, forces)
    return torque._to_actuation @ plant.CalcInverseDynamics(context, vd, forces)


def _drake_gravity(arm, torque, q):
    """-B^+ tau_g(q) [N m] on the limited actuators, from Drake's plant."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(q))
    return -(torque._to_actuation @ plant.CalcGravityGeneralizedForces(context))


def test_the_compiled_heading_step_with_torque_rows_is_the_numpy_loop(behind_servo):
    # maths/heading_qp.heading_step with the servo's torque rows against
    # HeadingStep's numpy loop (daqp.solve, numpy's products) on the states of two
    # runs behind Drake's servo: the search's rollout towards the paying family
    # (case I, alpha 0.5, the model's limits: gravity's rows stop it, so it ends
    # on a step without a solution) and a 2 s run at 3x the limits whose decision
    # is forced to head (the controller's own heading: the servo's lag, the rate
    # limit, the look-ahead tube). The same command to 1e-12 rad/s or None at every
    # step; the servo's request for it by Drake's CalcInverseDynamics within the
    # limits, and gravity at the step's end (Drake's, by central differences)
    # within the gravity rows' bound.
    from drake_constrained.laws.servo_torque import GRAVITY_MARGIN, TORQUE_MARGIN

    c, task, families = behind_servo
    servo = c._servo_model()
    f = families[1]
    target = np.where(f.active, f.at(100), task.q0)

    def stopped_rollout():
        with pytest.raises(law.EffortLimited):
            law.rollout(c._heading, task, target, f.active, None, servo)

    scenario = load_scenario(
        "case1",
        {
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.alpha": 0.5,
            "controller.reconfigure": "auto",
            "internal_loop.kind": "dynamic",
            "internal_loop.effort_limit_scale": 3.0,
            "duration": 2.0,
        },
    )
    built = build_diagram(scenario)
    forced = built.wiring.controller
    forced.reconfigure_forced = "family-1"

    def forced_run():
        simulator = Simulator(built.diagram)
        ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
        simulator.Initialize()
        simulator.AdvanceTo(scenario.duration)

    for owner, run, heads in ((c, stopped_rollout, False), (forced, forced_run, True)):
        if not owner._heading.compiled:
            pytest.skip("daqp's C interface is not available")
        calls = _recorded_torque_steps(owner, run)
        if heads:  # the controller's own heading steps are among them
            assert owner.reconfigure_log[0]["choice"] == "family-1"
        torque = owner._servo_torque()
        arm = owner.problem.arm
        numpy_loop = law.HeadingStep(owner.reconfigure_problem)
        numpy_loop.compiled = False
        assert len(calls) >= 50
        assert (calls[-1][-1] is None) != heads  # the rollout ends on a failed step
        for index, (theta, v1, args, guess, x) in enumerate(calls):
            reference = numpy_loop.step(*args, guess=guess)
            assert (x is None) == (reference is None), index
            if x is None:
                continue
            np.testing.assert_allclose(x, reference, rtol=0, atol=1e-12)
            if index % 10:
                continue
            request = _drake_request(arm, torque, theta + torque.time_step * v1, v1, x)
            bound = (1.0 - TORQUE_MARGIN) * torque.limits
            assert np.all(np.abs(request) <= bound + 1e-6), index
            theta_0, T = args[0], args[1]
            h = 1e-6
            central = np.column_stack(
                [
                    (
                        _drake_gravity(arm, torque, theta_0 + h * e)
                        - _drake_gravity(arm, torque, theta_0 - h * e)
                    )
                    / (2 * h)
                    for e in np.eye(arm.n)
                ]
            )
            gravity = _drake_gravity(arm, torque, theta_0)
            ahead = gravity + (T + torque.horizon) * central @ x
            relaxed = np.maximum((1.0 - GRAVITY_MARGIN) * torque.limits, np.abs(gravity))
            assert np.all(np.abs(ahead) <= relaxed + 1e-5), index


def test_decide_stays_unless_a_family_pays_by_the_margin():
    stay = Prediction("sqp", 1.0, 0.0)
    assert decide((stay, Prediction("a", 1.01, 2.0)), 0) == 0
    assert decide((stay, Prediction("a", 1.03, 2.0), Prediction("b", 1.05, 3.0)), 0) == 2
    assert decide((stay, Prediction("a", -np.inf, np.nan, "no journey")), 0) == 0


@pytest.mark.long
def test_the_decision_stays_where_no_family_pays():
    c = controller(alpha=1.0)
    steps = int(round(c.task_duration / c.period))
    plan = planning.plan_reconfiguration(
        c.step_problem, c._heading, c.path_preview, 0.0, c.problem.q0, steps
    )
    assert decide(plan.predictions, 0) == 0


def test_a_cloned_context_carries_the_search_and_a_heading(arm):
    # A forced heading (margin -inf: any reachable family), so the decision's
    # heading state is exercised: the clone continues bit for bit.
    scenario = load_scenario(
        "case1",
        {
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.reconfigure": "auto",
            "duration": 10.0,
        },
    )
    built = build_diagram(scenario, arm=arm)
    c = built.wiring.controller
    c.reconfigure_margin = -np.inf

    def sim(context=None):
        s = Simulator(built.diagram, context or built.diagram.CreateDefaultContext())
        ResetIntegratorFromFlags(s, "explicit_euler", scenario.period)
        return s

    first = sim()
    first.AdvanceTo(0.2)
    decision = (
        c.GetMyContextFromRoot(first.get_context()).get_discrete_state(c._decision_state).value()
    )
    assert decision[0] == law.HEADING
    clone = first.get_context().Clone()
    first.AdvanceTo(0.4)
    resumed = sim(clone)
    resumed.Initialize(InitializeParams(suppress_initialization_events=True))
    resumed.AdvanceTo(0.4)
    a = c.GetMyContextFromRoot(first.get_context())
    b = c.GetMyContextFromRoot(resumed.get_context())
    for i in range(a.get_discrete_state().num_groups()):
        np.testing.assert_array_equal(
            a.get_discrete_state(i).value(), b.get_discrete_state(i).value()
        )
    plan_a = a.get_abstract_state(c._plan_state).get_value()
    plan_b = b.get_abstract_state(c._plan_state).get_value()
    assert plan_a.predictions == plan_b.predictions


def staying_then_revisiting(arm, duration, **more):
    """Case I, alpha 0.5 (a family pays), the search told to stay (margin inf:
    every ridge below) and the revisits, every 0.5 s, with the real margin."""
    scenario = load_scenario(
        "case1",
        {
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.alpha": 0.5,
            "controller.reconfigure": "auto",
            "controller.reconfigure_period": 0.5,
            "duration": duration,
            **more,
        },
    )
    built = build_diagram(scenario, arm=arm)
    c = built.wiring.controller

    def sim(context=None, initialise=True):
        s = Simulator(built.diagram, context or built.diagram.CreateDefaultContext())
        ResetIntegratorFromFlags(s, "explicit_euler", scenario.period)
        c.reconfigure_margin = np.inf
        if initialise:
            s.Initialize()
        else:
            s.Initialize(InitializeParams(suppress_initialization_events=True))
        c.reconfigure_margin = law.MARGIN
        return s

    return built, c, sim


def test_a_context_cloned_mid_revisit_continues_bit_for_bit(arm):
    built, c, sim = staying_then_revisiting(arm, 2.0)
    c.revisit_budget = 2  # a slow revisit: under way from 0.5 s to past 1.2 s
    first = sim()
    first.AdvanceTo(0.8)  # the revisit of 0.5 s is under way (hundreds of steps)
    mine = c.GetMyContextFromRoot(first.get_context())
    revisit = mine.get_discrete_state(c._revisit_state).value()
    assert revisit[planning.R_ACTIVE] == 1.0 and revisit[planning.R_START] == 0.5
    clone = first.get_context().Clone()
    first.AdvanceTo(1.2)
    resumed = sim(clone, initialise=False)
    resumed.AdvanceTo(1.2)
    a = c.GetMyContextFromRoot(first.get_context())
    b = c.GetMyContextFromRoot(resumed.get_context())
    assert a.get_discrete_state(c._revisit_state).value()[planning.R_ACTIVE] == 1.0
    c.revisit_budget = None
    for i in range(a.get_discrete_state().num_groups()):
        np.testing.assert_array_equal(
            a.get_discrete_state(i).value(), b.get_discrete_state(i).value()
        )


def test_a_spread_revisit_heads_for_the_family_a_whole_one_does(arm):
    # The same revisit whole (its first step) and spread: the same family, decided
    # later by the steps it took; both head from the step they decide at.
    choices = {}
    for budget in (np.inf, None):
        built, c, sim = staying_then_revisiting(arm, 12.0)
        c.revisit_budget = budget
        times = StepTimes()
        with c.timed_into(times):
            s = sim()
            s.AdvanceTo(12.0)
        revisits = [r for r in times.reports if "revisit" in r]
        choices[budget] = revisits[0]
        c.revisit_budget = None
    whole, spread = choices[np.inf], choices[None]
    assert whole["revisit"] == spread["revisit"] == 0.5
    assert whole["decided_at"] == 0.5 and spread["decided_at"] > 0.6
    assert spread["choice"] == whole["choice"] != "sqp"


def test_a_runs_recorder_takes_the_searches_reports_not_the_controller(arm):
    # simulate() lends the controller a recorder per run (systems/step_times.py):
    # the run's search goes there, and so into its summary; a Simulator of one's
    # own leaves it on the controller (reconfigure_log).
    scenario = load_scenario(
        "case1",
        {
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.reconfigure": "auto",
            "duration": 0.5,
        },
    )
    (search,) = simulate(scenario=scenario, arm=arm).summary.study["reconfigure"]
    assert search["choice"] in search["families"]
    built = build_diagram(scenario, arm=arm)
    c = built.wiring.controller
    times = StepTimes()
    with c.timed_into(times):
        Simulator(built.diagram).Initialize()
    assert [r["choice"] for r in times.reports] == [search["choice"]]
    assert c.reconfigure_log == []
    Simulator(built.diagram).Initialize()
    assert [r["choice"] for r in c.reconfigure_log] == [search["choice"]]


def test_off_declares_nothing(arm):
    base = build_diagram(load_scenario("case1", {"controller.kind": "sqp"}), arm=arm)
    c = base.wiring.controller
    assert c.reconfigure == "off" and c._heading is None
    assert c.num_abstract_states() == 0


def test_a_constraint_kind_without_world_directions_is_refused():
    with pytest.raises(ValidationError, match="controller.reconfigure"):
        controller(**{"constraint.kind": "body", "controller.kind": "qp"})


def test_kinematic_control_reconfigures_with_the_bounded_law_only():
    overrides = {"controller.kind": "kinematic", "controller.reconfigure": "auto"}
    with pytest.raises(ValidationError, match="null_space"):
        build_diagram(load_scenario("case1", {**overrides, "controller.K_r": 0.5}))
    with pytest.raises(ValidationError, match="K_k = K_r = 0"):
        build_diagram(load_scenario("case1", {**overrides, "controller.null_space": "bounded"}))


@pytest.mark.parametrize(
    "setting, value",
    [
        ("controller.reconfigure", "maybe"),
        ("controller.reconfigure_period", "-1"),
        ("controller.preview", "0"),
    ],
)
def test_a_bad_setting_exits_2_with_one_line(tmp_path, setting, value):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "drake_constrained",
            "simulate",
            "--scenario",
            "case1",
            "--controller",
            "sqp",
            "--set",
            f"{setting}={value}",
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and setting in lines[0], run.stderr


@pytest.mark.long
@pytest.mark.parametrize("case, optimum", [("case1", 1.901747), ("case2", 1.910267)])
def test_forty_seconds_reach_the_global_optimum(case, optimum):
    s = simulate(scenario=reconfiguring(case)).summary
    J = 0.5 * s.W_k + 0.5 * s.W_r
    assert J >= 0.99 * optimum
    assert s.tracking_error_max_axis_m <= 1e-3 * (1 + 1e-6)
    assert s.constraint_violation_max <= 1e-6
    assert s.joint_speed_max_over_bound <= 1 + 1e-6


@pytest.mark.parametrize(
    "case, optimum, scale",
    [
        ("case1", 1.901747, 1.05),
        pytest.param("case2", 1.910267, 1.05, marks=pytest.mark.long),
        # Where the journey passes the rows only at the step's own margin (the
        # rollouts' reserve refuses it; before it, the run left the tube by 65 delta).
        pytest.param("case1", 1.901747, 1.03, marks=pytest.mark.long),
    ],
)
def test_behind_the_servo_with_a_little_more_effort_it_earns_the_optimum(case, optimum, scale):
    # docs/reconfigure.md, "With a little more effort": 40 s behind Drake's servo,
    # the effort limits scaled, gravity's margin 0.01.
    scenario = reconfiguring(
        case,
        **{
            "internal_loop.kind": "dynamic",
            "internal_loop.effort_limit_scale": scale,
            "internal_loop.gravity_margin": 0.01,
        },
    )
    s = simulate(scenario=scenario).summary
    assert s.tracking_error_max_axis_m <= 1.1e-3
    assert s.constraint_violation_max <= 1e-6
    assert s.joint_speed_max_over_bound <= 1 + 1e-3
    assert s.saturation.fraction == 0.0
    J, choice = 0.5 * s.W_k + 0.5 * s.W_r, s.study["reconfigure"][0]["choice"]
    if scale >= 1.05:
        assert choice == "family-1" and J >= 0.98 * optimum
    else:
        assert choice == "sqp" and J < 0.9 * optimum


def test_pareto_sweeps_the_reconfiguring_methods_as_their_controllers():
    from drake_constrained.studies.front import is_swept, parse_methods, study_runs

    assert parse_methods("qp-reconfigure,sqp,sqp-reconfigure") == (
        "sqp",
        "sqp-reconfigure",
        "qp-reconfigure",
    )
    base = load_scenario("case1")
    runs = study_runs(base, [0.0, 1.0], ("sqp", "sqp-reconfigure", "qp-reconfigure"))
    by_method = {}
    for run in runs:
        by_method.setdefault(run.label["method"], []).append(run.scenario.controller)
    assert [c.reconfigure for c in by_method["sqp"]] == ["off", "off"]
    assert [(c.kind, c.reconfigure) for c in by_method["sqp-reconfigure"]] == [("sqp", "auto")] * 2
    assert [(c.kind, c.alpha) for c in by_method["qp-reconfigure"]] == [("qp", 0.0), ("qp", 1.0)]
    assert is_swept("sqp-reconfigure") and is_swept("qp-reconfigure")
    # Distinct runs (their ids differ from the plain controller's at the same alpha).
    assert len({run.id for run in runs}) == len(runs)
