"""The global search's polish: overlapping windows of the horizon program over a
feasible trajectory, only where it lies below the bound's slice maxima.

The search that uses it: :mod:`.search`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from drake_constrained.horizon.optimiser import HorizonSolution, optimise
from drake_constrained.horizon.program import WindowProgram, window_bounds, window_objective
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective, restrict
from drake_constrained.solvers import solver_code
from drake_constrained.studies import bound as bounds

#: Defaults of the polish (the global search's).
DEFAULT_WINDOW = 300
DEFAULT_POLISH_TIME_S = 300.0


def polish(
    task: HorizonTask,
    theta: np.ndarray,
    *,
    window: int = DEFAULT_WINDOW,
    only: np.ndarray | None = None,
    time_limit: float | None = None,
    tolerance: float = 1e-9,
    max_sweeps: int = 20,
    solver: str = "ipopt",
    checkpoint: Callable[[np.ndarray, dict], None] | None = None,
    progress: Callable[[dict], None] | None = None,
) -> HorizonSolution:
    """Overlapping windows (a quarter overlap) of the horizon program over a feasible
    ``theta``, each accepted only if it gains and keeps its junctions feasible,
    swept until two sweeps in a row gain < ``tolerance`` relative, ``max_sweeps``
    or ``time_limit`` [s]. ``only`` (N + 1,) bool: the knots worth polishing (the
    windows touching none are skipped)."""
    started = time.perf_counter()
    N = task.N
    theta = np.array(theta, dtype=float)
    if not check_feasibility(task, theta).ok:
        # E.g. an SQP run a solver tolerance outside the tube: every window is taken
        # until the whole is feasible (optimise's scheme for infeasible starts).
        return optimise(
            task,
            theta,
            window=window,
            solver=solver,
            time_limit=time_limit,
            tolerance=tolerance,
            checkpoint=checkpoint,
            progress=progress,
        )
    window = max(1, min(int(window), N))
    windows = window_bounds(N, window, window // 4)
    if only is not None:
        windows = [(a, b) for a, b in windows if np.any(only[a : b + 1])]
    current = start_objective = objective(task, theta)
    codes, history = [], []
    evaluations = solved = sweeps = quiet_sweeps = 0
    status = "converged" if not windows else "sweep_limit"
    for sweep in range(1, max_sweeps + 1) if windows else ():
        sweeps = sweep
        before = current
        out_of_time = False
        for first, last in windows:
            left = None if time_limit is None else time_limit - (time.perf_counter() - started)
            if left is not None and left <= 0:
                out_of_time = True
                break
            program = WindowProgram(task, theta, first, last)
            x, result = program.solve(solver, time_limit=left)
            evaluations += program.evaluations
            solved += 1
            codes.append(solver_code(result))
            if np.all(np.isfinite(x)):
                candidate = theta.copy()
                candidate[first : last + 1] = x
                # The junctions: a step on either side, and with the servo's
                # request rows the commands one knot further out (optimise's reach).
                reach = 2 if task.torque is not None and task.torque.request else 1
                lo, hi = max(0, first - reach), min(N, last + reach)
                gain = window_objective(task, candidate, first, last) - window_objective(
                    task, theta, first, last
                )
                if (
                    gain > 0
                    and check_feasibility(restrict(task, lo, hi), candidate[lo : hi + 1]).ok
                ):
                    theta, current = candidate, current + gain
                    if checkpoint is not None:
                        checkpoint(
                            theta,
                            {
                                "objective": current,
                                "label": f"polish sweep {sweep}, knots {first}-{last}",
                            },
                        )
            info = {
                "sweep": sweep,
                "window": [first, last],
                "windows": len(windows),
                "objective": current,
                "feasible": True,
                "wall_time_s": time.perf_counter() - started,
            }
            history.append(info)
            if progress is not None:
                progress(info)
        if out_of_time:
            status = "time_limit"
            break
        quiet_sweeps = quiet_sweeps + 1 if current - before <= tolerance * abs(current) else 0
        if quiet_sweeps >= 2:
            status = "converged"
            break
    return HorizonSolution(
        theta,
        objective(task, theta),
        start_objective,
        check_feasibility(task, theta),
        status,
        sweeps,
        solved,
        evaluations,
        time.perf_counter() - started,
        solver,
        codes,
        history,
    )


def below_bound(
    task: HorizonTask,
    theta: np.ndarray,
    per_knot: np.ndarray,
    relative: float = 1e-6,
    margin: int | None = None,
) -> np.ndarray:
    """(N + 1,) bool: knots where g(theta_n) is below the slice maximum by more than
    ``relative``, widened by ``margin`` knots (default 1 s) either side."""
    g = bounds.slice_values(task, theta)
    low = g < per_knot - relative * np.abs(per_knot)
    low[0] = False
    margin = int(round(1.0 / task.period)) if margin is None else margin
    if margin and low.any():
        idx = np.flatnonzero(low)
        widened = np.zeros_like(low)
        for i in idx:
            widened[max(1, i - margin) : i + margin + 1] = True
        low = widened
    return low


def polish_ranked(
    task, ranked, first_bound, *, polish_best, window, time_limit, checkpoint, progress
):
    """The best ``polish_best`` starts polished where they lie below the bound's slice
    maxima; (best solution, its label, J by start key)."""
    tick = time.perf_counter()
    best: HorizonSolution | None = None
    best_label = ""
    polished = {}
    for outcome in ranked[: max(1, polish_best)]:
        only = below_bound(task, outcome.theta, first_bound.per_knot)
        left = None if time_limit is None else max(1.0, time_limit - (time.perf_counter() - tick))
        solution = polish(
            task,
            outcome.theta,
            window=window,
            only=only,
            time_limit=left,
            checkpoint=checkpoint,
            progress=progress,
        )
        if not (solution.feasibility.ok and solution.objective >= outcome.objective):
            # The polish never loses a feasible start (it only accepts gains; this
            # guards a time limit hit before its first feasible window).
            solution = HorizonSolution(
                outcome.theta,
                outcome.objective,
                outcome.objective,
                check_feasibility(task, outcome.theta),
                "start",
                0,
                0,
                0,
                solution.wall_time_s,
                solution.solver,
                solution.solver_codes,
            )
        polished[outcome.key()] = solution.objective
        if best is None or solution.objective > best.objective:
            best, best_label = solution, f"{outcome.family}: {outcome.plan}"
    return best, best_label, polished
