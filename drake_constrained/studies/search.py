"""The global search of ``optimal``: families, their starts, polish, and the bound.

:func:`solve` is what ``drake-constrained optimal`` (and the sweep's ``optimal``
runs) call. ``search="local"`` is the solve from one named start
(:func:`~drake_constrained.studies.optimal.solve_scenario`); ``search="global"``
(the default):

1. the per-step SQP run (the reference, and the ``sqp`` family's start);
2. the configuration families (:func:`~drake_constrained.horizon.families.
   find_families`), the SQP's own always kept;
3. for every other family and every arrival plan
   (:func:`~drake_constrained.horizon.families.plans`) a feasible reconfiguring
   start (:func:`~drake_constrained.horizon.families.reconfiguring_start`),
   evaluated through ``map`` (the caller's process pool or Dask executor) and kept
   by ``store`` (a resumable search skips the starts already done);
4. the best ``polish`` starts polished by overlapping windows of the horizon
   program, only over the knots where the start lies below the bound's slice
   maximum (elsewhere it already sits on it), until two sweeps in a row gain
   < ``tolerance`` (relative) or ``time_limit`` [s] of polish;
5. the upper bound (:func:`~drake_constrained.studies.bound.upper_bound`) with
   the SQP run and the best trajectory as guides, in every output, local or
   global: ``upper_bound``, ``gap_to_bound`` = 1 - J / J_bound and the evidence
   under ``bound``.

No file I/O here: ``store``, ``checkpoint`` and ``progress`` are callables.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon import families as fam
from drake_constrained.horizon.optimiser import HorizonSolution, optimise
from drake_constrained.horizon.program import WindowProgram, window_bounds
from drake_constrained.horizon.program import window_objective as _window_objective
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective
from drake_constrained.horizon.task import restrict as _piece
from drake_constrained.solvers import HORIZON_SOLVERS, solver_code
from drake_constrained.studies import bound as bounds
from drake_constrained.studies import branch_bound
from drake_constrained.studies.optimal import optimal_summary

SEARCHES = ("global", "local")

#: Defaults of the global search's pieces (``cheap``: issue 22's controller start).
DEFAULT_WINDOW = 300
DEFAULT_POLISH_TIME_S = 300.0
#: The branch and bound of the final bound: its time budget [s] and the gap it stops at.
DEFAULT_BRANCH_TIME_S = 600.0
DEFAULT_TARGET_GAP = 0.01
CHEAP_BRANCH_TIME_S = 10.0


@dataclass
class StartOutcome:
    """One start of the global search: its family, its plan and its J (None when
    it could not be built feasibly: ``error``)."""

    family: str
    plan: str
    objective: float | None
    wall_time_s: float
    error: str | None = None
    theta: np.ndarray | None = None
    estimate: float | None = None  # of the screening (arrival, then the ridge)

    def key(self) -> str:
        return f"{self.family}|{self.plan}"

    def as_dict(self, sqp_objective: float | None = None) -> dict:
        out = {
            "family": self.family,
            "plan": self.plan,
            "objective": self.objective,
            "estimate": self.estimate,
            "wall_time_s": self.wall_time_s,
            "error": self.error,
        }
        if sqp_objective and self.objective is not None:
            out["gain_over_sqp"] = self.objective / sqp_objective - 1.0
        return out


# --- the starts, in a worker or here -------------------------------------------------------

_TASKS: dict[str, HorizonTask] = {}


def _task_for(settings: dict, steps: int) -> HorizonTask:
    """The task of a scenario (a worker builds it once per scenario and horizon)."""
    from drake_constrained.laws.problem import ControlProblem
    from drake_constrained.scenario_data import from_dict
    from drake_constrained.studies.sweep import _worker_arm

    key = json.dumps([settings, steps], sort_keys=True)
    if key not in _TASKS:
        scenario = from_dict(settings)
        arm = _worker_arm(scenario.robot)
        _TASKS.clear()
        _TASKS[key] = HorizonTask.from_scenario(
            scenario, ControlProblem.create(arm, scenario.constraint, scenario.q0), steps
        )
    return _TASKS[key]


def start_job(job: tuple) -> StartOutcome:
    """One reconfiguring start (a picklable job for a process pool or Dask):
    ``(settings, steps, reference, family, plan, screen)``; a start that cannot be
    built is an outcome with ``error``, not an exception."""
    settings, steps, reference, family, plan, screen = job
    return evaluate_start(_task_for(settings, steps), reference, family, plan, screen)


def evaluate_start(
    task: HorizonTask,
    reference: np.ndarray,
    family: fam.Family,
    plan: fam.Plan,
    screen: bool = False,
) -> StartOutcome:
    """The start of ``family`` by ``plan`` and its J; ``screen``: only up to its
    arrival, with :func:`~drake_constrained.horizon.families.estimate_start`'s
    figure (``objective`` None)."""
    started = time.perf_counter()
    try:
        theta = fam.reconfiguring_start(task, reference, family, plan, until_arrival=screen)
    except ValidationError as error:
        return StartOutcome(
            family.label, plan.label, None, time.perf_counter() - started, str(error)
        )
    if screen:
        return StartOutcome(
            family.label,
            plan.label,
            None,
            time.perf_counter() - started,
            estimate=fam.estimate_start(task, theta, family),
        )
    if not check_feasibility(task, theta).ok:
        return StartOutcome(
            family.label,
            plan.label,
            None,
            time.perf_counter() - started,
            "infeasible on the full grid",
        )
    return StartOutcome(
        family.label, plan.label, objective(task, theta), time.perf_counter() - started, theta=theta
    )


# --- the polish --------------------------------------------------------------------------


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
                lo, hi = first - 1, min(N, last + 1)
                gain = _window_objective(task, candidate, first, last) - _window_objective(
                    task, theta, first, last
                )
                if gain > 0 and check_feasibility(_piece(task, lo, hi), candidate[lo : hi + 1]).ok:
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


# --- the whole thing ---------------------------------------------------------------------


@dataclass
class SearchOutcome:
    """What :func:`global_search` found."""

    solution: HorizonSolution
    start: str
    families: list[dict]
    starts: list[StartOutcome]
    bound: bounds.UpperBound
    wall_time_s: float
    timings: dict


def _choose_full(pairs: list, screened: list[StartOutcome], full_starts: int) -> list:
    """The best plan of each of the ``full_starts`` families with the best screening
    estimates (an estimate ranks families well, plans less so)."""
    order = sorted(
        (i for i, o in enumerate(screened) if o.estimate is not None),
        key=lambda i: -screened[i].estimate,
    )
    chosen, seen = [], set()
    for i in order:
        if pairs[i][0].label not in seen and len(chosen) < max(1, full_starts):
            seen.add(pairs[i][0].label)
            chosen.append(pairs[i])
    return chosen


def _run_starts(task, sqp_theta, settings, map_fn, store, started, progress):
    """run(pairs, screen): the outcomes of (family, plan) pairs, from ``store`` or
    computed (on ``map_fn`` when the scenario's ``settings`` let a worker build it)."""

    def key(f, p, screen):
        return f"{f.label}|{p.label}|{'screen' if screen else 'full'}"

    def run(pairs, screen):
        todo = [(key(f, p, screen), f, p) for f, p in pairs if key(f, p, screen) not in store]
        if todo and map_fn is not None and settings is not None:
            results = map_fn(
                start_job, [(settings, task.N, sqp_theta, f, p, screen) for _, f, p in todo]
            )
        else:
            results = (evaluate_start(task, sqp_theta, f, p, screen) for _, f, p in todo)
        for (k, _, _), outcome in zip(todo, results, strict=True):
            store[k] = outcome
            if progress is not None:
                progress(
                    {
                        "start": outcome.family,
                        "plan": outcome.plan,
                        "screen": screen,
                        "objective": outcome.objective,
                        "estimate": outcome.estimate,
                        "wall_time_s": time.perf_counter() - started,
                    }
                )
        return [store[key(f, p, screen)] for f, p in pairs]

    return run


def _polish_best(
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


def _family_table(found, outcomes, polished, sqp_objective) -> list[dict]:
    table = []
    for family in found:
        mine = [o for o in outcomes if o.family == family.label]
        values = [polished.get(o.key(), o.objective) for o in mine if o.objective is not None]
        J = max(values) if values else None
        table.append(
            {
                **family.as_dict(),
                "objective": J,
                "gain_over_sqp": None if J is None else J / sqp_objective - 1.0,
                "starts": [o.as_dict(sqp_objective) for o in mine],
            }
        )
    return table


def certified_bound(
    task: HorizonTask,
    guides: list[np.ndarray],
    J: float,
    *,
    samples: int,
    restarts: int,
    seed: int,
    branch_time_limit: float | None = DEFAULT_BRANCH_TIME_S,
    target_gap: float = DEFAULT_TARGET_GAP,
    first: bounds.UpperBound | None = None,
    progress: Callable[[dict], None] | None = None,
) -> tuple[bounds.UpperBound, dict]:
    """The per-knot bound of ``guides`` (or ``first``, when it is that already) and
    its branch and bound down to ``target_gap`` above ``J`` or ``branch_time_limit``
    [s] (0: none); (bound, timings)."""
    timings = {}
    tick = time.perf_counter()
    found = (
        first
        if first is not None
        else bounds.upper_bound(
            task, guides, samples=samples, restarts=restarts, seed=seed, progress=progress
        )
    )
    timings["bound_s"] = time.perf_counter() - tick
    if branch_time_limit is None or branch_time_limit > 0:
        tick = time.perf_counter()
        branched = branch_bound.branch_and_bound(
            task,
            found,
            J,
            floors=guides,
            target_gap=target_gap,
            time_limit=branch_time_limit,
            seed=seed,
            progress=progress,
        )
        found = branch_bound.with_branches(found, branched)
        timings["branch_s"] = time.perf_counter() - tick
    return found, timings


def global_search(
    task: HorizonTask,
    sqp_theta: np.ndarray,
    *,
    settings: dict | None = None,
    cheap: bool = False,
    seed: int = 0,
    window: int = DEFAULT_WINDOW,
    time_limit: float | None = DEFAULT_POLISH_TIME_S,
    polish_best: int = 1,
    full_starts: int = 3,
    bound_samples: int = 12,
    bound_restarts: int = 12,
    branch_time_limit: float | None = DEFAULT_BRANCH_TIME_S,
    map_fn: Callable[[Callable, Iterable], Iterable] | None = None,
    store: dict | None = None,
    extra_starts: Iterable[StartOutcome] = (),
    checkpoint: Callable[[np.ndarray, dict], None] | None = None,
    progress: Callable[[dict], None] | None = None,
) -> SearchOutcome:
    """The best trajectory over the families of ``task`` (see the module).

    ``settings`` (the scenario as a dict) lets ``map_fn`` (e.g. an executor's
    ``map``) run the starts in other processes; without it they run here.
    ``store`` (a mapping, e.g. a folder of files) keeps each start's outcome by
    :meth:`StartOutcome.key`: those already in it are not recomputed;
    ``extra_starts`` (e.g. a checkpoint's trajectory) compete with the others.
    ``branch_time_limit`` [s] bounds the branch and bound of the final bound (0: the
    per-knot bound only).
    """
    started = time.perf_counter()
    timings = {}
    sqp_theta = np.asarray(sqp_theta, dtype=float)
    sqp_objective = objective(task, sqp_theta)
    found = fam.find_families(task, sqp_theta, cheap=cheap, seed=seed, progress=progress)
    timings["families_s"] = time.perf_counter() - started
    plans = fam.plans(task.N * task.period, cheap=cheap)
    sqp_feasible = check_feasibility(task, sqp_theta).ok
    # An SQP run a solver tolerance outside the tube (SNOPT's 1e-6) is no candidate:
    # its family then gets a start of its own (the greedy climb along its ridge).
    outcomes: list[StartOutcome] = [
        StartOutcome(
            "sqp",
            "the SQP run",
            sqp_objective if sqp_feasible else None,
            0.0,
            None if sqp_feasible else "outside the acceptance tolerances",
            theta=sqp_theta,
        ),
        *extra_starts,
    ]
    store = {} if store is None else store
    tick = time.perf_counter()
    run = _run_starts(task, sqp_theta, settings, map_fn, store, started, progress)
    pairs = [(f, p) for f in found[1:] for p in plans]
    screened = run(pairs, screen=True) if pairs else []
    chosen = _choose_full(pairs, screened, full_starts)
    if not sqp_feasible:
        chosen.append((found[0], fam.Plan(0.0, None)))
    full = run(chosen, screen=False) if chosen else []
    estimates = {(o.family, o.plan): o.estimate for o in screened}
    for outcome in full:
        outcome.estimate = estimates.get((outcome.family, outcome.plan), outcome.estimate)
    outcomes += full
    outcomes += [
        o for o in screened if (o.family, o.plan) not in {(f.family, f.plan) for f in full}
    ]
    timings["starts_s"] = time.perf_counter() - tick
    ranked = sorted((o for o in outcomes if o.objective is not None), key=lambda o: -o.objective)
    if not ranked:
        raise ValidationError(
            "controller.delta",
            task.delta,
            "a tube in which some start of the global search is feasible (none was)",
        )
    # A bound from the SQP run and the best start tells where polish can still pay.
    tick = time.perf_counter()
    guides = [sqp_theta] + ([ranked[0].theta] if ranked[0].family != "sqp" else [])
    first_bound = bounds.upper_bound(
        task, guides, samples=bound_samples, restarts=bound_restarts, seed=seed, progress=progress
    )
    timings["bound_s"] = time.perf_counter() - tick
    tick = time.perf_counter()
    best, best_label, polished = _polish_best(
        task,
        ranked,
        first_bound,
        polish_best=polish_best,
        window=window,
        time_limit=time_limit,
        checkpoint=checkpoint,
        progress=progress,
    )
    timings["polish_s"] = time.perf_counter() - tick
    again = np.any(
        bounds.slice_values(task, best.theta)
        > first_bound.per_knot + 1e-9 * np.abs(first_bound.per_knot)
    )
    # The polish found a configuration above a slice maximum (it was not global there):
    # then the slices are tracked again from the polished trajectory too.
    if cheap and branch_time_limit is not None:
        branch_time_limit = min(branch_time_limit, CHEAP_BRANCH_TIME_S)
    final_bound, more = certified_bound(
        task,
        guides + [best.theta],
        best.objective,
        samples=bound_samples,
        restarts=bound_restarts,
        seed=seed + 1,
        branch_time_limit=branch_time_limit,
        first=None if again else first_bound,
        progress=progress,
    )
    if again:
        final_bound.raised = True
        timings["bound_s"] += more.pop("bound_s")
    more.pop("bound_s", None)
    timings.update(more)
    return SearchOutcome(
        solution=best,
        start=f"global ({best_label})",
        families=_family_table(found, outcomes, polished, sqp_objective),
        starts=outcomes,
        bound=final_bound,
        wall_time_s=time.perf_counter() - started,
        timings=timings,
    )


def bound_summary(bound: bounds.UpperBound, J: float, task: HorizonTask) -> dict:
    """``upper_bound``, ``gap_to_bound``, the evidence (``bound``) and the weights
    (a_k, a_r) J and the bound are in."""
    return {
        "upper_bound": bound.objective,
        "gap_to_bound": bound.gap(J),
        "bound": bound.summary(),
        "weights": [float(w) for w in task.weights],
    }


def solve(
    scenario,
    *,
    search: str = "global",
    start: str | None = None,
    horizon: float | None = None,
    window: int | None = None,
    solver: str = "ipopt",
    time_limit: float | None = None,
    seed: int = 0,
    target_time: float = 1.0,
    cheap: bool = False,
    resume: np.ndarray | None = None,
    map_fn=None,
    store: dict | None = None,
    bound_samples: int = 12,
    bound_restarts: int = 12,
    branch_time_limit: float | None = DEFAULT_BRANCH_TIME_S,
    checkpoint: Callable[[np.ndarray, dict], None] | None = None,
    progress: Callable[[dict], None] | None = None,
    arm=None,
):
    """``optimal``'s solve of ``scenario`` by ``search`` (see the module), replayed;
    returns :class:`~drake_constrained.studies.optimal.OptimalRun` whose summary
    has the bound's keys and, for the global search, ``families``."""
    from drake_constrained.scenario_data import to_dict
    from drake_constrained.simulation import simulate
    from drake_constrained.studies import optimal
    from drake_constrained.systems.replay import TrajectoryReplay

    if search not in SEARCHES:
        raise ValidationError("search", search, f"one of {list(SEARCHES)}")
    if search == "global" and start is not None:
        raise ValidationError(
            "start",
            start,
            "no start with the global search (it tries "
            "its own: --search local --start NAME for one)",
        )
    if search == "local":
        run = optimal.solve_scenario(
            scenario,
            start=start or "sqp",
            horizon=horizon,
            window=window,
            solver=solver,
            time_limit=time_limit,
            seed=seed,
            target_time=target_time,
            resume=resume,
            checkpoint=checkpoint,
            progress=progress,
            arm=arm,
        )
        found, timings = certified_bound(
            run.task,
            [run.sqp.theta, run.solution.theta],
            run.solution.objective,
            samples=bound_samples,
            restarts=bound_restarts,
            seed=seed,
            branch_time_limit=branch_time_limit,
            progress=progress,
        )
        run.result.summary.update(bound_summary(found, run.solution.objective, run.task))
        run.result.summary["search"] = "local"
        run.result.summary["search_timings_s"] = timings
        run.bound = found
        return run
    if solver not in HORIZON_SOLVERS:
        raise ValidationError("solver", solver, f"one of {list(HORIZON_SOLVERS)}")
    scenario, arm, sqp, task = optimal.prepare_task(scenario, horizon, arm)
    extra = []
    if (
        resume is not None
        and np.shape(resume) == (task.N + 1, task.problem.arm.n)
        and check_feasibility(task, resume).ok
    ):
        extra.append(
            StartOutcome(
                "resume",
                "checkpoint",
                objective(task, resume),
                0.0,
                theta=np.asarray(resume, dtype=float),
            )
        )
    outcome = global_search(
        task,
        sqp.theta,
        settings=to_dict(scenario),
        cheap=cheap,
        seed=seed,
        window=window or DEFAULT_WINDOW,
        time_limit=DEFAULT_POLISH_TIME_S if time_limit is None else time_limit,
        bound_samples=bound_samples,
        bound_restarts=bound_restarts,
        branch_time_limit=branch_time_limit,
        map_fn=map_fn,
        store=store,
        extra_starts=extra,
        checkpoint=checkpoint,
        progress=progress,
    )
    solution = outcome.solution
    replay = simulate(
        scenario=scenario,
        arm=arm,
        controller_factory=lambda problem, T: TrajectoryReplay(problem, T, solution.theta),
    )
    replay.summary.update(optimal_summary(task, solution, sqp, outcome.start))
    replay.summary.update(bound_summary(outcome.bound, solution.objective, task))
    replay.summary.update(
        {
            "search": "global",
            "families": outcome.families,
            "search_wall_time_s": outcome.wall_time_s,
            "search_timings_s": outcome.timings,
        }
    )
    replay.summary["optimal_wall_time_s"] = outcome.wall_time_s
    run = optimal.OptimalRun(result=replay, solution=solution, sqp=sqp, task=task)
    run.bound = outcome.bound  # the UpperBound itself (per-knot maxima and maximisers)
    return run
