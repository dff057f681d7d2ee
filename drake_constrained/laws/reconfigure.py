"""The reconfiguring law (``controller.reconfigure: auto``): earn a better family online.

A per-step method stays in the configuration family it starts in; the horizon
optimum (docs/optimal.md) leaves it: it heads for a better family at the speed
bound, inside the tube and on the constraint, and then climbs greedily. This
module is that as a control law, wrapped around a controller's own law (SQP, QP):

- **Search** (at initialisation; the horizon layer's part, so in the shell:
  :func:`~drake_constrained.systems.controllers.reconfigure.plan_reconfiguration`):
  the families of the previewed path (:func:`~drake_constrained.horizon.families.
  find_families`, the reference theta(t0) held, its ``cheap`` mode).
- **Decision** (:func:`decide`): per family, a prediction of its J over the rest of
  the preview: the journey to its ridge configuration :data:`TARGET_AFTER` s in,
  rolled out by :func:`rollout` (the heading step in the ideal loop, then
  :data:`CLIMB` s of the QP law's greedy step: the deficit on the way is in its
  own J), then the family's ridge values (``estimate_start``); a journey that ends
  further than :data:`ARRIVAL_DISTANCE` from the ridge does not count. Staying is
  the current family's ridge. A family is headed for only when it beats staying by
  :data:`MARGIN` (relative). Revisited every ``reconfigure_period`` [s] while the
  controller stays; once it has headed for a family the choice is final (the
  hysteresis: it never heads back, so it cannot oscillate).
- **Heading** (:class:`HeadingStep`): each step minimises |theta~ - target|^2
  (theta~ = theta_0 + T' x where the step lands, over the joints that move
  anything) on daqp under the controller's own constraints: the tube (its
  look-ahead behind the servo), the constraint row, the speed box with its rate
  limit and braking cut (laws/step_problem.StepBox), the joint limits. The
  linearised tube rows (pulled in by :data:`TUBE_MARGIN`) and constraint row are
  corrected by what they miss of the exact p_e and f at the solution and solved
  again (the rows' right-hand sides only), and a step is kept only once
  p_e(theta~) is inside the tube and |f(theta~)| <= :data:`RESIDUAL_LIMIT`
  (:data:`CORRECTIONS` solves at most); otherwise the controller's own step is
  taken. The first solve's constraint row is second order at the previous command
  (the QP's row), so most steps hold at once; the whole step, behind the servo
  with its torque rows too, is one compiled call
  (:mod:`~drake_constrained.maths.heading_qp`).
  Once the distance to the target has not shrunk by 1e-4 rad for
  :data:`STALL_STEPS` steps the controller's own objective takes over.

Everything here is maths on numpy arrays: no Drake system, no file I/O. The
search and the Drake shell part (the Context's states, the initialisation event) are
:class:`~drake_constrained.systems.controllers.reconfigure.Reconfiguring`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import daqp
import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.laws.step_problem import StepBox, StepProblem, Tube
from drake_constrained.maths import daqp_native, heading_qp
from drake_constrained.maths.chain import chain_kinematics
from drake_constrained.maths.step_qp import WorldQpTerms
from drake_constrained.solvers import DAQP_PRIMAL_TOLERANCE

#: Relative gain over staying a family's prediction must show to be headed for.
MARGIN = 0.02
#: Steps without the distance to the target shrinking by 1e-4 rad: arrived.
STALL_STEPS = 50
#: The heading step's tube is delta (1 - TUBE_MARGIN): the exact check has room.
TUBE_MARGIN = 0.02
#: |f(theta~)| [m] a heading step must keep (the runs are held to 1e-6 m).
RESIDUAL_LIMIT = 1e-7
#: The plan's target time after its start [s] (horizon.starts.plans, cheap).
TARGET_AFTER = 1.0
#: Longest journey a rollout follows [s] before it counts as not arriving.
MAX_JOURNEY = 15.0
#: Corrections of the heading step's rows by the exact p_e and f.
CORRECTIONS = 4
#: A journey arrives only if, after its heading and :data:`CLIMB` s of the
#: greedy climb (the QP law's step), it ends within this max joint distance [rad]
#: of the family's ridge over the joints that move anything: a heading stalled far
#: from its target (the tube in the way) climbs into another family.
ARRIVAL_DISTANCE = 0.15
CLIMB = 2.0
#: Behind the servo the rollouts hold the request within (1 - this) of each effort
#: limit, twice the step's own :data:`~drake_constrained.laws.servo_torque.
#: TORQUE_MARGIN`: a journey the model passes only at the step's margin leaves the
#: real loop no room for the model's error (case I, alpha 0.5, 1.03x Baxter's
#: limits: with the step's margin the decision headed for ``family-1``, and the run
#: fell back for 5.8 s and left the tube by 65 delta; docs/reconfigure.md).
ROLLOUT_TORQUE_MARGIN = 0.01

#: Decision modes (the first entry of the Context's decision vector).
STAYING, HEADING, ARRIVED = 0.0, 1.0, 2.0


class HeadingStep:
    """The heading step for one :class:`StepProblem` (``plane`` and ``point``):
    the module docstring's QP, solved by daqp with the compiled terms of
    :class:`~drake_constrained.maths.step_qp.WorldQpTerms`."""

    def __init__(self, step_problem: StepProblem):
        problem = step_problem.problem
        if not step_problem.world_directions:
            raise ValidationError(
                "controller.reconfigure",
                "auto",
                "off with this constraint kind (auto needs 'plane' or 'point')",
            )
        self.problem = problem
        n, m = problem.arm.n, problem.constraint.m
        a_k, a_r = step_problem.objective.index_weights
        # The gradient is not used: zero weights skip it.
        self._terms = WorldQpTerms(
            problem.chain, problem.constraint.D_W, problem.constraint.p_WC0, 0.0, 0.0, 1
        )
        self._exact = WorldQpTerms(
            problem.chain, problem.constraint.D_W, problem.constraint.p_WC0, 0.0, 0.0, 1
        )
        self._sense = np.array([0] * n + [0] * 3 + [5] * m, dtype=np.int32)
        self.n, self.m = n, m
        #: The whole step is one compiled call, with or without the servo's torque
        #: rows (:func:`~drake_constrained.maths.heading_qp.heading_step`, the
        #: numbers of the numpy loop to round-off); ``False``: the numpy loop (a
        #: test compares).
        self.compiled = heading_qp.AVAILABLE
        self._scratch = heading_qp.heading_scratch(n, m, problem.chain.k)
        self._daqp = daqp_native.DaqpBuffers(n, n + 3 + m, DAQP_PRIMAL_TOLERANCE)
        self._command, self._guess = np.empty(n), np.zeros(n)
        terms = self._terms
        #: heading_terms' constants: the chain's, then D_W, p_WC0.
        self._constants = (*terms.chain, terms.D_W, terms.p_WC0)
        #: heading_step's setup: what stays from step to step, the buffers included.
        self._setup = (
            TUBE_MARGIN,
            RESIDUAL_LIMIT,
            CORRECTIONS,
            self._constants,
            self._sense,
            self._scratch,
            self._daqp.arguments,
            self._command,
        )
        self._boxes = np.empty((4, n))  # plain_step's box, target and a spare row
        #: No torque rows (the ideal loop's and kinematic control's steps).
        self._no_rows = (np.empty((0, n)), np.empty(0), np.empty(0))
        #: heading_step's setups with r torque rows, by r (made at the first such step).
        self._torque_setups: dict[int, tuple] = {}
        self._weights = None  # (active's bytes, weight, H): the last mask's
        #: The daqp solves of the last compiled step (a report, for benchmarks).
        self.last_solves = 0

    def end_effector(self, theta: np.ndarray) -> np.ndarray:
        """p_WE(theta) [m] in W by the compiled chain (Drake's kinematics to
        round-off, without its per-call cost: the rollouts' look-ahead tube)."""
        return chain_kinematics(np.ascontiguousarray(theta, dtype=float), *self._terms.chain)[1]

    def _torque_setup(self, r: int) -> tuple:
        """:attr:`_setup` for a step with r torque rows: their senses (inequalities),
        the scratch and daqp's buffers sized for them; the tolerances, constants
        and the command buffer shared."""
        setup = self._torque_setups.get(r)
        if setup is None:
            n, m = self.n, self.m
            problem = self.problem
            sense = np.concatenate([self._sense, np.zeros(r, dtype=np.int32)])
            scratch = heading_qp.heading_scratch(n, m, problem.chain.k, r)
            buffers = daqp_native.DaqpBuffers(n, n + 3 + m + r, DAQP_PRIMAL_TOLERANCE)
            setup = (*self._setup[:4], sense, scratch, buffers.arguments, self._command)
            self._torque_setups[r] = setup
        return setup

    def _weighted(self, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(weight (n,), H = diag(2 weight)) of the ``active`` mask, the last kept."""
        key = np.asarray(active, dtype=bool).tobytes()
        if self._weights is None or self._weights[0] != key:
            weight = np.where(active, 1.0, 1e-6)
            self._weights = key, weight, np.diag(2.0 * weight)
        return self._weights[1], self._weights[2]

    def plain_step(
        self,
        theta: np.ndarray,
        box: StepBox,
        ridge: np.ndarray,
        active: np.ndarray,
        p_d_next: np.ndarray,
        delta: float,
        guess: np.ndarray | None,
    ) -> tuple[np.ndarray | None, float]:
        """:meth:`step` in the ideal loop, by one compiled call (:attr:`compiled`
        only): from theta [rad] over ``box``'s T, its plain box (no rate limit), the
        plain tube p_d(t+T) +- ``delta`` [m], the target ``ridge`` [rad] on the
        ``active`` joints (theta on the others). Returns (the command [rad/s] or
        ``None``, the distance |theta - ridge| over the active joints [rad])."""
        weight, H = self._weighted(active)
        solves, distance = heading_qp.plain_heading_step(
            theta,
            box.period,
            H,
            weight,
            ridge,
            active,
            p_d_next,
            delta,
            box.arm.q_lower,
            box.arm.q_upper,
            box.speed_limit,
            self._setup,
            self._guess if guess is None else guess,
            guess is not None,
            self._boxes,
        )
        self.last_solves = abs(int(solves))
        return (self._command.copy() if solves > 0 else None), float(distance)

    def step(
        self,
        theta_0: np.ndarray,
        T: float,
        target: np.ndarray,
        active: np.ndarray,
        tube_bounds: tuple[np.ndarray, np.ndarray],
        box: tuple[np.ndarray, np.ndarray],
        torque=None,
        guess: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """The command x [rad/s] towards ``target`` [rad] over the ``active`` joints
        from theta_0 [rad] with theta~ = theta_0 + T x (T [s]); ``tube_bounds``
        (lower, upper) [m] on p_e(theta~) in W, ``box`` (lower, upper) [rad/s] on x;
        ``torque``: behind the servo, its :class:`~drake_constrained.laws.
        servo_torque.TorqueRows` (the predicted request and gravity within the
        effort limits, exact linear rows on x, so not corrected); ``guess``
        [rad/s]: the previous command, where the first solve's constraint row is
        second order (the QP's row: most steps then hold at the first solve).
        ``None`` when no step holds them (the caller takes its own law's step)."""
        n, m = self.n, self.m
        lower_box, upper_box = box
        if self.compiled:
            weight, H = self._weighted(active)
            if torque is None:
                setup, rows = self._setup, self._no_rows
            else:
                setup = self._torque_setup(torque.matrix.shape[0])
                rows = (
                    np.ascontiguousarray(torque.matrix, dtype=float),
                    np.ascontiguousarray(torque.lower, dtype=float),
                    np.ascontiguousarray(torque.upper, dtype=float),
                )
            solves = heading_qp.heading_step(
                np.ascontiguousarray(theta_0, dtype=float),
                float(T),
                H,
                weight,
                np.ascontiguousarray(target, dtype=float),
                np.ascontiguousarray(tube_bounds[0], dtype=float),
                np.ascontiguousarray(tube_bounds[1], dtype=float),
                np.ascontiguousarray(lower_box, dtype=float),
                np.ascontiguousarray(upper_box, dtype=float),
                setup,
                self._guess if guess is None else np.ascontiguousarray(guess, dtype=float),
                guess is not None,
                *rows,
            )
            self.last_solves = abs(int(solves))
            return self._command.copy() if solves > 0 else None
        if np.any(lower_box > upper_box):
            return None
        terms = self._terms
        terms.evaluate(theta_0)
        p_e0, f0 = terms.p_WE.copy(), terms.f.copy()
        rows = terms.rows.copy()
        sense = self._sense
        if torque is not None:
            rows = np.vstack([rows, torque.matrix])
            sense = np.concatenate([sense, np.zeros(torque.matrix.shape[0], dtype=np.int32)])
        # |theta_0 + T x - target|^2 / T^2 = |x - (target - theta_0)/T|^2 on the
        # active joints; the others only by a tiny weight (they move nothing).
        weight, H = self._weighted(active)
        cost = -2.0 * weight * (target - theta_0) / T
        lo_p, hi_p = tube_bounds
        slack = 0.5 * TUBE_MARGIN * (hi_p - lo_p)
        lo_p, hi_p = lo_p + slack, hi_p - slack
        e_p, e_f = np.zeros(3), np.zeros(m)
        upper, lower = np.empty(n + rows.shape[0]), np.empty(n + rows.shape[0])
        if torque is not None:
            lower[n + 3 + m :], upper[n + 3 + m :] = torque.lower, torque.upper
        x = None
        for _ in range(CORRECTIONS):
            lower[:n], upper[:n] = lower_box, upper_box
            lower[n : n + 3] = (lo_p - p_e0 - e_p) / T
            upper[n : n + 3] = (hi_p - p_e0 - e_p) / T
            upper[n + 3 : n + 3 + m] = lower[n + 3 : n + 3 + m] = (-f0 - e_f) / T
            if x is None and guess is not None:
                # The first solve: f's second-order term at the guess (the QP's row).
                k = terms.F.shape[1]
                x_hat = np.minimum(np.maximum(guess, lower_box), upper_box)[:k]
                quadratic = np.einsum("ijl,j,l->i", terms.F, x_hat, x_hat)
                upper[n + 3 : n + 3 + m] = lower[n + 3 : n + 3 + m] = -f0 / T - 0.5 * T * quadratic
            solution, _, code, _ = daqp.solve(
                H, cost, rows, upper, lower, sense, primal_tol=DAQP_PRIMAL_TOLERANCE
            )
            if code <= 0:
                return None
            x = np.minimum(np.maximum(solution, lower_box), upper_box)
            exact = self._exact
            exact.evaluate(theta_0 + T * x)
            # What the linear rows miss at this x, held fixed for the next solve.
            e_p = exact.p_WE - p_e0 - T * (rows[:3] @ x)
            e_f = exact.f - f0 - T * (rows[3 : 3 + m] @ x)
            inside = np.all(exact.p_WE >= tube_bounds[0]) and np.all(exact.p_WE <= tube_bounds[1])
            if inside and np.abs(exact.f).max() <= RESIDUAL_LIMIT:
                return x
        return None


@dataclass(frozen=True)
class Prediction:
    """One family's predicted J over the preview [m^3 s for the paper's weights],
    the journey the rollout took (``arrival`` [s] after the start; NaN if none) and,
    for a family that cannot be headed for, why (``no journey``: a heading step
    failed or it took longer than :data:`MAX_JOURNEY`; ``not arrived``: it ended
    away from the ridge; ``effort limits``: behind the servo with its torque rows,
    they stop the rollout's heading (``arrival``: when), or without them, the
    servo's effort limits do not allow the controller's rate limit somewhere on the
    journey or the ridge)."""

    label: str
    value: float
    arrival: float
    reason: str = ""


class EffortLimited(Exception):
    """A rollout behind the servo stopped by the servo's torque rows: the heading
    step meets everything else there but not them. ``time`` [s]: how far it got;
    ``configuration`` [rad]: where."""

    def __init__(self, time: float, configuration: np.ndarray):
        super().__init__(f"the effort limits stop the heading at t = {time:.2f} s")
        self.time = time
        self.configuration = configuration


class IndexScore:
    """g(q) = a_k w_k(q) + a_r w_r(q) [m^3] at one configuration, the objective's
    integrand (``weights`` (a_k, a_r), ``kink_branch`` the indices'), by one
    compiled call (:class:`~drake_constrained.maths.step_qp.WorldQpTerms`: the SQP's
    terms on the chain): horizon.task.index_values' numbers to round-off, ~3x
    cheaper per knot (a revisit's journeys score every knot)."""

    def __init__(self, problem, weights: tuple[float, float], kink_branch: int):
        a_k, a_r = weights
        constraint = problem.constraint
        self._terms = WorldQpTerms(
            problem.chain, constraint.D_W, constraint.p_WC0, float(a_k), float(a_r), kink_branch
        )

    def __call__(self, q: np.ndarray) -> float:
        return float(self._terms.evaluate(q))


#: The journey's progress vector (:class:`JourneyStepper`): these entries, then
#: theta (n) [rad], then the previous command (n) [rad/s]. Plain floats, so a
#: rollout spread over control steps is held in the Context's discrete state.
PHASE, KNOTS, CLOSEST, SINCE, CLIMBED, HEAD_SUM, LAST_G, REACHED = range(8)
JOURNEY_FIXED = 8
#: Its phases: heading, climbing, and the three ends (arrived or ran to the end
#: of the task; a step failed or took too long; the servo's torque rows stopped it).
HEADING_PHASE, CLIMBING_PHASE, ENDED, FAILED, EFFORT_STOPPED = 0.0, 1.0, 2.0, 3.0, 4.0


class JourneyStepper:
    """:func:`rollout` one step at a time: :meth:`advance` takes a progress vector
    (module constants; :meth:`start` makes the first) and does at most ``budget``
    heading or climbing steps, so a revisit can spread its rollouts over control
    steps and hold their progress in the Context. ``score(q)`` (optional): g
    [m^3] at a knot, summed by the trapezoid as the journey goes (:meth:`head_value`,
    its J without the knots kept); ``check(q)`` (optional): whether the servo's
    effort limits allow the controller there, asked at every ``stride``-th knot
    (the progress's REACHED entry)."""

    def __init__(
        self,
        heading,
        task,
        target,
        active,
        climb=None,
        servo=None,
        score=None,
        check=None,
        stride: int = 10,
    ):
        self.heading, self.task, self.target, self.active = heading, task, target, active
        self.climb, self.servo, self.score, self.check = climb, servo, score, check
        self.stride = int(stride)
        T = task.period
        self.torque, a_max, self.tube = (
            servo if servo is not None else (None, np.inf, Tube(task.delta))
        )
        self.box = StepBox(task.problem.arm, T, task.speed, a_max)
        self.ahead = int(round(self.tube.lookahead / T))
        self.limit = min(task.N, int(round(MAX_JOURNEY / T)))
        self.climb_steps = int(round(CLIMB / T)) if climb is not None else 0

    def start(self) -> np.ndarray:
        """The progress at the journey's start (theta = task.q0, at rest)."""
        q0 = np.array(self.task.q0, dtype=float)
        progress = np.zeros(JOURNEY_FIXED + 2 * q0.size)
        progress[CLOSEST] = math.inf
        progress[LAST_G] = self.score(q0) if self.score is not None else math.nan
        progress[REACHED] = 1.0 if self.check is None else float(self.check(q0))
        progress[JOURNEY_FIXED : JOURNEY_FIXED + q0.size] = q0
        return progress

    @staticmethod
    def theta(progress: np.ndarray) -> np.ndarray:
        """The journey's last knot [rad]."""
        n = (progress.size - JOURNEY_FIXED) // 2
        return progress[JOURNEY_FIXED : JOURNEY_FIXED + n]

    def head_value(self, progress: np.ndarray) -> float:
        """The journey's own trapezoid of g (the last knot's half included)."""
        return float(progress[HEAD_SUM] + 0.5 * self.task.period * progress[LAST_G])

    def advance(self, progress: np.ndarray, budget: float, record: list | None = None):
        """(the progress after at most ``budget`` steps, how many were done);
        ``record``: a list each new knot is appended to."""
        p = progress.copy()
        n = self.task.problem.arm.n
        done = 0
        while p[PHASE] in (HEADING_PHASE, CLIMBING_PHASE) and done < budget:
            if p[PHASE] == CLIMBING_PHASE and (
                p[CLIMBED] >= self.climb_steps or p[KNOTS] >= self.task.N
            ):
                p[PHASE] = ENDED
                break
            q = p[JOURNEY_FIXED : JOURNEY_FIXED + n].copy()
            previous = p[JOURNEY_FIXED + n :].copy()
            if p[PHASE] == HEADING_PHASE:
                x = self._heading(p, q, previous)
            else:
                x = self._climb(p, q, None if p[CLIMBED] == 0 else previous)
                p[CLIMBED] += 1
            done += 1
            if x is None:
                break
            p[JOURNEY_FIXED + n :] = x
            self._append(p, q + self.task.period * x, record)
        return p, done

    def _heading(self, p, q, previous):
        task, T, heading = self.task, self.task.period, self.heading
        k = int(p[KNOTS])
        servo_previous = previous if self.servo is not None else None
        lower, upper, empty = self.box.bounds(q, T, servo_previous)
        if empty:
            p[PHASE] = FAILED
            return None
        tube = self.tube
        if tube.lookahead > 0.0:
            p_d_dot = (task.p_d[k + 1] - task.p_d[k]) / T
            p_e = heading.end_effector(q)
            p_ahead = task.p_d[min(task.N, k + 1 + self.ahead)]
            tube_n = tube.position_bounds(p_e, task.p_d[k + 1], p_d_dot, T, p_ahead)
        else:
            tube_n = tube.plain(task.p_d[k + 1])
        box = (lower, upper)
        # The previous command as the guess, as the controller's heading has it.
        if self.torque is None:
            x = heading.step(q, T, self.target, self.active, tube_n, box, guess=previous)
        else:
            rows = self.torque.rows_for(q, servo_previous, q, T)
            x = heading.step(q, T, self.target, self.active, tube_n, box, rows, guess=previous)
            if (
                x is None
                and heading.step(q, T, self.target, self.active, tube_n, box, guess=previous)
                is not None
            ):
                p[PHASE] = EFFORT_STOPPED
                return None
        if x is None:
            p[PHASE] = FAILED
        return x

    def _climb(self, p, q, previous):
        task, T = self.task, self.task.period
        k = int(p[KNOTS])
        p_d_next = task.p_d[k + 1]
        step = self.climb.step(
            q, q, T, task.p_d[k], (p_d_next - task.p_d[k]) / T, p_d_next, previous
        )
        return step.theta_dot

    def _append(self, p, q, record):
        """A new knot: the trapezoid, the effort check, the stall and the ends."""
        n = q.size
        k = int(p[KNOTS]) + 1
        p[KNOTS] = k
        p[JOURNEY_FIXED : JOURNEY_FIXED + n] = q
        if record is not None:
            record.append(q)
        if self.score is not None:
            # The previous knot's weight: T/2 at the first, T after.
            p[HEAD_SUM] += (0.5 if k == 1 else 1.0) * self.task.period * p[LAST_G]
            p[LAST_G] = self.score(q)
        if self.check is not None and p[REACHED] and k % self.stride == 0:
            p[REACHED] = float(self.check(q))
        if p[PHASE] != HEADING_PHASE:
            return
        distance = float(np.linalg.norm((q - self.target)[self.active]))
        if distance < p[CLOSEST] - 1e-4:
            p[CLOSEST], p[SINCE] = distance, 0.0
        else:
            p[SINCE] += 1.0
            if p[SINCE] >= STALL_STEPS:
                p[PHASE] = CLIMBING_PHASE
                return
        if k >= self.limit:
            p[PHASE] = ENDED if k == self.task.N else FAILED


def rollout(
    heading: HeadingStep,
    task,
    target: np.ndarray,
    active: np.ndarray,
    climb=None,
    servo=None,
) -> np.ndarray | None:
    """The journey from task.q0 towards ``target`` by the heading step in the ideal
    loop (theta_n+1 = theta_n + T x, the plain tube and box), until the distance
    stalls (:data:`STALL_STEPS`), then :data:`CLIMB` s of ``climb`` (a
    :class:`~drake_constrained.laws.qp.QpLaw`'s step) if given: its knots
    (M + 1, n) [rad], ``None`` if a step fails or it has not arrived after
    :data:`MAX_JOURNEY` s. The whole of :class:`JourneyStepper` in one call.

    ``servo`` (a :class:`~drake_constrained.laws.servo_torque.ServoTorque`, the
    controller's rate limit a_max [rad/s^2] and its :class:`Tube` with the
    look-ahead): the heading behind the servo, as modelled: each step
    rate-limited around the previous command, in the look-ahead tube (aimed at
    the previewed p_d), within the servo's torque rows, gravity's included (the
    servo's velocity taken as the previous command); :class:`EffortLimited` when
    only the rows stop it (the same step without them exists)."""
    stepper = JourneyStepper(heading, task, target, active, climb, servo)
    knots = [np.array(task.q0, dtype=float)]
    progress, _ = stepper.advance(stepper.start(), math.inf, knots)
    if progress[PHASE] == EFFORT_STOPPED:
        raise EffortLimited(progress[KNOTS] * task.period, stepper.theta(progress).copy())
    if progress[PHASE] == FAILED:
        return None
    return np.array(knots)


def climbing_law(step_problem: StepProblem):
    """The greedy climb of the rollouts: the QP law (daqp, the tube, the
    position-level row) of ``step_problem`` in the ideal loop."""
    from drake_constrained.laws.kinematic import PAPER_KP
    from drake_constrained.laws.qp import QpLaw
    from drake_constrained.laws.settings import ConstraintLevel, Tracking

    plain = dataclasses.replace(
        step_problem,
        box=dataclasses.replace(step_problem.box, acceleration_bound=np.inf, lead=0.0),
        tube=Tube(step_problem.tube.delta),
    )
    return QpLaw(
        plain,
        K_p=np.asarray(PAPER_KP, dtype=float),
        qp_solver="daqp",
        tracking=Tracking.TUBE,
        constraint_level=ConstraintLevel.POSITION,
    )


def decide(predictions: tuple[Prediction, ...], current: int, margin: float = MARGIN) -> int:
    """The family to head for (its index), or ``current`` to stay: the best
    prediction, if it beats staying by ``margin`` (relative)."""
    stay = predictions[current].value
    best = max(range(len(predictions)), key=lambda i: predictions[i].value)
    if best != current and predictions[best].value > stay + margin * abs(stay):
        return best
    return current
