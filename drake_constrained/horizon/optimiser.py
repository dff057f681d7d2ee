"""The scheme that solves the horizon program: windows swept over the task.

Overlapping windows of ``window`` knots swept from t = 0 to t_f (:func:`optimise`),
each window one :class:`~drake_constrained.horizon.program.WindowProgram` with its
neighbours held fixed (its first knot's predecessor and its last knot's successor
enter the speed rows as constants), until a sweep gains less than ``tolerance``
(relative) or the time limit. ``window >= N`` is the plain full-horizon program.
Every accepted window keeps the whole trajectory feasible, so the best feasible
trajectory so far is always at hand for the checkpoint writer.

No file I/O here: ``checkpoint`` and ``progress`` are callables passed in.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.program import WindowProgram, window_bounds, window_objective
from drake_constrained.horizon.task import (
    Feasibility,
    HorizonTask,
    check_feasibility,
    objective,
    restrict,
)
from drake_constrained.solvers import solver_code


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


def optimise(
    task: HorizonTask,
    start: np.ndarray,
    *,
    window: int | None = None,
    overlap: int | None = None,
    solver: str = "ipopt",
    time_limit: float | None = None,
    max_sweeps: int = 20,
    tolerance: float = 1e-9,
    checkpoint: Callable[[np.ndarray, dict], None] | None = None,
    progress: Callable[[dict], None] | None = None,
    check_every_s: float = 20.0,
) -> HorizonSolution:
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
        raise ValidationError(
            "start", list(theta.shape), f"a trajectory of shape ({N + 1}, {task.problem.arm.n})"
        )
    theta[0] = task.q0
    window = N if window is None else max(1, min(int(window), N))
    overlap = window // 4 if overlap is None else max(0, min(int(overlap), window - 1))
    bounds = window_bounds(N, window, overlap)
    run = _Run(
        task,
        theta,
        started,
        solver=solver,
        time_limit=time_limit,
        checkpoint=checkpoint,
        progress=progress,
        check_every_s=check_every_s,
    )
    status = "sweep_limit"
    for sweep in range(1, max_sweeps + 1):
        run.sweeps = sweep
        sweep_start = run.current
        result = run.sweep(sweep, bounds)
        if result is None:
            status = "time_limit"
            break
        if len(bounds) == 1:
            status = (
                "time_limit"
                if run.codes[-1] == _IPOPT_WALL_TIME and solver == "ipopt"
                else "converged"
                if result.is_success()
                else "solver_stop"
            )
            break
        if (
            sweep_start is not None
            and run.current is not None
            and run.current - sweep_start <= tolerance * abs(run.current)
        ):
            status = "converged"
            break
    return run.solution(status)


class _Run:
    """One :func:`optimise` call: the trajectory, its J, the best feasible one so
    far and the counts, as the windows are solved."""

    def __init__(
        self,
        task: HorizonTask,
        theta: np.ndarray,
        started: float,
        *,
        solver: str,
        time_limit: float | None,
        checkpoint: Callable[[np.ndarray, dict], None] | None,
        progress: Callable[[dict], None] | None,
        check_every_s: float,
    ):
        self.task, self.theta, self.started = task, theta, started
        self.solver, self.time_limit = solver, time_limit
        self.checkpoint, self.progress = checkpoint, progress
        self.check_every_s = check_every_s
        self.feasible = check_feasibility(task, theta).ok
        self.current = objective(task, theta) if self.feasible else None
        self.start_objective = self.current
        self.best = theta.copy() if self.feasible else None
        self.best_objective = self.current if self.feasible else -math.inf
        self.codes: list[int] = []
        self.history: list[dict] = []
        self.evaluations = self.windows_solved = self.sweeps = 0

    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    def remaining(self) -> float | None:
        return None if self.time_limit is None else self.time_limit - self.elapsed()

    def offer(self, candidate: np.ndarray, value: float, label: str) -> None:
        if value > self.best_objective:
            self.best, self.best_objective = candidate.copy(), value
            if self.checkpoint is not None:
                self.checkpoint(
                    self.best,
                    {
                        "objective": value,
                        "start_objective": self.start_objective,
                        "label": label,
                        "wall_time_s": self.elapsed(),
                    },
                )

    def watcher(self, first: int, last: int):
        """The solver's iterates of one long program: progress, and a checkpoint when
        an iterate is feasible on the full grid and better."""
        state = {"next": self.elapsed() + self.check_every_s, "iterates": 0}

        def on_iterate(x: np.ndarray) -> None:
            state["iterates"] += 1
            if self.elapsed() < state["next"]:
                return
            state["next"] = self.elapsed() + self.check_every_s
            candidate = self.theta.copy()
            candidate[first : last + 1] = x
            info = {
                "window": [first, last],
                "iterates": state["iterates"],
                "wall_time_s": self.elapsed(),
            }
            if check_feasibility(self.task, candidate).ok:
                info["objective"] = objective(self.task, candidate)
                self.offer(candidate, info["objective"], f"iterate {state['iterates']}")
            if self.progress is not None:
                self.progress(info)

        return on_iterate

    def sweep(self, sweep: int, bounds: list[tuple[int, int]]):
        """Solve every window of ``bounds`` once; the last window's result, or None
        when the time limit came first."""
        result = None
        for first, last in bounds:
            left = self.remaining()
            if left is not None and left <= 0:
                return None
            long_solve = len(bounds) == 1 and (
                self.checkpoint is not None or self.progress is not None
            )
            result = self.solve_window(first, last, left, long_solve)
            if self.feasible:
                self.offer(self.theta, self.current, f"sweep {sweep}, knots {first}-{last}")
            info = {
                "sweep": sweep,
                "window": [first, last],
                "windows": len(bounds),
                "solver_code": self.codes[-1],
                "success": bool(result.is_success()),
                "feasible": self.feasible,
                "objective": self.current,
                "wall_time_s": self.elapsed(),
            }
            self.history.append(info)
            if self.progress is not None:
                self.progress(info)
        return result

    def solve_window(self, first: int, last: int, left: float | None, long_solve: bool):
        """One window's program from the current trajectory, its solution kept when it
        keeps the trajectory feasible and J does not drop (every solution while the
        start is infeasible); the solver's result."""
        task = self.task
        program = WindowProgram(task, self.theta, first, last)
        x, result = program.solve(
            self.solver,
            time_limit=left,
            on_iterate=self.watcher(first, last) if long_solve else None,
        )
        self.evaluations += program.evaluations
        self.windows_solved += 1
        self.codes.append(solver_code(result))
        if not np.all(np.isfinite(x)):
            return result
        candidate = self.theta.copy()
        candidate[first : last + 1] = x
        if self.feasible:
            # Only the window's knots and its two junctions changed (and, with the
            # servo's request rows, the commands one knot further out).
            reach = 2 if task.torque is not None and task.torque.request else 1
            lo, hi = max(0, first - reach), min(task.N, last + reach)
            gain = window_objective(task, candidate, first, last) - window_objective(
                task, self.theta, first, last
            )
            if gain >= 0 and check_feasibility(restrict(task, lo, hi), candidate[lo : hi + 1]).ok:
                self.theta, self.current = candidate, self.current + gain
        else:
            self.theta = candidate  # an infeasible start: take every solve
            if last == task.N and check_feasibility(task, self.theta).ok:
                self.feasible, self.current = True, objective(task, self.theta)
        return result

    def solution(self, status: str) -> HorizonSolution:
        task, theta = self.task, self.theta
        best = self.best
        if best is None and check_feasibility(task, theta).ok:
            # An infeasible start stopped (time limit) before its first sweep ended:
            # the windows solved so far and the start's rest may still be feasible.
            best = theta
        counts = (
            self.sweeps,
            self.windows_solved,
            self.evaluations,
            self.elapsed(),
            self.solver,
            self.codes,
            self.history,
        )
        if best is None:
            return HorizonSolution(
                theta,
                -math.inf,
                self.start_objective,
                check_feasibility(task, theta),
                "failed",
                *counts,
            )
        return HorizonSolution(
            best,
            objective(task, best),
            self.start_objective,
            check_feasibility(task, best),
            status,
            *counts,
        )


#: Drake's IpoptSolverDetails.status for "Wall time exceeded".
_IPOPT_WALL_TIME = 3
