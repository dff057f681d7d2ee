"""The horizon-optimal trajectory: the per-step SQP's feasible set chained over the task.

Decision variables theta_1 .. theta_N [rad] (theta_0 = q0 fixed, t_n = n T):

    maximise   J = sum_n T_n (a_k w_k(theta_n) + a_r w_r(theta_n))     (trapezoid over n = 0..N)
    subject to |p_e(theta_n) - p_d(t_n)| <= delta per axis               (tube, eq. 39)
               f(theta_n) = 0  (plane, point, rcm)  or                   (eq. 40)
               A(theta_n) (theta_n - theta_n-1)_1..k = 0  (body)
               |theta_n - theta_n-1| <= T v  per joint                    (eq. 42)
               theta^- <= theta_n <= theta^+                              (eq. 41)

with a_k = alpha / s_k, a_r = (1 - alpha) / s_r: the SQP's weights (s_k = s_r = 1
for the paper's problem, the :func:`~drake_constrained.systems.controllers.base.
index_scales` with ``normalize_indices``). J is alpha W_k + (1 - alpha) W_r of
eqs. 43-44 [m^3 s] for the paper's weights. Every per-step SQP run is a feasible
point, so the optimum bounds every per-step method from above in J. The SQP's
regulariser rho |x|^2 is not part of J: it only breaks the per-step ties.

One Drake ``MathematicalProgram`` per solve, with one cost and one constraint per
knot (tube and f of theta_n: 3 + m rows over 7 variables; the speed rows are one
linear constraint per knot over (theta_n-1, theta_n)), so the solver sees the
banded sparsity. Costs and constraints are Python callables returning AutoDiffXd
from value and analytic gradient (:func:`~drake_constrained.maths.indices.
evaluate_indices`, the :class:`~drake_constrained.maths.kinematics.Configuration`
Jacobians); each knot's kinematics and indices are evaluated once per iterate and
shared by its cost and its constraint (:class:`_KnotCache`).

Scheme (:func:`optimise`): overlapping windows of ``window`` knots swept from
t = 0 to t_f, each window one program with its neighbours held fixed (its first
knot's predecessor and its last knot's successor enter the speed rows as
constants), until a sweep gains less than ``tolerance`` (relative) or the time
limit. ``window >= N`` is the plain full-horizon program. Every accepted window
keeps the whole trajectory feasible, so the best feasible trajectory so far is
always at hand for the checkpoint writer. Feasibility is checked on the full T
grid (:func:`check_feasibility`) by the same tolerances the tests use.

No file I/O here: ``checkpoint`` and ``progress`` are callables passed in.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver

from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import ControlProblem, IndexScales, index_scales, speed_limit
from drake_constrained.maths.indices import evaluate_indices, manipulability, w_r
from drake_constrained.solvers import (
    HORIZON_IPOPT_OPTIONS,
    HORIZON_SNOPT_OPTIONS,
    HORIZON_SOLVERS,
    solver_code,
    solver_options,
)

#: Relative slack of the acceptance checks: tube <= delta (1 + 1e-6), speeds <=
#: T v (1 + 1e-6); |f| <= 1e-6 m (m/s for ``body``); limits exact to 1e-12 rad.
TUBE_TOLERANCE = 1e-6
SPEED_TOLERANCE = 1e-6
RESIDUAL_TOLERANCE = 1e-6
LIMIT_TOLERANCE = 1e-12

#: The tube of the reconfigured start's steps is pulled in by this fraction of delta:
#: their SNOPT solutions came out up to 1e-9 m (1e-6 delta) past the bound, right at
#: the acceptance check's edge. The horizon program keeps the full tube (a margin
#: there costs ~4e-9 of J on 0.2 s, more than IPOPT's own overshoot of ~1e-10 m).
START_TUBE_MARGIN = 5e-7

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

    @property
    def N(self) -> int:
        return len(self.p_d) - 1

    @property
    def q0(self) -> np.ndarray:
        return self.problem.q0

    def knot_weights(self) -> np.ndarray:
        """T_n [s] of the trapezoid over n = 0..N."""
        w = np.full(self.N + 1, self.period)
        w[0] = w[-1] = 0.5 * self.period
        return w

    @classmethod
    def from_scenario(cls, scenario, problem: ControlProblem | None = None,
                      horizon_steps: int | None = None) -> HorizonTask:
        """The task of ``scenario`` (the SQP's settings) over its first
        ``horizon_steps`` steps (default: all of it)."""
        from drake_constrained.maths.robot import load_arm
        from drake_constrained.simulation import make_path

        if problem is None:
            problem = ControlProblem.create(load_arm(scenario.robot), scenario.constraint,
                                            scenario.q0)
        c = scenario.controller
        if not (math.isfinite(c.alpha) and 0.0 <= c.alpha <= 1.0):
            raise ValidationError("controller.alpha", c.alpha, "a weight in [0, 1]")
        steps = scenario.steps if horizon_steps is None else int(horizon_steps)
        if not 1 <= steps <= scenario.steps:
            raise ValidationError("horizon", steps * scenario.period,
                                  f"a horizon of at least one step and at most the "
                                  f"task's duration ({scenario.duration:g} s)")
        path = make_path(scenario, problem)
        T = scenario.period
        p_d = np.array([path.evaluate(n * T)[0] for n in range(steps + 1)])
        scales = index_scales(problem) if c.normalize_indices else IndexScales(1.0, 1.0)
        weights = (c.alpha / scales.w_k, (1.0 - c.alpha) / scales.w_r)
        return cls(problem=problem, period=T, p_d=p_d, alpha=float(c.alpha),
                   weights=weights, delta=float(c.delta),
                   speed=speed_limit(problem.arm, c.velocity_bound),
                   kink_branch=int(c.kink_branch),
                   objective_scale=float(c.objective_scale))


# --- objective and feasibility on the full grid -------------------------------------------


def index_values(task: HorizonTask, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(w_k, w_r) [m^3] at every row of ``theta`` (N + 1, n)."""
    kin, constraint = task.problem.kinematics, task.problem.constraint
    values = np.array([(manipulability(cfg.J_kp), w_r(cfg, constraint))
                       for cfg in (kin.at(q) for q in theta)])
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
    """

    tube: float
    residual: float
    speed: float
    limits: float
    worst_knot: int

    @property
    def ok(self) -> bool:
        return (self.tube <= 1.0 + TUBE_TOLERANCE and self.residual <= RESIDUAL_TOLERANCE
                and self.speed <= 1.0 + SPEED_TOLERANCE and self.limits <= LIMIT_TOLERANCE
                and all(math.isfinite(v) for v in (self.tube, self.residual, self.speed)))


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
    return Feasibility(tube=float(tube.max()), residual=residual,
                       speed=float(steps.max()) if len(steps) else 0.0, limits=limits,
                       worst_knot=int(tube.argmax()))


# --- one program over a window of knots ---------------------------------------------------


@dataclass
class _KnotCache:
    """Per knot: the last theta_n evaluated and everything its cost and constraint need
    (Drake evaluates all costs, then all constraints: one kinematics per knot)."""

    entries: dict = field(default_factory=dict)
    evaluations: int = 0

    def at(self, task: HorizonTask, knot: int, q: np.ndarray):
        key = q.tobytes()
        hit = self.entries.get(knot)
        if hit is not None and hit[0] == key:
            return hit[1]
        problem = task.problem
        cfg = problem.kinematics.at(q)
        constraint = problem.constraint
        a_k, a_r = task.weights
        wanted = tuple(name for name, a in (("w_k", a_k), ("w_r", a_r)) if a)
        ind = evaluate_indices(cfg, constraint, kink_branch=task.kink_branch, which=wanted)
        value = a_k * ind.w_k + a_r * ind.w_r
        grad = a_k * ind.grad_w_k + a_r * ind.grad_w_r
        A = constraint.jacobian(cfg)
        entry = (cfg, value, grad, A)
        self.entries[knot] = (key, entry)
        self.evaluations += 1
        return entry


class WindowProgram:
    """The horizon program over knots ``first .. last`` (1-based, inclusive), the
    knots around it held at ``theta`` (the current trajectory, (N + 1, n)).

    ``coupled=False`` drops the speed rows (42): every knot alone in its slice of
    tube, constraint and limits, the relaxation of :func:`decoupled_bound`
    (holonomic kinds only). ``pull_to`` (n,) replaces the indices by |theta - pull_to|^2
    [rad^2] (the steps of :func:`reconfigured_start`); ``tube_margin`` shrinks the
    tube by that fraction of delta."""

    def __init__(self, task: HorizonTask, theta: np.ndarray, first: int, last: int,
                 coupled: bool = True, pull_to: np.ndarray | None = None,
                 tube_margin: float = 0.0):
        self.task = task
        self.first, self.last = first, last
        problem = task.problem
        arm, constraint = problem.arm, problem.constraint
        n, m, k = arm.n, constraint.m, constraint.k
        L = last - first + 1
        T = task.period
        self._cache = _KnotCache()
        self._theta = theta  # read for the fixed neighbours only
        prog = MathematicalProgram()
        X = prog.NewContinuousVariables(L, n, "theta")
        margin_tube = task.delta * (1.0 - tube_margin)
        step = T * task.speed
        scale = task.objective_scale
        knot_T = task.knot_weights()
        lower = np.tile(arm.q_lower, (L, 1))
        upper = np.tile(arm.q_upper, (L, 1))
        # The first knot's step from its fixed predecessor, and the last one's to its
        # fixed successor, are boxes on the knot itself.
        before = theta[first - 1]
        if not (coupled or constraint.holonomic):
            raise ValidationError("constraint.kind", constraint.kind.value,
                                  "a holonomic kind for the decoupled bound")
        if coupled:
            lower[0] = np.maximum(lower[0], before - step)
            upper[0] = np.minimum(upper[0], before + step)
        if last < task.N and coupled:
            after = theta[last + 1]
            lower[-1] = np.maximum(lower[-1], after - step)
            upper[-1] = np.minimum(upper[-1], after + step)
        if np.any(lower > upper):
            raise ValidationError("trajectory", f"knots {first}..{last}",
                                  "fixed neighbours within one speed-bounded step")
        difference = np.hstack([-np.eye(n), np.eye(n)])
        for i in range(L):
            knot = first + i
            if pull_to is None:
                prog.AddCost(self._cost_function(knot, -scale * knot_T[knot]), X[i],
                             description=f"indices_{knot}")
            else:
                prog.AddQuadraticErrorCost(np.eye(n), np.asarray(pull_to, dtype=float),
                                           X[i])
            rows_lower = np.concatenate([task.p_d[knot] - margin_tube, np.zeros(m)])
            rows_upper = np.concatenate([task.p_d[knot] + margin_tube, np.zeros(m)])
            if constraint.holonomic:
                prog.AddConstraint(self._holonomic_rows(knot), rows_lower, rows_upper,
                                   X[i], description=f"tube_f_{knot}")
            else:
                prog.AddConstraint(self._tube_rows(knot), rows_lower[:3], rows_upper[:3],
                                   X[i], description=f"tube_{knot}")
                previous = X[i - 1] if i > 0 else None
                self._add_body_row(prog, knot, previous, X[i], k)
            if i > 0 and coupled:
                prog.AddLinearConstraint(difference, -step, step,
                                         np.concatenate([X[i - 1], X[i]]))
        if not constraint.holonomic and last < task.N:
            self._add_body_row(prog, last + 1, X[-1], None, k)
        prog.AddBoundingBoxConstraint(lower.reshape(-1), upper.reshape(-1), X.reshape(-1))
        self.program, self.X = prog, X
        self.lower, self.upper = lower, upper

    @property
    def evaluations(self) -> int:
        """Knot evaluations (kinematics + indices) so far."""
        return self._cache.evaluations

    # The callables (floats give values; AutoDiffXd gives value and gradient).

    def _cost_function(self, knot: int, factor: float):
        task, cache = self.task, self._cache

        def cost(x):
            if x.dtype != object:
                _, value, _, _ = cache.at(task, knot, np.asarray(x, dtype=float))
                return factor * value
            _, value, grad, _ = cache.at(task, knot, ExtractValue(x).reshape(-1))
            return AutoDiffXd(factor * value, (factor * grad) @ ExtractGradient(x))

        return cost

    def _holonomic_rows(self, knot: int):
        task, cache = self.task, self._cache
        constraint = task.problem.constraint
        m, k = constraint.m, constraint.k

        def rows(x):
            autodiff = x.dtype == object
            q = ExtractValue(x).reshape(-1) if autodiff else np.asarray(x, dtype=float)
            cfg, _, _, A = cache.at(task, knot, q)
            values = np.concatenate([cfg.p_WE, constraint.residual(cfg)])
            if not autodiff:
                return values
            gradient = np.zeros((3 + m, q.size))
            gradient[:3] = cfg.Jv_WE
            gradient[3:, :k] = A  # df/dtheta = A for the holonomic kinds
            return InitializeAutoDiff(values, gradient @ ExtractGradient(x))

        return rows

    def _tube_rows(self, knot: int):
        task, cache = self.task, self._cache

        def rows(x):
            autodiff = x.dtype == object
            q = ExtractValue(x).reshape(-1) if autodiff else np.asarray(x, dtype=float)
            cfg = cache.at(task, knot, q)[0]
            if not autodiff:
                return cfg.p_WE.copy()
            return InitializeAutoDiff(cfg.p_WE, cfg.Jv_WE @ ExtractGradient(x))

        return rows

    def _add_body_row(self, prog, knot: int, previous, current, k: int) -> None:
        """A(theta_knot) (theta_knot - theta_knot-1)_1..k = 0 [rad, times 1/T: m/s],
        with whichever of the two knots is not a variable held at the trajectory."""
        task, cache = self.task, self._cache
        constraint = task.problem.constraint
        m, n = constraint.m, task.problem.arm.n
        fixed_previous = self._theta[knot - 1] if previous is None else None
        fixed_current = self._theta[knot] if current is None else None

        def split(x):
            if previous is None:
                return fixed_previous, x, None
            if current is None:
                return x, fixed_current, None
            return x[:n], x[n:], True

        def row(x):
            autodiff = x.dtype == object
            values = ExtractValue(x).reshape(-1) if autodiff else np.asarray(x, dtype=float)
            q_prev, q_cur, both = split(values)
            cfg, _, _, A = cache.at(task, knot, q_cur)
            dq = q_cur[:k] - q_prev[:k]
            value = A @ dq
            if not autodiff:
                return value
            # d/dq_cur = [A | 0] + sum_b dA[:, b, :] dq_b; d/dq_prev = -[A | 0].
            d_cur = np.zeros((m, n))
            d_cur[:, :k] = A
            d_cur += np.einsum("mbn,b->mn", constraint.jacobian_derivative(cfg), dq)
            d_prev = np.zeros((m, n))
            d_prev[:, :k] = -A
            if both:
                gradient = np.hstack([d_prev, d_cur])
            elif previous is None:
                gradient = d_cur
            else:
                gradient = d_prev
            return InitializeAutoDiff(value, gradient @ ExtractGradient(x))

        variables = [v for v in (previous, current) if v is not None]
        prog.AddConstraint(row, np.zeros(m), np.zeros(m), np.concatenate(variables),
                           description=f"body_{knot}")

    def solve(self, solver: str = "ipopt", time_limit: float | None = None,
              on_iterate: Callable[[np.ndarray], None] | None = None):
        """Solve from the current trajectory's window; returns (theta_window, result)."""
        guess = np.clip(self._theta[self.first: self.last + 1], self.lower, self.upper)
        if solver == "ipopt":
            engine, table, limit_key = IpoptSolver(), HORIZON_IPOPT_OPTIONS, "max_wall_time"
        elif solver == "snopt":
            engine, table, limit_key = SnoptSolver(), HORIZON_SNOPT_OPTIONS, "Time limit"
        else:
            raise ValidationError("solver", solver, f"one of {list(HORIZON_SOLVERS)}")
        limit = {} if time_limit is None else {limit_key: max(1.0, time_limit)}
        options = solver_options(engine.solver_id(), table, **limit)
        if on_iterate is not None:
            self.program.AddVisualizationCallback(
                lambda x: on_iterate(np.asarray(x).reshape(self.X.shape)),
                self.X.reshape(-1))
        # X is column-major in the program's variable order: go through Drake's
        # variable look-up rather than reshaping the raw vectors.
        initial = np.zeros(self.program.num_vars())
        initial[self.program.FindDecisionVariableIndices(self.X.reshape(-1))] = \
            guess.reshape(-1)
        result = engine.Solve(self.program, initial, options)
        return result.GetSolution(self.X), result


# --- the scheme ---------------------------------------------------------------------------


@dataclass
class HorizonSolution:
    """The best feasible trajectory found and how it was found.

    Attributes:
        theta: (N + 1, n) [rad], theta[0] = q0.
        objective: J of ``theta``; ``start_objective`` J of the start (None if the
            start was infeasible).
        feasibility: :class:`Feasibility` of ``theta`` on the full grid.
        status: ``converged`` (a sweep gained < tolerance), ``time_limit``,
            ``sweep_limit`` or ``failed`` (no feasible trajectory).
        sweeps, windows (programs solved), evaluations (knot evaluations:
        kinematics and indices of one knot at a new theta, about the solver's
        evaluations times the knots), wall_time_s, solver_codes (per program).
    """

    theta: np.ndarray
    objective: float
    start_objective: float | None
    feasibility: Feasibility
    status: str
    sweeps: int
    windows: int
    evaluations: int
    wall_time_s: float
    solver: str
    solver_codes: list[int] = field(default_factory=list)
    history: list[dict] = field(default_factory=list)


def window_bounds(N: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """(first, last) knots of the windows covering 1..N (1-based, inclusive)."""
    if window >= N:
        return [(1, N)]
    stride = max(1, window - overlap)
    bounds = []
    first = 1
    while True:
        last = min(N, first + window - 1)
        bounds.append((first, last))
        if last == N:
            return bounds
        first += stride


def optimise(task: HorizonTask, start: np.ndarray, *, window: int | None = None,
             overlap: int | None = None, solver: str = "ipopt",
             time_limit: float | None = None, max_sweeps: int = 20,
             tolerance: float = 1e-9,
             checkpoint: Callable[[np.ndarray, dict], None] | None = None,
             progress: Callable[[dict], None] | None = None,
             check_every_s: float = 20.0) -> HorizonSolution:
    """Maximise J from ``start`` ((N + 1, n), start[0] = q0; it need not be feasible).

    ``window`` knots per program (None: the whole horizon) overlapping by
    ``overlap`` (default a quarter window); sweeps until one gains less than
    ``tolerance`` relative, ``max_sweeps`` or ``time_limit`` [s] of wall time.
    ``checkpoint(theta, info)`` gets every new best feasible trajectory (also the
    solver's iterates of a long single program, checked every ``check_every_s``);
    ``progress(info)`` every window and every ``check_every_s``. A failed window is
    kept out (its solver code is in ``solver_codes``).
    """
    started = time.perf_counter()
    N = task.N
    theta = np.array(start, dtype=float)
    if theta.shape != (N + 1, task.problem.arm.n):
        raise ValidationError("start", list(theta.shape),
                              f"a trajectory of shape ({N + 1}, {task.problem.arm.n})")
    theta[0] = task.q0
    window = N if window is None else max(1, min(int(window), N))
    overlap = window // 4 if overlap is None else max(0, min(int(overlap), window - 1))
    bounds = window_bounds(N, window, overlap)
    feasible = check_feasibility(task, theta).ok
    current = objective(task, theta) if feasible else None
    start_objective = current
    best = theta.copy() if feasible else None
    best_objective = current if feasible else -math.inf
    codes: list[int] = []
    history: list[dict] = []
    evaluations = windows_solved = sweeps = 0
    status = "sweep_limit"

    def elapsed() -> float:
        return time.perf_counter() - started

    def remaining() -> float | None:
        return None if time_limit is None else time_limit - elapsed()

    def offer(candidate: np.ndarray, value: float, label: str) -> None:
        nonlocal best, best_objective
        if value > best_objective:
            best, best_objective = candidate.copy(), value
            if checkpoint is not None:
                checkpoint(best, {"objective": value, "start_objective": start_objective,
                                  "label": label, "wall_time_s": elapsed()})

    def watcher(first: int, last: int):
        """The solver's iterates of one long program: progress, and a checkpoint when
        an iterate is feasible on the full grid and better."""
        state = {"next": elapsed() + check_every_s, "iterates": 0}

        def on_iterate(x: np.ndarray) -> None:
            state["iterates"] += 1
            if elapsed() < state["next"]:
                return
            state["next"] = elapsed() + check_every_s
            candidate = theta.copy()
            candidate[first: last + 1] = x
            info = {"window": [first, last], "iterates": state["iterates"],
                    "wall_time_s": elapsed()}
            if check_feasibility(task, candidate).ok:
                info["objective"] = objective(task, candidate)
                offer(candidate, info["objective"], f"iterate {state['iterates']}")
            if progress is not None:
                progress(info)

        return on_iterate

    for sweep in range(1, max_sweeps + 1):
        sweeps = sweep
        sweep_start = current
        out_of_time = False
        for first, last in bounds:
            left = remaining()
            if left is not None and left <= 0:
                out_of_time = True
                break
            program = WindowProgram(task, theta, first, last)
            long_solve = len(bounds) == 1 and (checkpoint is not None or progress is not None)
            x, result = program.solve(solver, time_limit=left,
                                      on_iterate=watcher(first, last) if long_solve else None)
            evaluations += program.evaluations
            windows_solved += 1
            codes.append(solver_code(result))
            if np.all(np.isfinite(x)):
                candidate = theta.copy()
                candidate[first: last + 1] = x
                if feasible:
                    # Only the window's knots and its two junctions changed.
                    lo, hi = first - 1, min(N, last + 1)
                    gain = (_window_objective(task, candidate, first, last)
                            - _window_objective(task, theta, first, last))
                    if gain >= 0 and check_feasibility(_piece(task, lo, hi),
                                                       candidate[lo: hi + 1]).ok:
                        theta, current = candidate, current + gain
                else:
                    theta = candidate  # an infeasible start: take every solve
                    if last == N and check_feasibility(task, theta).ok:
                        feasible, current = True, objective(task, theta)
            if feasible:
                offer(theta, current, f"sweep {sweep}, knots {first}-{last}")
            info = {"sweep": sweep, "window": [first, last], "windows": len(bounds),
                    "solver_code": codes[-1], "success": bool(result.is_success()),
                    "feasible": feasible, "objective": current,
                    "wall_time_s": elapsed()}
            history.append(info)
            if progress is not None:
                progress(info)
        if out_of_time:
            status = "time_limit"
            break
        if len(bounds) == 1:
            status = ("time_limit" if codes[-1] == _IPOPT_WALL_TIME and solver == "ipopt"
                      else "converged" if result.is_success() else "solver_stop")
            break
        if (sweep_start is not None and current is not None
                and current - sweep_start <= tolerance * abs(current)):
            status = "converged"
            break
    if best is None and check_feasibility(task, theta).ok:
        # An infeasible start stopped (time limit) before its first sweep ended: the
        # windows solved so far and the start's rest may still be feasible.
        best = theta
    if best is None:
        return HorizonSolution(theta, -math.inf, start_objective,
                               check_feasibility(task, theta), "failed", sweeps,
                               windows_solved, evaluations, elapsed(), solver, codes,
                               history)
    return HorizonSolution(best, objective(task, best), start_objective,
                           check_feasibility(task, best), status, sweeps, windows_solved,
                           evaluations, elapsed(), solver, codes, history)


#: Drake's IpoptSolverDetails.status for "Wall time exceeded".
_IPOPT_WALL_TIME = 3


def _piece(task: HorizonTask, lo: int, hi: int) -> HorizonTask:
    """The task restricted to knots lo..hi (for the local feasibility check)."""
    return HorizonTask(task.problem, task.period, task.p_d[lo: hi + 1], task.alpha,
                       task.weights, task.delta, task.speed, task.kink_branch,
                       task.objective_scale)


def _window_objective(task: HorizonTask, theta: np.ndarray, first: int, last: int) -> float:
    piece = theta[first: last + 1]
    wk, wr = index_values(task, piece)
    a_k, a_r = task.weights
    return float(task.knot_weights()[first: last + 1] @ (a_k * wk + a_r * wr))


# --- one optimal run of a scenario: start, solve, replay --------------------------------

#: Where a solve can start: the per-step SQP (the scenario's kink branch or the other
#: one), kinematic control (the scenario's gains), the QP, the SQP run perturbed, or
#: :func:`reconfigured_start` (into the best basin a search of the slice at 1 s finds).
STARTS = ("sqp", "sqp-other-branch", "kinematic", "qp", "perturbed", "reconfigured")


@dataclass
class OptimalRun:
    """The replayed optimum (``result``: logs and ``summary`` as every simulation has,
    plus the keys of :func:`optimal_summary`), its solution and the SQP run."""

    result: object  # SimulationResult of the replay
    solution: HorizonSolution
    sqp: object  # SimulationResult of the per-step SQP of the same scenario
    task: HorizonTask


def _start_scenario(scenario, start: str):
    c = scenario.controller
    if start in ("sqp", "perturbed"):
        return scenario.with_overrides({"controller.kind": "sqp"})
    if start == "sqp-other-branch":
        return scenario.with_overrides({"controller.kind": "sqp",
                                        "controller.kink_branch": -c.kink_branch or 1})
    return scenario.with_overrides({"controller.kind": start})


def check_optimal_scenario(scenario, horizon: float | None = None) -> int:
    """The number of knots N of the horizon, or :class:`ValidationError` for what the
    horizon program cannot take (the tube is checked once the SQP has run)."""
    if scenario.internal_loop.kind != "ideal":
        raise ValidationError("internal_loop.kind", scenario.internal_loop.kind,
                              "ideal (the horizon program is kinematic: theta_dot = "
                              "theta_dot_d)")
    alpha = scenario.controller.alpha
    if not (math.isfinite(alpha) and 0.0 <= alpha <= 1.0):
        raise ValidationError("controller.alpha", alpha, "a weight in [0, 1]")
    if horizon is None:
        return scenario.steps
    if not (math.isfinite(horizon) and horizon > 0):
        raise ValidationError("horizon", horizon, "a horizon > 0 [s]")
    steps = int(round(horizon / scenario.period))
    if horizon > scenario.duration * (1 + 1e-12) or steps < 1:
        raise ValidationError("horizon", horizon, f"a horizon of at least one control "
                              f"period ({scenario.period:g} s) and at most the task's "
                              f"duration ({scenario.duration:g} s)")
    return steps


def prepare_task(scenario, horizon: float | None = None, arm=None):
    """(scenario cut to ``horizon`` [s], its arm, the per-step SQP run over it, the
    :class:`HorizonTask`): what every horizon solve of a scenario starts from.

    Raises :class:`ValidationError` as :func:`check_optimal_scenario` does, and for a
    tube the arm cannot keep (the per-step SQP needed its fallback)."""
    from drake_constrained.maths.robot import load_arm
    from drake_constrained.simulation import simulate

    steps = check_optimal_scenario(scenario, horizon)
    scenario = scenario.with_overrides({"duration": steps * scenario.period})
    arm = arm if arm is not None else load_arm(scenario.robot)
    sqp = simulate(scenario=scenario.with_overrides({"controller.kind": "sqp"}), arm=arm)
    failed = sqp.summary["failed_steps"]
    if failed:
        raise ValidationError(
            "controller.delta", scenario.controller.delta,
            f"a tube the arm can keep at velocity_bound = "
            f"{scenario.controller.velocity_bound:g} rad/s (the per-step SQP needed its "
            f"fallback at {sqp.summary['solver_failures']} steps, first at t = "
            f"{failed[0]['t']:g} s)")
    task = HorizonTask.from_scenario(scenario, ControlProblem.create(
        arm, scenario.constraint, scenario.q0))
    return scenario, arm, sqp, task


def solve_scenario(scenario, *, start: str = "sqp", horizon: float | None = None,
                   window: int | None = None, solver: str = "ipopt",
                   time_limit: float | None = None, seed: int = 0,
                   perturbation: float = 0.02, target_time: float = 1.0,
                   resume: np.ndarray | None = None,
                   checkpoint: Callable[[np.ndarray, dict], None] | None = None,
                   progress: Callable[[dict], None] | None = None,
                   arm=None) -> OptimalRun:
    """The horizon optimum of ``scenario`` (its SQP settings and alpha), replayed.

    ``start`` one of :data:`STARTS` (``perturbed``: the SQP run plus seeded uniform
    noise of +-``perturbation`` rad, infeasible; ``reconfigured``: towards the best
    configuration found in the slice at ``target_time`` [s]); ``resume`` a trajectory to start
    from instead (a checkpoint). ``horizon`` [s] <= the task's duration (the
    scenario is cut to it). Raises :class:`ValidationError` for an internal loop
    other than ideal, alpha outside [0, 1], a horizon longer than the task, and a
    tube the arm cannot keep (the per-step SQP needed its fallback).
    """
    from drake_constrained.simulation import simulate
    from drake_constrained.systems.replay import TrajectoryReplay

    if start not in STARTS:
        raise ValidationError("start", start, f"one of {list(STARTS)}")
    if solver not in HORIZON_SOLVERS:
        raise ValidationError("solver", solver, f"one of {list(HORIZON_SOLVERS)}")
    scenario, arm, sqp, task = prepare_task(scenario, horizon, arm)
    if resume is not None:
        initial = np.asarray(resume, dtype=float)
    elif start == "sqp":
        initial = sqp.theta
    elif start == "reconfigured":
        if not (math.isfinite(target_time) and target_time > 0):
            raise ValidationError("target_time", target_time, "a time > 0 [s]")
        knot = min(task.N, max(1, int(round(target_time / task.period))))
        target = best_in_slice(task, sqp.theta, knot, seed=seed)
        initial = reconfigured_start(task, target, progress=progress)
    else:
        initial = simulate(scenario=_start_scenario(scenario, start), arm=arm).theta
        if start == "perturbed":
            noise = np.random.default_rng(seed).uniform(-perturbation, perturbation,
                                                        initial.shape)
            noise[0] = 0.0
            initial = np.clip(initial + noise, arm.q_lower, arm.q_upper)
    solution = optimise(task, initial, window=window, solver=solver,
                        time_limit=time_limit, checkpoint=checkpoint, progress=progress)
    if solution.status == "failed" and time_limit is not None and \
            solution.wall_time_s >= 0.99 * time_limit:
        raise ValidationError("time_limit", time_limit,
                              f"enough time for a first feasible trajectory ({solver} "
                              f"had none after {solution.wall_time_s:.0f} s from the "
                              f"{start} start)")
    if solution.status == "failed":
        raise ValidationError("controller.delta", scenario.controller.delta,
                              "a tube in which the horizon program finds a feasible "
                              f"trajectory ({solver} found none from the {start} start)")
    replay = simulate(scenario=scenario, arm=arm, controller_factory=lambda problem, T:
                      TrajectoryReplay(problem, T, solution.theta))
    replay.summary.update(optimal_summary(task, solution, sqp, start))
    return OptimalRun(result=replay, solution=solution, sqp=sqp, task=task)


def optimal_summary(task: HorizonTask, solution: HorizonSolution, sqp, start: str) -> dict:
    """The keys ``optimal`` adds to a replay's summary (J in the SQP's weights)."""
    sqp_objective = objective(task, sqp.theta)
    f = solution.feasibility
    return {
        "controller": "optimal",
        "alpha": task.alpha,
        "objective": solution.objective,
        "objective_definition": "sum_n T_n (a_k w_k + a_r w_r)(theta_n), trapezoid, "
                                f"a_k = {task.weights[0]:.6g}, a_r = {task.weights[1]:.6g}",
        "sqp_objective": sqp_objective,
        "sqp_W_k": sqp.summary["W_k"],
        "sqp_W_r": sqp.summary["W_r"],
        "gain_over_sqp": (solution.objective - sqp_objective) / abs(sqp_objective)
        if sqp_objective else None,
        "start": start,
        "start_objective": solution.start_objective,
        "solver": solution.solver,
        "solver_status": solution.status,
        "solver_codes": sorted(set(solution.solver_codes)),
        "solver_evaluations": solution.evaluations,
        "windows": solution.windows,
        "sweeps": solution.sweeps,
        "optimal_wall_time_s": solution.wall_time_s,
        "feasibility": {"tube_ratio": f.tube, "residual": f.residual,
                        "speed_ratio": f.speed, "limit_overshoot_rad": f.limits,
                        "ok": f.ok},
    }


# --- an upper bound: every knot on its own ---------------------------------------------


@dataclass
class DecoupledBound:
    """J_bound = sum_n T_n max over the n-th slice (tube, constraint, limits; no speed
    bound) of a_k w_k + a_r w_r: above every feasible trajectory's J when each
    slice's maximum is global.

    Attributes:
        objective: J_bound (theta_0's term is its own value: it is fixed).
        per_knot: (N + 1,) the slice maxima found (continuation from knot to knot,
            each knot also started from ``reference``).
        reference_per_knot: (N + 1,) a_k w_k + a_r w_r of ``reference``.
        restart_gain: per sampled knot, the best a random restart found over the
            continuation's value (relative; <= 0 when no better basin turned up).
        sampled: the sampled knots.
    """

    objective: float
    per_knot: np.ndarray
    reference_per_knot: np.ndarray
    restart_gain: np.ndarray
    sampled: np.ndarray
    wall_time_s: float


def decoupled_bound(task: HorizonTask, reference: np.ndarray, *, samples: int = 8,
                    restarts: int = 20, seed: int = 0, solver: str = "snopt"
                    ) -> DecoupledBound:
    """Maximise every knot alone (see :class:`DecoupledBound`); ``reference`` (e.g.
    the SQP run, (N + 1, n)) is one start per knot, the previous knot's maximiser
    the other; ``samples`` knots also get ``restarts`` random starts in the limits."""
    started = time.perf_counter()
    N, arm = task.N, task.problem.arm
    reference = np.asarray(reference, dtype=float)
    a_k, a_r = task.weights
    wk, wr = index_values(task, reference)
    reference_values = a_k * wk + a_r * wr
    values = reference_values.copy()
    best_theta = reference.copy()
    rng = np.random.default_rng(seed)

    def solve_knot(n: int, guess: np.ndarray) -> tuple[float, np.ndarray] | None:
        trial = best_theta.copy()
        trial[n] = guess
        program = WindowProgram(task, trial, n, n, coupled=False)
        x, result = program.solve(solver)
        q = x.reshape(-1)
        piece = _piece(task, n, n)
        if not (result.is_success() and check_feasibility(piece, q[None, :]).ok):
            return None
        k_value, r_value = index_values(piece, q[None, :])
        return float(a_k * k_value[0] + a_r * r_value[0]), q

    for n in range(1, N + 1):
        for guess in (reference[n], best_theta[n - 1]):
            found = solve_knot(n, guess)
            if found is not None and found[0] > values[n]:
                values[n], best_theta[n] = found
    sampled = np.unique(np.linspace(1, N, min(samples, N)).round().astype(int))
    gains = np.zeros(len(sampled))
    for i, n in enumerate(sampled):
        best = -math.inf
        for _ in range(restarts):
            guess = arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower)
            found = solve_knot(int(n), guess)
            if found is not None:
                best = max(best, found[0])
        gains[i] = (best - values[n]) / abs(values[n]) if values[n] else 0.0
    return DecoupledBound(objective=float(task.knot_weights() @ values), per_knot=values,
                          reference_per_knot=reference_values, restart_gain=gains,
                          sampled=sampled, wall_time_s=time.perf_counter() - started)


# --- into another basin: what a per-step method never does -----------------------------


def best_in_slice(task: HorizonTask, reference: np.ndarray, knot: int, *,
                  restarts: int = 30, seed: int = 0, solver: str = "snopt") -> np.ndarray:
    """The best maximiser of a_k w_k + a_r w_r over knot ``knot``'s slice (tube,
    constraint, limits) found from ``restarts`` seeded random starts in the limits
    and from ``reference[knot]`` [rad]."""
    arm = task.problem.arm
    rng = np.random.default_rng(seed)
    piece = _piece(task, knot, knot)
    a_k, a_r = task.weights
    best, best_q = -math.inf, np.asarray(reference[knot], dtype=float)
    guesses = [best_q] + [arm.q_lower + rng.random(arm.n) * (arm.q_upper - arm.q_lower)
                          for _ in range(restarts)]
    for guess in guesses:
        trial = np.array(reference, dtype=float)
        trial[knot] = guess
        x, result = WindowProgram(task, trial, knot, knot, coupled=False).solve(solver)
        q = x.reshape(-1)
        if result.is_success() and check_feasibility(piece, q[None, :]).ok:
            wk, wr = index_values(piece, q[None, :])
            value = a_k * wk[0] + a_r * wr[0]
            if value > best:
                best, best_q = value, q
    return best_q


def reconfigured_start(task: HorizonTask, target: np.ndarray, *, stall_steps: int = 50,
                       solver: str = "snopt",
                       progress: Callable[[dict], None] | None = None) -> np.ndarray:
    """A feasible trajectory that first moves towards ``target`` (n,) [rad] as fast as
    the tube, the constraint, the speed bound and the limits let it (each step
    minimises |theta_n - target|^2), and once that distance has not shrunk for
    ``stall_steps`` steps climbs the indices greedily (each step maximises
    a_k w_k + a_r w_r: the SQP's step without its regulariser).

    The greedy step never goes down a valley of w to reach a better basin; this one
    does, which is what the horizon optimum can do and the per-step methods cannot.
    Returns (N + 1, n) [rad].
    """
    N = task.N
    theta = np.empty((N + 1, task.problem.arm.n))
    theta[0] = task.q0
    target = np.asarray(target, dtype=float)
    closest, since = math.inf, 0
    reaching = True
    for n in range(1, N + 1):
        theta[n] = theta[n - 1]
        piece = _piece(task, 0, n)
        program = WindowProgram(piece, theta[: n + 1], n, n,
                                pull_to=target if reaching else None,
                                tube_margin=START_TUBE_MARGIN)
        x, result = program.solve(solver)
        q = x.reshape(-1)
        step = np.vstack([theta[n - 1], q])
        # Whatever the solver says, a step is kept only if it is feasible: SNOPT's
        # "cannot be improved" (41) often stops at a fine point, and a "success" can
        # sit a feasibility tolerance outside the tube; else the other solver, once.
        if not check_feasibility(_piece(task, n - 1, n), step).ok:
            x, result = program.solve("ipopt" if solver == "snopt" else "snopt")
            q = x.reshape(-1)
            step = np.vstack([theta[n - 1], q])
            if not check_feasibility(_piece(task, n - 1, n), step).ok:
                raise ValidationError(
                    "start", "reconfigured", f"a start whose step {n} (t = "
                    f"{n * task.period:g} s) solves ({solver} code "
                    f"{solver_code(result)})")
        theta[n] = q
        if reaching:
            distance = float(np.linalg.norm(q - target))
            if distance < closest - 1e-4:
                closest, since = distance, 0
            else:
                since += 1
            reaching = since < stall_steps
        if progress is not None and n % 200 == 0:
            progress({"start": "reconfigured", "knot": n, "reaching": reaching,
                      "wall_time_s": None})
    return theta
