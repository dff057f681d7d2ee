"""The global search of ``optimal``: families, their starts, polish, and the bound.

:func:`solve` is what ``drake-constrained optimal`` (and the sweep's ``optimal``
runs) call. ``search="local"`` is the solve from one named start
(:func:`~drake_constrained.studies.optimal.solve_scenario`); ``search="global"``
(the default):

1. the per-step SQP run (the reference, and the ``sqp`` family's start);
2. the configuration families (:func:`~drake_constrained.horizon.families.
   find_families`), the SQP's own always kept;
3. for every other family and every arrival plan
   (:func:`~drake_constrained.horizon.starts.plans`) a feasible reconfiguring
   start (:func:`~drake_constrained.horizon.starts.reconfiguring_start`),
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

The starts and their evaluation: :mod:`.search_starts`; the polish:
:mod:`.search_polish`. No file I/O here: ``store``, ``checkpoint`` and ``progress``
are callables.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon import families as fam
from drake_constrained.horizon import starts
from drake_constrained.horizon.optimiser import HorizonSolution
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective
from drake_constrained.solvers import HORIZON_SOLVERS
from drake_constrained.studies import bound as bounds
from drake_constrained.studies import branch_bound
from drake_constrained.studies.optimal import optimal_summary
from drake_constrained.studies.search_polish import (
    DEFAULT_POLISH_TIME_S,
    DEFAULT_WINDOW,
    polish_ranked,
)
from drake_constrained.studies.search_starts import StartOutcome, choose_full, run_starts

SEARCHES = ("global", "local")

#: The branch and bound of the final bound: its time budget [s] and the gap it stops at.
DEFAULT_BRANCH_TIME_S = 600.0
DEFAULT_TARGET_GAP = 0.01
CHEAP_BRANCH_TIME_S = 10.0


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

    ``settings`` (the scenario as a dict, or (that dict, the torque rows' kind))
    lets ``map_fn`` (e.g. an executor's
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
    # Behind the servo the plain approach heads at the speed bound and can find no
    # step within the request rows soon after: each plan is tried braking too.
    braking = task.torque is not None and task.torque.request
    plans = starts.plans(task.N * task.period, cheap=cheap, braking=braking)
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
    run = run_starts(task, sqp_theta, settings, map_fn, store, started, progress)
    pairs = [(f, p) for f in found[1:] for p in plans]
    screened = run(pairs, screen=True) if pairs else []
    chosen = choose_full(pairs, screened, full_starts)
    if not sqp_feasible:
        chosen.append((found[0], starts.Plan(0.0, None)))
    full = run(chosen, screen=False) if chosen else []
    estimates = {(o.family, o.plan): o for o in screened}
    for outcome in full:
        screening = estimates.get((outcome.family, outcome.plan))
        if screening is not None:
            outcome.estimate = screening.estimate
            outcome.arrival_distance = screening.arrival_distance
            outcome.arrived, outcome.note = screening.arrived, screening.note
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
    best, best_label, polished = polish_ranked(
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
    torque: str = "off",
):
    """``optimal``'s solve of ``scenario`` by ``search`` (see the module), replayed;
    returns :class:`~drake_constrained.studies.optimal.OptimalRun` whose summary
    has the bound's keys and, for the global search, ``families``. ``torque``
    (``gravity``, ``servo``): every program of the search, its families, starts,
    polish and bound, with the torque rows (:mod:`~drake_constrained.horizon.
    torque`); the replay then may run behind the dynamic loop."""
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
            torque=torque,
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
        run.result.summary = run.result.summary.updated(
            {
                **bound_summary(found, run.solution.objective, run.task),
                "search": "local",
                "search_timings_s": timings,
            }
        )
        run.bound = found
        return run
    if solver not in HORIZON_SOLVERS:
        raise ValidationError("solver", solver, f"one of {list(HORIZON_SOLVERS)}")
    scenario, arm, sqp, task = optimal.prepare_task(scenario, horizon, arm, torque)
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
        settings=to_dict(scenario) if torque == "off" else (to_dict(scenario), torque),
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
    replay.summary = replay.summary.updated(
        {
            **optimal_summary(task, solution, sqp, outcome.start),
            **bound_summary(outcome.bound, solution.objective, task),
            "search": "global",
            "families": outcome.families,
            "search_wall_time_s": outcome.wall_time_s,
            "search_timings_s": outcome.timings,
            "optimal_wall_time_s": outcome.wall_time_s,
        }
    )
    run = optimal.OptimalRun(result=replay, solution=solution, sqp=sqp, task=task)
    run.bound = outcome.bound  # the UpperBound itself (per-knot maxima and maximisers)
    return run
