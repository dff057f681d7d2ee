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
                    gain = (window_objective(task, candidate, first, last)
                            - window_objective(task, theta, first, last))
                    if gain >= 0 and check_feasibility(restrict(task, lo, hi),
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
