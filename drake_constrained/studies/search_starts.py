"""The global search's starts: one per configuration family and arrival plan, and their J.

:func:`evaluate_start` builds the reconfiguring start of a family by a plan
(:func:`~drake_constrained.horizon.starts.reconfiguring_start`) and evaluates
it (or only screens it up to its arrival); :func:`start_job` is the same as a
picklable job for a process pool or Dask, the task built once per worker.
The search that uses them: :mod:`.search`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon import families as fam
from drake_constrained.horizon import starts
from drake_constrained.horizon.task import HorizonTask, check_feasibility, objective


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
    #: The screened start's last knot's distance to its family's ridge [rad]
    #: (horizon.starts.arrival_distance); beyond 0.15 rad it did not arrive and its
    #: estimate credits a ridge it never reached.
    arrival_distance: float | None = None
    arrived: bool | None = None
    note: str | None = None  # what the screening saw (a stall short of the ridge)

    def key(self) -> str:
        return f"{self.family}|{self.plan}"

    def as_dict(self, sqp_objective: float | None = None) -> dict:
        out = {
            "family": self.family,
            "plan": self.plan,
            "objective": self.objective,
            "estimate": self.estimate,
            "arrival_distance": self.arrival_distance,
            "arrived": self.arrived,
            "wall_time_s": self.wall_time_s,
            "error": self.error,
            "note": self.note,
        }
        if sqp_objective and self.objective is not None:
            out["gain_over_sqp"] = self.objective / sqp_objective - 1.0
        return out


# --- the starts, in a worker or here -------------------------------------------------------

_TASKS: dict[str, HorizonTask] = {}


def _task_for(settings: dict | tuple, steps: int) -> HorizonTask:
    """The task of a scenario (a worker builds it once per scenario and horizon);
    ``settings`` the scenario as a dict, or (that dict, the torque rows' kind)."""
    from drake_constrained.laws.problem import ControlProblem
    from drake_constrained.scenario_data import from_dict
    from drake_constrained.studies.execution import worker_arm

    key = json.dumps([settings, steps], sort_keys=True)
    if key not in _TASKS:
        settings, torque = settings if isinstance(settings, (tuple, list)) else (settings, "off")
        scenario = from_dict(settings)
        arm = worker_arm(scenario.robot)
        _TASKS.clear()
        _TASKS[key] = HorizonTask.from_scenario(
            scenario, ControlProblem.create(arm, scenario.constraint, scenario.q0), steps, torque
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
    plan: starts.Plan,
    screen: bool = False,
) -> StartOutcome:
    """The start of ``family`` by ``plan`` and its J; ``screen``: only up to its
    arrival, with :func:`~drake_constrained.horizon.starts.screening_estimate`'s
    figure (``objective`` None) and whether it arrived within 0.15 rad of the ridge
    (``note`` says how far it stalled, and when, if not)."""
    started = time.perf_counter()
    try:
        theta = starts.reconfiguring_start(task, reference, family, plan, until_arrival=screen)
    except ValidationError as error:
        return StartOutcome(
            family.label, plan.label, None, time.perf_counter() - started, str(error)
        )
    if screen:
        estimate, distance, arrived = starts.screening_estimate(task, theta, family)
        stalled = (len(theta) - 1) * task.period
        return StartOutcome(
            family.label,
            plan.label,
            None,
            time.perf_counter() - started,
            estimate=estimate,
            arrival_distance=distance,
            arrived=arrived,
            note=None
            if arrived
            else f"not arrived: {distance:.3g} rad from the ridge at {stalled:g} s",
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


def choose_full(pairs: list, screened: list[StartOutcome], full_starts: int) -> list:
    """The best plan of each of the ``full_starts`` families with the best screening
    estimates (an estimate ranks families well, plans less so). A start that did not
    arrive is ranked by its optimistic figure all the same: the whole start's own J
    is what counts, and a stall short of a ridge the greedy climb then reaches (case
    I's kinematic ``family-1``, 0.3 rad short at 6.6 s) is the global optimum's
    family."""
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


def run_starts(task, sqp_theta, settings, map_fn, store, started, progress):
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
                        "note": outcome.note,
                        "wall_time_s": time.perf_counter() - started,
                    }
                )
        return [store[key(f, p, screen)] for f, p in pairs]

    return run
