"""The horizon task: the per-step SQP's feasible set chained over the task, its J.

Decision variables theta_1 .. theta_N [rad] (theta_0 = q0 fixed, t_n = n T):

    maximise   J = sum_n T_n (a_k w_k(theta_n) + a_r w_r(theta_n))     (trapezoid over n = 0..N)
    subject to |p_e(theta_n) - p_d(t_n)| <= delta per axis               (tube, eq. 39)
               f(theta_n) = 0  (plane, point, rcm)  or                   (eq. 40)
               A(theta_n) (theta_n - theta_n-1)_1..k = 0  (body)
               |theta_n - theta_n-1| <= T v  per joint                    (eq. 42)
               theta^- <= theta_n <= theta^+                              (eq. 41)

with a_k = alpha / s_k, a_r = (1 - alpha) / s_r: the SQP's weights (s_k = s_r = 1
for the paper's problem, the :func:`~drake_constrained.laws.problem.index_scales`
with ``normalize_indices``). J is alpha W_k + (1 - alpha) W_r of eqs. 43-44
[m^3 s] for the paper's weights. Every per-step SQP run is a feasible point, so the
optimum bounds every per-step method from above in J. The SQP's regulariser
rho |x|^2 is not part of J: it only breaks the per-step ties.

This module holds the task (:class:`HorizonTask`), J (:func:`objective`) and the
check of every constraint on the full T grid (:func:`check_feasibility`) by the same
tolerances the tests use; the program over a window of knots is
:mod:`~drake_constrained.horizon.program`, the scheme that solves it
:mod:`~drake_constrained.horizon.optimiser`. No file I/O, no Drake system.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.torque import KnotTorque, knot_rows
from drake_constrained.laws.problem import ControlProblem, IndexScales, index_scales, speed_limit
from drake_constrained.laws.step_problem import StepBox, StepObjective, Tube
from drake_constrained.maths.indices import manipulability, w_r
from drake_constrained.maths.path import PaperPath

#: Relative slack of the acceptance checks: tube <= delta (1 + 1e-6), speeds <=
#: T v (1 + 1e-6); |f| <= 1e-6 m (m/s for ``body``); limits exact to 1e-12 rad.
TUBE_TOLERANCE = 1e-6
SPEED_TOLERANCE = 1e-6
RESIDUAL_TOLERANCE = 1e-6
LIMIT_TOLERANCE = 1e-12
#: Relative slack of the torque rows' check (``--torque``): ratio <= 1 + 1e-6.
TORQUE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class HorizonTask:
    """What the horizon program needs, all on the T grid t_n = n T, n = 0..N.

    Attributes:
        problem: arm, kinematics, constraint anchored at q0.
        period: T [s].
        p_d: (N + 1, 3) desired end-effector positions at t_n, in W [m].
        alpha: weight of w_k in [0, 1].
        weights: (a_k, a_r) [1] on w_k, w_r (alpha / s_k, (1 - alpha) / s_r).
        delta: tube half-width per axis [m].
        speed: (n,) |theta_dot_i| bound [rad/s] (capped by the model's limits).
        kink_branch: the subgradient at a zero of an index (as the SQP's).
        objective_scale: the solver sees s J (w_k ~1e-4 m^3 is below tolerances
            otherwise, as for the SQP).
        torque: the torque rows behind the servo (:mod:`~drake_constrained.horizon.
            torque`; None: the kinematic program, the default).
    """

    problem: ControlProblem
    period: float
    p_d: np.ndarray
    alpha: float
    weights: tuple[float, float]
    delta: float
    speed: np.ndarray
    kink_branch: int = 1
    objective_scale: float = 1000.0
    torque: KnotTorque | None = None

    @property
    def N(self) -> int:
        return len(self.p_d) - 1

    @property
    def q0(self) -> np.ndarray:
        return self.problem.q0

    @property
    def box(self) -> StepBox:
        """Eqs. 41-42 of every knot, the per-step problem's box (its
        :meth:`~drake_constrained.laws.step_problem.StepBox.position_bounds` on the
        configuration one step from a fixed neighbour)."""
        return StepBox(self.problem.arm, self.period, self.speed)

    def tube(self, margin: float = 0.0) -> Tube:
        """Eq. 39 of every knot, the per-step problem's tube, pulled in by ``margin``
        (a fraction of delta)."""
        return Tube(self.delta * (1.0 - margin))

    def knot_weights(self) -> np.ndarray:
        """T_n [s] of the trapezoid over n = 0..N."""
        w = np.full(self.N + 1, self.period)
        w[0] = w[-1] = 0.5 * self.period
        return w

    @classmethod
    def from_step_problem(cls, step_problem, p_d: np.ndarray) -> HorizonTask:
        """The task of a per-step problem (:class:`~drake_constrained.laws.
        step_problem.StepProblem`: its arm, period, tube, speed bound and weights)
        along ``p_d`` (N + 1, 3) [m]: each knot is that step's problem without its
        regulariser (the receding horizon's, :mod:`~drake_constrained.laws.mpc`)."""
        objective = step_problem.objective
        return cls(
            step_problem.problem,
            step_problem.period,
            np.asarray(p_d),
            objective.alpha,
            objective.index_weights,
            step_problem.tube.delta,
            step_problem.box.speed_limit,
            objective.kink_branch,
            objective.scale,
        )

    @classmethod
    def from_scenario(
        cls,
        scenario,
        problem: ControlProblem | None = None,
        horizon_steps: int | None = None,
        torque: str = "off",
    ) -> HorizonTask:
        """The task of ``scenario`` (the SQP's settings) over its first
        ``horizon_steps`` steps (default: all of it); ``torque`` one of
        :data:`~drake_constrained.horizon.torque.TORQUE_KINDS` (the rows' servo
        from the scenario's ``internal_loop`` settings)."""
        from drake_constrained.maths.robot import load_arm

        if problem is None:
            problem = ControlProblem.create(
                load_arm(scenario.robot), scenario.constraint, scenario.q0
            )
        c = scenario.controller
        if not (math.isfinite(c.alpha) and 0.0 <= c.alpha <= 1.0):
            raise ValidationError("controller.alpha", c.alpha, "a weight in [0, 1]")
        steps = scenario.steps if horizon_steps is None else int(horizon_steps)
        if not 1 <= steps <= scenario.steps:
            raise ValidationError(
                "horizon",
                steps * scenario.period,
                f"a horizon of at least one step and at most the "
                f"task's duration ({scenario.duration:g} s)",
            )
        path = PaperPath.from_settings(scenario.trajectory, problem.kinematics.at(problem.q0).p_WE)
        T = scenario.period
        p_d = np.array([path.evaluate(n * T)[0] for n in range(steps + 1)])
        scales = index_scales(problem) if c.normalize_indices else IndexScales(1.0, 1.0)
        weights = StepObjective(c.alpha, scales).index_weights  # eq. 38's, the SQP's
        return cls(
            problem=problem,
            period=T,
            p_d=p_d,
            alpha=float(c.alpha),
            weights=weights,
            delta=float(c.delta),
            speed=speed_limit(problem.arm, c.velocity_bound),
            kink_branch=int(c.kink_branch),
            objective_scale=float(c.objective_scale),
            torque=KnotTorque.from_settings(torque, scenario.internal_loop),
        )


# --- objective and feasibility on the full grid -------------------------------------------


def index_values(task: HorizonTask, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(w_k, w_r) [m^3] at every row of ``theta`` (N + 1, n)."""
    kin, constraint = task.problem.kinematics, task.problem.constraint
    values = np.array(
        [(manipulability(cfg.J_kp), w_r(cfg, constraint)) for cfg in (kin.at(q) for q in theta)]
    )
    return values[:, 0], values[:, 1]


def objective(task: HorizonTask, theta: np.ndarray) -> float:
    """J = sum_n T_n (a_k w_k + a_r w_r)(theta_n) over n = 0..N [m^3 s for the
    paper's weights]; ``theta`` is (N + 1, n) with theta[0] = q0."""
    wk, wr = index_values(task, theta)
    a_k, a_r = task.weights
    return float(task.knot_weights() @ (a_k * wk + a_r * wr))


@dataclass
class Feasibility:
    """The worst of each constraint over the grid (ratios to the bound: <= 1 is inside).

    Attributes:
        tube: max_n,axis |p_e - p_d| / delta.
        residual: max |f| [m] (or |A dtheta / T| [m/s] for ``body``).
        speed: max_n,i |theta_n - theta_n-1| / (T v_i).
        limits: max overshoot of the joint limits [rad] (0 inside).
        worst_knot: the knot of the largest tube ratio.
        gravity, request: with the task's torque rows, max_n,actuator |g| /
            ((1 - GRAVITY_MARGIN) limit) and |tau| / ((1 - TORQUE_MARGIN) limit)
            (:mod:`~drake_constrained.horizon.torque`; 0 without them).
    """

    tube: float
    residual: float
    speed: float
    limits: float
    worst_knot: int
    gravity: float = 0.0
    request: float = 0.0

    @property
    def ok(self) -> bool:
        return (
            self.tube <= 1.0 + TUBE_TOLERANCE
            and self.residual <= RESIDUAL_TOLERANCE
            and self.speed <= 1.0 + SPEED_TOLERANCE
            and self.limits <= LIMIT_TOLERANCE
            and self.gravity <= 1.0 + TORQUE_TOLERANCE
            and self.request <= 1.0 + TORQUE_TOLERANCE
            and all(
                math.isfinite(v)
                for v in (self.tube, self.residual, self.speed, self.gravity, self.request)
            )
        )


def check_feasibility(task: HorizonTask, theta: np.ndarray) -> Feasibility:
    """Every constraint of the program at every knot of ``theta`` (N + 1, n)."""
    theta = np.asarray(theta, dtype=float)
    problem = task.problem
    kin, constraint, arm = problem.kinematics, problem.constraint, problem.arm
    if theta.shape != (task.N + 1, arm.n) or not np.all(np.isfinite(theta)):
        return Feasibility(math.inf, math.inf, math.inf, math.inf, 0)
    tube = np.zeros(task.N + 1)
    residual = 0.0
    k = constraint.k
    for n, q in enumerate(theta):
        cfg = kin.at(q)
        tube[n] = np.abs(cfg.p_WE - task.p_d[n]).max() / task.delta
        if constraint.holonomic:
            r = constraint.residual(cfg)
        elif n > 0:
            r = constraint.jacobian(cfg) @ (q[:k] - theta[n - 1, :k]) / task.period
        else:
            r = np.zeros(constraint.m)
        residual = max(residual, float(np.abs(r).max()))
    steps = np.abs(np.diff(theta, axis=0)) / (task.period * task.speed)
    limits = max(0.0, float((arm.q_lower - theta).max()), float((theta - arm.q_upper).max()))
    gravity, request = torque_ratios(task, theta)
    return Feasibility(
        tube=float(tube.max()),
        residual=residual,
        speed=float(steps.max()) if len(steps) else 0.0,
        limits=limits,
        worst_knot=int(tube.argmax()),
        gravity=gravity,
        request=request,
    )


def torque_ratios(task: HorizonTask, theta: np.ndarray) -> tuple[float, float]:
    """(max |g| / gravity bound over knots 1..N, max |tau| / request bound over the
    commands k = 0..N-1; k = 0 only from rest) of ``theta`` (N + 1, n); (0, 0)
    without torque rows, gravity's 0 without its rows
    (:mod:`~drake_constrained.horizon.torque`)."""
    model = task.torque
    if model is None:
        return 0.0, 0.0
    rows = knot_rows(task.problem.arm, model, task.period)
    gravity = 0.0
    if model.gravity_rows:
        gravity = max((float(np.abs(rows.gravity(q)[0]).max()) for q in theta[1:]), default=0.0)
    request = 0.0
    if model.request:
        for k in range(0 if model.from_rest else 1, len(theta) - 1):
            before = theta[k - 1] if k > 0 else None
            value = rows.request(before, theta[k], theta[k + 1])[0]
            request = max(request, float(np.abs(value).max()))
    return gravity, request


def restrict(task: HorizonTask, lo: int, hi: int) -> HorizonTask:
    """The task restricted to knots lo..hi (for the local feasibility check; its
    torque rows start from rest only when lo = 0)."""
    torque = task.torque
    if torque is not None and lo > 0:
        torque = dataclasses.replace(torque, from_rest=False)
    return HorizonTask(
        task.problem,
        task.period,
        task.p_d[lo : hi + 1],
        task.alpha,
        task.weights,
        task.delta,
        task.speed,
        task.kink_branch,
        task.objective_scale,
        torque,
    )
