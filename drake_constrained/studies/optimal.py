"""One horizon-optimal run of a scenario: its task, its start, the solve, the replay.

The horizon program and its scheme are :mod:`drake_constrained.horizon` (below the
Drake systems: the MPC shares them); this module runs the simulations around them:
the per-step SQP run that is the reference and the default start
(:func:`prepare_task`), the other starts (:data:`STARTS`), the replay of the optimum
through the same Diagram (:func:`solve_scenario`) and the keys it adds to the
replay's summary (:func:`optimal_summary`). The bound is
:func:`~drake_constrained.studies.bound.decoupled_bound`, the slice search
:func:`~drake_constrained.studies.bound.best_in_slice`, the reconfigured start
:func:`~drake_constrained.horizon.starts.reconfigured_start`; the global search
over families is :mod:`~drake_constrained.studies.search`.

No file I/O here: ``checkpoint`` and ``progress`` are callables passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.horizon.optimiser import HorizonSolution, optimise
from drake_constrained.horizon.starts import reconfigured_start
from drake_constrained.horizon.task import HorizonTask, objective
from drake_constrained.horizon.torque import TORQUE_KINDS
from drake_constrained.laws.problem import ControlProblem
from drake_constrained.solvers import HORIZON_SOLVERS
from drake_constrained.studies.bound import best_in_slice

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
        return scenario.with_overrides(
            {"controller.kind": "sqp", "controller.kink_branch": -c.kink_branch or 1}
        )
    return scenario.with_overrides({"controller.kind": start})


def ideal_loop() -> dict:
    """The override that runs a reference or a start in the ideal loop."""
    return {"internal_loop.kind": "ideal"}


def check_optimal_scenario(scenario, horizon: float | None = None, torque: str = "off") -> int:
    """The number of knots N of the horizon, or :class:`ValidationError` for what the
    horizon program cannot take (the tube is checked once the SQP has run). With
    ``torque`` (:data:`~drake_constrained.horizon.torque.TORQUE_KINDS`) the loop may
    be ``dynamic`` too: the optimum is replayed behind Drake's servo."""
    if torque not in TORQUE_KINDS:
        raise ValidationError("torque", torque, f"one of {', '.join(TORQUE_KINDS)}")
    loops = ("ideal",) if torque == "off" else ("ideal", "dynamic")
    if scenario.internal_loop.kind not in loops:
        raise ValidationError(
            "internal_loop.kind",
            scenario.internal_loop.kind,
            "ideal (the horizon program is kinematic: theta_dot = theta_dot_d)"
            if torque == "off"
            else "ideal or dynamic (the torque rows model Drake's servo)",
        )
    alpha = scenario.controller.alpha
    if not (math.isfinite(alpha) and 0.0 <= alpha <= 1.0):
        raise ValidationError("controller.alpha", alpha, "a weight in [0, 1]")
    if horizon is None:
        return scenario.steps
    if not (math.isfinite(horizon) and horizon > 0):
        raise ValidationError("horizon", horizon, "a horizon > 0 [s]")
    steps = int(round(horizon / scenario.period))
    if horizon > scenario.duration * (1 + 1e-12) or steps < 1:
        raise ValidationError(
            "horizon",
            horizon,
            f"a horizon of at least one control "
            f"period ({scenario.period:g} s) and at most the task's "
            f"duration ({scenario.duration:g} s)",
        )
    return steps


def prepare_task(scenario, horizon: float | None = None, arm=None, torque: str = "off"):
    """(scenario cut to ``horizon`` [s], its arm, the per-step SQP run over it, the
    :class:`HorizonTask`): what every horizon solve of a scenario starts from.
    ``torque``: the task's torque rows (the SQP reference then runs in the ideal
    loop whatever the scenario's, its knots being the program's kind of point).

    Raises :class:`ValidationError` as :func:`check_optimal_scenario` does, and for a
    tube the arm cannot keep (the per-step SQP needed its fallback)."""
    from drake_constrained.maths.robot import load_arm
    from drake_constrained.simulation import simulate

    steps = check_optimal_scenario(scenario, horizon, torque)
    scenario = scenario.with_overrides({"duration": steps * scenario.period})
    arm = arm if arm is not None else load_arm(scenario.robot)
    reference = {"controller.kind": "sqp", **({} if torque == "off" else ideal_loop())}
    sqp = simulate(scenario=scenario.with_overrides(reference), arm=arm)
    failed = sqp.summary.failed_steps
    if failed:
        raise ValidationError(
            "controller.delta",
            scenario.controller.delta,
            f"a tube the arm can keep at velocity_bound = "
            f"{scenario.controller.velocity_bound:g} rad/s (the per-step SQP needed its "
            f"fallback at {sqp.summary.solver_failures} steps, first at t = "
            f"{failed[0].t:g} s)",
        )
    task = HorizonTask.from_scenario(
        scenario, ControlProblem.create(arm, scenario.constraint, scenario.q0), torque=torque
    )
    return scenario, arm, sqp, task


def solve_scenario(
    scenario,
    *,
    start: str = "sqp",
    horizon: float | None = None,
    window: int | None = None,
    solver: str = "ipopt",
    time_limit: float | None = None,
    seed: int = 0,
    perturbation: float = 0.02,
    target_time: float = 1.0,
    resume: np.ndarray | None = None,
    checkpoint: Callable[[np.ndarray, dict], None] | None = None,
    progress: Callable[[dict], None] | None = None,
    arm=None,
    torque: str = "off",
) -> OptimalRun:
    """The horizon optimum of ``scenario`` (its SQP settings and alpha), replayed.

    ``start`` one of :data:`STARTS` (``perturbed``: the SQP run plus seeded uniform
    noise of +-``perturbation`` rad, infeasible; ``reconfigured``: towards the best
    configuration found in the slice at ``target_time`` [s]); ``resume`` a trajectory to start
    from instead (a checkpoint). ``horizon`` [s] <= the task's duration (the
    scenario is cut to it). Raises :class:`ValidationError` for an internal loop
    other than ideal, alpha outside [0, 1], a horizon longer than the task, and a
    tube the arm cannot keep (the per-step SQP needed its fallback). ``torque``:
    the program's torque rows (:mod:`~drake_constrained.horizon.torque`).
    """
    from drake_constrained.simulation import simulate
    from drake_constrained.systems.replay import TrajectoryReplay

    if start not in STARTS:
        raise ValidationError("start", start, f"one of {list(STARTS)}")
    if solver not in HORIZON_SOLVERS:
        raise ValidationError("solver", solver, f"one of {list(HORIZON_SOLVERS)}")
    scenario, arm, sqp, task = prepare_task(scenario, horizon, arm, torque)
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
        # The starts are kinematic runs: the ideal loop's, as the SQP reference.
        base = scenario if torque == "off" else scenario.with_overrides(ideal_loop())
        initial = simulate(scenario=_start_scenario(base, start), arm=arm).theta
        if start == "perturbed":
            noise = np.random.default_rng(seed).uniform(-perturbation, perturbation, initial.shape)
            noise[0] = 0.0
            initial = np.clip(initial + noise, arm.q_lower, arm.q_upper)
    solution = optimise(
        task,
        initial,
        window=window,
        solver=solver,
        time_limit=time_limit,
        checkpoint=checkpoint,
        progress=progress,
    )
    if (
        solution.status == "failed"
        and time_limit is not None
        and solution.wall_time_s >= 0.99 * time_limit
    ):
        raise ValidationError(
            "time_limit",
            time_limit,
            f"enough time for a first feasible trajectory ({solver} "
            f"had none after {solution.wall_time_s:.0f} s from the "
            f"{start} start)",
        )
    if solution.status == "failed":
        raise ValidationError(
            "controller.delta",
            scenario.controller.delta,
            "a tube in which the horizon program finds a feasible "
            f"trajectory ({solver} found none from the {start} start)",
        )
    replay = simulate(
        scenario=scenario,
        arm=arm,
        controller_factory=lambda problem, T: TrajectoryReplay(problem, T, solution.theta),
    )
    replay.summary = replay.summary.updated(optimal_summary(task, solution, sqp, start))
    return OptimalRun(result=replay, solution=solution, sqp=sqp, task=task)


def optimal_summary(task: HorizonTask, solution: HorizonSolution, sqp, start: str) -> dict:
    """The keys ``optimal`` adds to a replay's summary (J in the SQP's weights)."""
    sqp_objective = objective(task, sqp.theta)
    f = solution.feasibility
    torque = {}
    if task.torque is not None:
        torque = {
            "torque": task.torque.kind,
            "torque_ratios": {"gravity": f.gravity, "request": f.request},
        }
    return {
        "controller": "optimal",
        "alpha": task.alpha,
        "objective": solution.objective,
        "objective_definition": "sum_n T_n (a_k w_k + a_r w_r)(theta_n), trapezoid, "
        f"a_k = {task.weights[0]:.6g}, a_r = {task.weights[1]:.6g}",
        "sqp_objective": sqp_objective,
        "sqp_W_k": sqp.summary.W_k,
        "sqp_W_r": sqp.summary.W_r,
        "gain_over_sqp": (solution.objective - sqp_objective) / abs(sqp_objective)
        if sqp_objective
        else None,
        "start": start,
        "start_objective": solution.start_objective,
        "solver": solution.solver,
        "solver_status": solution.status,
        "solver_codes": sorted(set(solution.solver_codes)),
        "solver_evaluations": solution.evaluations,
        "windows": solution.windows,
        "sweeps": solution.sweeps,
        "optimal_wall_time_s": solution.wall_time_s,
        "feasibility": {
            "tube_ratio": f.tube,
            "residual": f.residual,
            "speed_ratio": f.speed,
            "limit_overshoot_rad": f.limits,
            "ok": f.ok,
        },
        **torque,
    }
