"""The horizon program over a window of knots, one Drake ``MathematicalProgram``.

One cost and one constraint per knot (tube and f of theta_n: 3 + m rows over 7
variables; the speed rows are one linear constraint per knot over
(theta_n-1, theta_n)), so the solver sees the banded sparsity. Costs and constraints
are Python callables returning AutoDiffXd from value and analytic gradient; each
knot's kinematics and indices are evaluated once per iterate and shared by its cost
and its constraint (:class:`_KnotCache`): for ``plane`` and ``point`` by one compiled
call on the chain (:func:`knot_terms`, the SQP's terms: 6-8x cheaper per knot, the
families' search behind the servo ~1.5x faster), else by Drake's
:class:`~drake_constrained.maths.kinematics.Configuration` and
:func:`~drake_constrained.maths.indices.evaluate_indices`. The task is
:mod:`~drake_constrained.horizon.task`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.task import HorizonTask, check_feasibility, index_values, restrict
from drake_constrained.horizon.torque import knot_rows
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.maths.step_qp import WorldQpTerms
from drake_constrained.solvers import (
    HORIZON_IPOPT_OPTIONS,
    HORIZON_SNOPT_OPTIONS,
    HORIZON_SOLVERS,
    solver_code,
    solver_options,
)

#: The tube of the reconfigured start's steps is pulled in by this fraction of delta:
#: their SNOPT solutions came out up to 1e-9 m (1e-6 delta) past the bound, right at
#: the acceptance check's edge. The horizon program keeps the full tube (a margin
#: there costs ~4e-9 of J on 0.2 s, more than IPOPT's own overshoot of ~1e-10 m).
START_TUBE_MARGIN = 5e-7


class KnotEntry(NamedTuple):
    """One knot's evaluation at theta_n [rad]: p_WE [m] and Jv_WE (3, n) in W, the
    constraint's f [m] and A (m, k), g = a_k w_k + a_r w_r [m^3] and its gradient
    (n,); ``cfg`` the Drake :class:`~drake_constrained.maths.kinematics.Configuration`
    (``None`` on the compiled path, which the non-holonomic rows do not take)."""

    p_WE: np.ndarray
    Jv_WE: np.ndarray
    f: np.ndarray
    value: float
    grad: np.ndarray
    A: np.ndarray
    cfg: object = None


#: Whether :func:`knot_terms` gives the compiled terms where they apply (a test or
#: benchmark turns it off to compare: benchmarks/knot_terms.py).
COMPILED_KNOTS = True


def knot_terms(task: HorizonTask) -> WorldQpTerms | None:
    """The compiled per-knot terms of ``task`` (the SQP's, on the chain: one call for
    p_WE, its Jacobian, f, A, g and its gradient, Drake's and
    :func:`~drake_constrained.maths.indices.evaluate_indices`' numbers to round-off)
    where its constraint's directions are fixed in W (``plane``, ``point``), else
    ``None`` (Drake's kinematics and the indices in numpy)."""
    constraint = task.problem.constraint
    if not (COMPILED_KNOTS and constraint.world_directions):
        return None
    a_k, a_r = task.weights
    return WorldQpTerms(
        task.problem.chain, constraint.D_W, constraint.p_WC0, a_k, a_r, task.kink_branch
    )


@dataclass
class _KnotCache:
    """Per knot: the last theta_n evaluated and everything its cost and constraint need
    (Drake evaluates all costs, then all constraints: one evaluation per knot).
    ``terms``: :func:`knot_terms` (``None``: Drake's kinematics and the indices)."""

    terms: WorldQpTerms | None = None
    entries: dict = field(default_factory=dict)
    evaluations: int = 0

    def at(self, task: HorizonTask, knot: int, q: np.ndarray) -> KnotEntry:
        key = q.tobytes()
        hit = self.entries.get(knot)
        if hit is not None and hit[0] == key:
            return hit[1]
        terms = self.terms
        if terms is not None:
            value = terms.evaluate(q)
            k = task.problem.constraint.k
            # Copies: the terms' buffers are overwritten by the next knot's call.
            entry = KnotEntry(
                terms.p_WE.copy(),
                terms.rows[:3].copy(),
                terms.f.copy(),
                float(value),
                terms.gradient.copy(),
                terms.rows[3:, :k].copy(),
            )
        else:
            problem = task.problem
            cfg = problem.kinematics.at(q)
            constraint = problem.constraint
            a_k, a_r = task.weights
            wanted = tuple(name for name, a in (("w_k", a_k), ("w_r", a_r)) if a)
            ind = evaluate_indices(cfg, constraint, kink_branch=task.kink_branch, which=wanted)
            entry = KnotEntry(
                cfg.p_WE,
                cfg.Jv_WE,
                constraint.residual(cfg),
                a_k * ind.w_k + a_r * ind.w_r,
                a_k * ind.grad_w_k + a_r * ind.grad_w_r,
                constraint.jacobian(cfg),
                cfg,
            )
        self.entries[knot] = (key, entry)
        self.evaluations += 1
        return entry


class WindowProgram:
    """The horizon program over knots ``first .. last`` (1-based, inclusive), the
    knots around it held at ``theta`` (the current trajectory, (N + 1, n)).

    ``coupled=False`` drops the speed rows (42): every knot alone in its slice of
    tube, constraint and limits, the relaxation of
    :func:`~drake_constrained.studies.bound.decoupled_bound` (holonomic kinds only).
    ``pull_to`` (n,) replaces the indices by |theta - pull_to|^2 [rad^2] (the steps of
    the starts of :mod:`~drake_constrained.horizon.families`),
    ``pull_weights`` (n,) its metric's diagonal (default 1); ``tube_margin``
    shrinks the tube by that fraction of delta, ``torque_margin`` the torque rows'
    bounds by that fraction (the braking start's steps keep room to brake).
    ``load`` (holonomic kinds): a per-knot load every knot keeps within +-``load.
    bound``, its ``load.at(q)`` -> (values (r,), derivative (r, n)) appended to the
    knot's tube and f rows (one callback per knot: the families' slices behind the
    servo, :class:`~drake_constrained.horizon.families.SliceLoad`)."""

    def __init__(
        self,
        task: HorizonTask,
        theta: np.ndarray,
        first: int,
        last: int,
        coupled: bool = True,
        pull_to: np.ndarray | None = None,
        tube_margin: float = 0.0,
        pull_weights: np.ndarray | None = None,
        torque_margin: float = 0.0,
        load=None,
    ):
        self.task = task
        self.first, self.last = first, last
        problem = task.problem
        arm, constraint = problem.arm, problem.constraint
        n, m, k = arm.n, constraint.m, constraint.k
        L = last - first + 1
        self._cache = _KnotCache(knot_terms(task))
        self._theta = theta  # read for the fixed neighbours only
        prog = MathematicalProgram()
        X = prog.NewContinuousVariables(L, n, "theta")
        # Each knot is the per-step problem's (laws/step_problem.py): its tube, its
        # box on the configuration, and the speed bound of eq. 42 as the rows
        # between two free knots.
        box, tube = task.box, task.tube(tube_margin)
        step = box.period * box.speed_limit
        scale = task.objective_scale
        knot_T = task.knot_weights()
        lower = np.tile(arm.q_lower, (L, 1))
        upper = np.tile(arm.q_upper, (L, 1))
        # The first knot's step from its fixed predecessor, and the last one's to its
        # fixed successor, are boxes on the knot itself.
        before = theta[first - 1]
        if not (coupled or constraint.holonomic):
            raise ValidationError(
                "constraint.kind", constraint.kind.value, "a holonomic kind for the decoupled bound"
            )
        if load is not None and not constraint.holonomic:
            raise ValidationError(
                "constraint.kind", constraint.kind.value, "a holonomic kind for a load"
            )
        if coupled:
            lower[0], upper[0] = box.position_bounds(before)
        if last < task.N and coupled:
            lo, hi = box.position_bounds(theta[last + 1])
            lower[-1] = np.maximum(lower[-1], lo)
            upper[-1] = np.minimum(upper[-1], hi)
        if np.any(lower > upper):
            raise ValidationError(
                "trajectory",
                f"knots {first}..{last}",
                "fixed neighbours within one speed-bounded step",
            )
        difference = np.hstack([-np.eye(n), np.eye(n)])
        for i in range(L):
            knot = first + i
            if pull_to is None:
                prog.AddCost(
                    self._cost_function(knot, -scale * knot_T[knot]),
                    X[i],
                    description=f"indices_{knot}",
                )
            else:
                metric = np.eye(n) if pull_weights is None else np.diag(pull_weights)
                prog.AddQuadraticErrorCost(metric, np.asarray(pull_to, dtype=float), X[i])
            tube_lower, tube_upper = tube.plain(task.p_d[knot])
            rows_lower = np.concatenate([tube_lower, np.zeros(m)])
            rows_upper = np.concatenate([tube_upper, np.zeros(m)])
            if constraint.holonomic:
                if load is not None:
                    rows_lower = np.concatenate([rows_lower, -load.bound])
                    rows_upper = np.concatenate([rows_upper, load.bound])
                prog.AddConstraint(
                    self._holonomic_rows(knot, load),
                    rows_lower,
                    rows_upper,
                    X[i],
                    description=f"tube_f_{knot}",
                )
            else:
                prog.AddConstraint(
                    self._tube_rows(knot),
                    rows_lower[:3],
                    rows_upper[:3],
                    X[i],
                    description=f"tube_{knot}",
                )
                previous = X[i - 1] if i > 0 else None
                self._add_body_row(prog, knot, previous, X[i], k)
            if i > 0 and coupled:
                prog.AddLinearConstraint(difference, -step, step, np.concatenate([X[i - 1], X[i]]))
        if not constraint.holonomic and last < task.N:
            self._add_body_row(prog, last + 1, X[-1], None, k)
        if task.torque is not None:
            self._add_torque_rows(prog, X, coupled, 1.0 - torque_margin)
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
                return factor * cache.at(task, knot, np.asarray(x, dtype=float)).value
            entry = cache.at(task, knot, ExtractValue(x).reshape(-1))
            return AutoDiffXd(factor * entry.value, (factor * entry.grad) @ ExtractGradient(x))

        return cost

    def _holonomic_rows(self, knot: int, load=None):
        task, cache = self.task, self._cache
        constraint = task.problem.constraint
        m, k = constraint.m, constraint.k

        def rows(x):
            autodiff = x.dtype == object
            q = ExtractValue(x).reshape(-1) if autodiff else np.asarray(x, dtype=float)
            entry = cache.at(task, knot, q)
            if load is None:
                values = np.concatenate([entry.p_WE, entry.f])
            else:
                load_values, load_gradient = load.at(q)
                values = np.concatenate([entry.p_WE, entry.f, load_values])
            if not autodiff:
                return values
            gradient = np.zeros((values.size, q.size))
            gradient[:3] = entry.Jv_WE
            gradient[3 : 3 + m, :k] = entry.A  # df/dtheta = A for the holonomic kinds
            if load is not None:
                gradient[3 + m :] = load_gradient
            return InitializeAutoDiff(values, gradient @ ExtractGradient(x))

        return rows

    def _tube_rows(self, knot: int):
        task, cache = self.task, self._cache

        def rows(x):
            autodiff = x.dtype == object
            q = ExtractValue(x).reshape(-1) if autodiff else np.asarray(x, dtype=float)
            entry = cache.at(task, knot, q)
            if not autodiff:
                return entry.p_WE.copy()
            return InitializeAutoDiff(entry.p_WE, entry.Jv_WE @ ExtractGradient(x))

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
            entry = cache.at(task, knot, q_cur)
            cfg, A = entry.cfg, entry.A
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
        prog.AddConstraint(
            row, np.zeros(m), np.zeros(m), np.concatenate(variables), description=f"body_{knot}"
        )

    def _add_torque_rows(self, prog, X, coupled: bool, bound: float = 1.0) -> None:
        """Gravity's rows at every knot of the window (unless the model has none) and
        (``servo``, coupled) the request's of every command that involves one of its
        knots, k = first - 1 .. last + 1 (the knots around the window held at the
        trajectory), as ratios within [-1, 1] (:mod:`~drake_constrained.horizon.torque`)."""
        task, first, last = self.task, self.first, self.last
        rows = knot_rows(task.problem.arm, task.torque, task.period)
        ones = np.full(rows.size, bound)
        for i in range(last - first + 1 if task.torque.gravity_rows else 0):
            prog.AddConstraint(
                self._gravity_rows(rows, first + i),
                -ones,
                ones,
                X[i],
                description=f"gravity_{first + i}",
            )
        if not (coupled and task.torque.request):
            return
        start = 0 if task.torque.from_rest else 1
        # Command k reads knots k - 1, k and k + 1, so last + 1's reads the window's
        # last knot too.
        for k in range(max(start, first - 1), min(last + 1, task.N - 1) + 1):
            knots = [j for j in (k - 1, k, k + 1) if j >= 0]
            free = [j for j in knots if first <= j <= last]
            prog.AddConstraint(
                self._request_rows(rows, k, free),
                -ones,
                ones,
                np.concatenate([X[j - first] for j in free]),
                description=f"request_{k}",
            )

    def _gravity_rows(self, rows, knot: int):
        memo = {}

        def gravity(x):
            autodiff = x.dtype == object
            q = ExtractValue(x).reshape(-1) if autodiff else np.asarray(x, dtype=float)
            key = q.tobytes()
            if memo.get("key") != key:
                memo["key"], memo["value"] = key, rows.gravity(q)
            value, gradient = memo["value"]
            if not autodiff:
                return value
            return InitializeAutoDiff(value, gradient @ ExtractGradient(x))

        return gravity

    def _request_rows(self, rows, k: int, free: list[int]):
        """The request of command k over the free knots among k - 1, k, k + 1 (the
        others held at the trajectory; k = 0: from rest)."""
        theta, n = self._theta, self.task.problem.arm.n
        memo = {}
        slots = [j - (k - 1) for j in free]  # 0, 1, 2: theta_k-1, theta_k, theta_k+1
        columns = np.concatenate([np.arange(s * n, (s + 1) * n) for s in slots])

        def request(x):
            autodiff = x.dtype == object
            values = ExtractValue(x).reshape(-1) if autodiff else np.asarray(x, dtype=float)
            key = values.tobytes()
            if memo.get("key") != key:
                knots = {j: theta[j] for j in (k - 1, k, k + 1) if j >= 0}
                for i, j in enumerate(free):
                    knots[j] = values[i * n : (i + 1) * n]
                memo["key"] = key
                memo["value"] = rows.request(knots.get(k - 1), knots[k], knots[k + 1])
            value, gradient = memo["value"]
            if not autodiff:
                return value
            return InitializeAutoDiff(value, gradient[:, columns] @ ExtractGradient(x))

        return request

    def solve(
        self,
        solver: str = "ipopt",
        time_limit: float | None = None,
        on_iterate: Callable[[np.ndarray], None] | None = None,
        options: Mapping[str, float | int | str] | None = None,
    ):
        """Solve from the current trajectory's window; returns (theta_window, result).
        ``options``: the solver's table instead of the horizon's (e.g.
        :data:`~drake_constrained.solvers.CHEAP_SLICE_SNOPT_OPTIONS`)."""
        guess = np.clip(self._theta[self.first : self.last + 1], self.lower, self.upper)
        if solver == "ipopt":
            engine, table, limit_key = IpoptSolver(), HORIZON_IPOPT_OPTIONS, "max_wall_time"
        elif solver == "snopt":
            engine, table, limit_key = SnoptSolver(), HORIZON_SNOPT_OPTIONS, "Time limit"
        else:
            raise ValidationError("solver", solver, f"one of {list(HORIZON_SOLVERS)}")
        if options is not None:
            table = options
        limit = {} if time_limit is None else {limit_key: max(1.0, time_limit)}
        options = solver_options(engine.solver_id(), table, **limit)
        if on_iterate is not None:
            self.program.AddVisualizationCallback(
                lambda x: on_iterate(np.asarray(x).reshape(self.X.shape)), self.X.reshape(-1)
            )
        # X is column-major in the program's variable order: go through Drake's
        # variable look-up rather than reshaping the raw vectors.
        initial = np.zeros(self.program.num_vars())
        initial[self.program.FindDecisionVariableIndices(self.X.reshape(-1))] = guess.reshape(-1)
        result = engine.Solve(self.program, initial, options)
        return result.GetSolution(self.X), result


def receding_first_step(
    step_problem, p_d: np.ndarray, theta: np.ndarray, guess: np.ndarray, solver: str
) -> tuple[np.ndarray | None, int, bool]:
    """The receding horizon's program (:mod:`~drake_constrained.laws.mpc`): the task
    of ``step_problem`` along ``p_d`` (H + 1, 3) [m]
    (:meth:`HorizonTask.from_step_problem`) over knots 1 .. H, knot 0 = ``theta``
    [rad] fixed, solved by ``solver`` from ``guess`` (H + 1, n) [rad]. Returns
    (theta_1 [rad] when the solution is finite and its first step feasible, else
    None; the solver's code; whether the program could be built: False for an
    empty box, theta outside its limits)."""
    task = HorizonTask.from_step_problem(step_problem, p_d)
    try:
        x, result = WindowProgram(task, guess, 1, task.N).solve(solver)
    except ValidationError:  # an empty box: theta outside its limits
        return None, 0, False
    if (
        np.all(np.isfinite(x))
        and check_feasibility(restrict(task, 0, 1), np.vstack([theta, x[0]])).ok
    ):
        return x[0], solver_code(result), True
    return None, solver_code(result), True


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


def window_objective(task: HorizonTask, theta: np.ndarray, first: int, last: int) -> float:
    """J's terms of knots ``first .. last`` of ``theta`` (N + 1, n): what a window's
    solve changes, with its two junctions."""
    piece = theta[first : last + 1]
    wk, wr = index_values(task, piece)
    a_k, a_r = task.weights
    return float(task.knot_weights()[first : last + 1] @ (a_k * wk + a_r * wr))
