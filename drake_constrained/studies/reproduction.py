"""The paper's section 7 reproduced: both cases, the index maps, the report.

:func:`reproduce` writes to ``out``:

- ``fig5_w_k.png``/``.npz``, ``fig6_w_r.png``/``.npz``: the index maps (Figures 5, 6);
- ``runs/``: every simulation of both cases (one sweep, resumable: see
  :mod:`~drake_constrained.studies.sweep`);
- ``case1/``, ``case2/``: per case the Pareto front with the QP sweep and the
  diffik baselines (``pareto.json``, ``pareto.png``: Figures 8, 10), the
  comparison table (``comparison.json``, ``comparison.md``), the desired path with
  the actual path of one run (``fig7_desired_path.png``, ``fig9_desired_path.png``)
  and, when :mod:`drake_constrained.systems.visualization` is there, a Meshcat
  replay of that run (``replay.html``);
- ``kinematic_reach/``: case I's K_r sweep (both null-space laws, both internal
  loops) and the SQP at equal tracking (delta = 1e-5, 1e-4, 1e-3 m) beside
  kinematic control (:mod:`~drake_constrained.studies.kinematic_reach`);
- ``report.md``: the paper's reported numbers (:data:`PAPER`) beside ours, case by
  case, and where and why they differ.

The sweep runs study by study (the reach study, case I, case II) and everything
else is done beside it, in one helper process of its own, so that little is left
once the last run is in: the index maps and the replays of the runs most likely
shown (each case's SQP run at the highest alpha: a replay is one simulation of
the run's settings with a recording Meshcat, it needs no record) while the sweep
runs, and each study's files (fronts, comparison tables, the path figure, the
reach study's tables and figures) as soon as its last run is in
(``run_sweep``'s ``on_record``). Left after the sweep: case II's files, a replay
of another run when the shown one was not the likely one, and ``report.md``.

A likely run computed by this sweep is replayed from its own logs (its theta at
every sample comes back with its record: ``run_sweep``'s ``keep_logs``;
:func:`~drake_constrained.meshcat_replay.save_logged_replay`), ~1/4 of the CPU
of simulating it again with the view; one found done on disk, computed by
another process or shown instead of the likely one is simulated again.
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib
import multiprocessing
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.scenario import load_scenario
from drake_constrained.studies import kinematic_reach, pool_worker
from drake_constrained.studies.claims import DEFAULT_STALE_AFTER_S
from drake_constrained.studies.execution import worker_arm
from drake_constrained.studies.front import alpha_grid, study_runs, study_settings
from drake_constrained.studies.front_files import write_study
from drake_constrained.studies.records import is_done
from drake_constrained.studies.report import write_report
from drake_constrained.studies.sweep import run_sweep

#: The paper's two trajectories (section 7), as scenario files in sims/.
CASES = {
    "case1": ("Case I (smooth, eq. 47)", "fig7"),
    "case2": ("Case II (triangle waves: edges)", "fig9"),
}

#: What the paper reports (docs/formulation.md, "What the paper reports").
PAPER = {
    "p0_mm": (960.0, -426.0, 595.0),
    "runs": 101,
    "n_non_dominated": 22,
    "n_dominated": 79,
    "kinematic_dominated": "all 4",
    "front": "high alpha",
    # Figure 5's peak (w_k x 10^3 on its axis); docs/formulation.md: ~1.64e-4 m^3.
    "w_k_peak": 1.64e-4,
}

ALL_METHODS = ("sqp", "qp", "kinematic", "diffik", "diffik-constrained")

#: ``--optimal``: the horizon optimum's alphas and options, quick and full (both the
#: global search of studies/search.py, with its bound). The quick one optimises the
#: first 4 s only (compared with the SQP over the same 4 s; the whole task if it is
#: shorter) with the cheap family search; the full one the paper's alpha grid, 0, 0.1,
#: ..., 1, over the whole task (a 40 s alpha is 4-5 min of 2 idle cores, the branch and
#: bound included: 22 of them, some 1.5-2 h, resumable like the sweep).
OPTIMAL_QUICK = ((0.0, 0.5, 1.0), {"horizon": 4.0, "cheap": True})
OPTIMAL_FULL = (tuple(round(0.1 * i, 1) for i in range(11)), {})


#: A run's expected cost, for the order only (never measured at run time): seconds of
#: one core per simulated second on the ideal loop, by controller kind (the SQP by its
#: step solver), from the quick reproduce's records with ``sqp-daqp`` (2026-12-24:
#: per 40 s run ~3.0 s SQP, ~1.3 s QP, ~3.6 s kinematic, ~3.3 s diffik, ~3.1 s
#: diffik-constrained, ~1 s of it set-up) and SNOPT's SQP ~6x ``sqp-daqp``'s (the full
#: reproduce, benchmarks/README.md); an unknown kind counts as the dearest.
STEP_COST_S = {
    "snopt": 0.30,
    "ipopt": 0.30,
    "sqp-daqp": 0.05,
    "qp": 0.01,
    "kinematic": 0.065,
    "diffik": 0.06,
    "diffik-constrained": 0.055,
}
#: A run's set-up [s] (the diagram, the first steps) and the dynamic loop's factor on
#: the per-second cost (its 1 kHz plant step: ~8x the ideal loop's in the reach study).
RUN_SETUP_S = 1.0
DYNAMIC_FACTOR = 8.0


def expected_cost(run) -> float:
    """A run's expected CPU time [s] from its settings (:data:`STEP_COST_S`)."""
    scenario = run.scenario
    kind = scenario.controller.kind
    key = scenario.controller.solver if kind == "sqp" else kind
    rate = STEP_COST_S.get(key, max(STEP_COST_S.values()))
    if scenario.internal_loop.kind != "ideal":
        rate *= DYNAMIC_FACTOR
    return RUN_SETUP_S + rate * scenario.duration


def run_order(studies: list) -> list:
    """The sweep's order: the horizon optimum's long runs first of all, then study by
    study as given (the reach study's short runs, case I, case II: each study's files
    are written while the next one's runs run, only the last one's are left after the
    sweep), in each the dearest first (:func:`expected_cost`; ties as given), so that
    the short ones fill the gaps and end the sweep on both cores (with ``sqp-daqp`` the
    kinematic and diffik runs are dearer than the SQP, the QP the cheapest)."""
    first = [r for runs in studies for r in runs if r.label["method"] == "optimal"]
    return first + [
        r
        for runs in studies
        for r in sorted(runs, key=lambda r: -expected_cost(r))
        if r.label["method"] != "optimal"
    ]


class Reproduction(NamedTuple):
    report: Path
    cases: dict  # per case: title, pareto summary, comparison rows, figures, replay
    computed: int
    reused: int
    failed: bool  # some runs or a replay failed (everything else was written)
    wall_time_s: float


def _note(message: str, quiet: bool = False) -> None:
    if not quiet:
        print(message, file=sys.stderr)


def _maps_of(out: Path, robot, resolution: int) -> dict:
    """:func:`_maps` in the helper process (the arm loaded there once)."""
    return _maps(out, worker_arm(robot), resolution)


def _maps(out: Path, arm, resolution: int) -> dict:
    from drake_constrained.figures.maps import plot_w_k_surface, plot_w_r_map
    from drake_constrained.maths.index_maps import paper_maps
    from drake_constrained.maths.kinematics import Kinematics
    from drake_constrained.results import write_npz

    fig5, fig6 = paper_maps(Kinematics(arm), resolution)
    paths = []
    for index_map, stem, plot in (
        (fig5, "fig5_w_k", plot_w_k_surface),
        (fig6, "fig6_w_r", plot_w_r_map),
    ):
        paths.append(write_npz(out / f"{stem}.npz", index_map.as_arrays()))
        paths.append(plot(index_map, out / f"{stem}.png"))
    i, j = np.unravel_index(np.argmax(fig5.values), fig5.values.shape)
    return {
        "paths": paths,
        "w_k_peak": float(fig5.values.max()),
        "w_k_peak_theta3": float(fig5.y[j]),
        "w_r_max": float(fig6.values.max()),
        "w_r_min": float(fig6.values.min()),
        "resolution": resolution,
    }


def _shown_run(summary: dict) -> dict | None:
    """The run drawn on the path figure and replayed: the front's highest alpha,
    else the first kinematic run that finished."""
    front = [e for e in summary["runs"] if e["non_dominated"]]
    if front:
        best = max(front, key=lambda e: e["alpha"])
        return {"id": best["id"], "label": f"SQP alpha = {best['alpha']:g} (front)"}
    for entry in summary["kinematic"]:
        if entry["W_k"] is not None:
            return {"id": entry["id"], "label": f"kinematic, Table 2 exp. {entry['experiment']}"}
    return None


def _path_figure(
    out: Path, case_dir: Path, stem: str, title: str, shown: dict | None, base, arm
) -> Path:
    from drake_constrained.figures.paths import plot_desired_path
    from drake_constrained.studies.records import arrays_path

    if shown is not None:
        arrays = np.load(arrays_path(out, shown["id"]))
        return plot_desired_path(
            arrays["p_d"],
            case_dir / f"{stem}_desired_path.png",
            p_e=arrays["p_e"],
            actual_label=f"actual p_e, {shown['label']}",
            title=f"Desired trajectory, {title}",
        )
    # No run finished: the desired path alone, from the trajectory itself.
    from drake_constrained.simulation import make_path
    from drake_constrained.systems.controllers import ControlProblem

    problem = ControlProblem.create(arm, base.constraint, base.q0)
    path = make_path(base, problem)
    times = np.linspace(0.0, base.duration, 801)
    p_d = np.array([path.evaluate(t)[0] for t in times])
    return plot_desired_path(
        p_d, case_dir / f"{stem}_desired_path.png", title=f"Desired trajectory, {title}"
    )


def _case_files(out: Path, name: str, runs, records: dict, settings: dict, base) -> dict:
    """In the helper process: a case's study files (:func:`write_study`), its path
    figure and p(0) (the arm loaded there once)."""
    title, stem = CASES[name]
    arm = worker_arm(base.robot)
    case_dir = out / name
    files = write_study(case_dir, runs, records, settings, f"{name}: {title}")
    shown = _shown_run(files.summary)
    return {
        "title": title,
        "summary": files.summary,
        "rows": files.rows,
        "p0_mm": (1e3 * Kinematics(arm).at(np.asarray(base.q0)).p_WE).tolist(),
        "path_figure": _path_figure(out, case_dir, stem, title, shown, base, arm),
        "shown": shown,
    }


def _reach_files(out: Path, runs, records: dict) -> dict:
    """In the helper process: the reach study's files."""
    return kinematic_reach.write_study(out / "kinematic_reach", runs, records, report_dir=out)


def _visualization_absent(quiet: bool) -> dict | None:
    """The replay's status when the visualization module is absent (a note said),
    else None."""
    try:
        importlib.import_module("drake_constrained.systems.visualization")
    except ModuleNotFoundError as error:
        if error.name != "drake_constrained.systems.visualization":
            raise
        _note("note: drake_constrained.systems.visualization is absent: no replay written", quiet)
        return {"status": "skipped (visualization module absent)", "path": None}
    return None


def _write_replay(path: Path, scenario) -> dict:
    """Simulate ``scenario`` with a recording Meshcat view into ``path`` (in the
    helper process: the arm loaded there once)."""
    from drake_constrained.meshcat_replay import save_replay

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_replay(scenario, path, arm=worker_arm(scenario.robot))
    except Exception as error:  # reported, not hidden: exit code 1
        print(f"replay of {scenario.name} failed: {type(error).__name__}: {error}", file=sys.stderr)
        return {"status": f"failed: {type(error).__name__}: {error}", "path": None}
    return {"status": "written", "path": path}


def _write_logged_replay(path: Path, scenario, logs: dict) -> dict:
    """:func:`_write_replay` of a run from its own logs (``t``, ``theta``: the
    record's ``_logs``) instead of a simulation."""
    from drake_constrained.meshcat_replay import save_logged_replay

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_logged_replay(scenario, logs["t"], logs["theta"], path, arm=worker_arm(scenario.robot))
    except Exception as error:  # reported, not hidden: exit code 1
        print(f"replay of {scenario.name} failed: {type(error).__name__}: {error}", file=sys.stderr)
        return {"status": f"failed: {type(error).__name__}: {error}", "path": None}
    return {"status": "written", "path": path}


def _outcome(future: cf.Future) -> dict:
    """The status of a replay run in the helper process (waiting for it)."""
    try:
        return future.result()
    except Exception as error:  # the process died (e.g. BrokenProcessPool)
        print(f"replay failed: {type(error).__name__}: {error}", file=sys.stderr)
        return {"status": f"failed: {type(error).__name__}: {error}", "path": None}


def _likely_shown(runs) -> object | None:
    """The run :func:`_shown_run` will most likely pick, known before the sweep:
    the SQP run of the highest alpha (the front's high end in both cases)."""
    sqp = [r for r in runs if r.label["method"] == "sqp" and "alpha" in r.label]
    return max(sqp, key=lambda r: r.label["alpha"]) if sqp else None


def _early_replay_path(case_dir: Path, run) -> Path:
    return case_dir / f".replay-{run.id}.html"


class _EarlyReplays:
    """The replays of the likely shown runs (:func:`_likely_shown`, per case) in the
    helper process ``pool``, each started as its run's record comes in (the
    sweep's ``on_record``): from the run's own logs when it was computed here on
    the ideal loop (``keep_logs``), else simulated (a run found done, another
    process's, the dynamic loop), those not before the kernels are warm
    (:meth:`warmed`). ``futures``: case -> the replay's future (a failed run: none,
    it is not shown)."""

    def __init__(self, out: Path, pool, likely: dict):
        self.out = out
        self.pool = pool
        self.unsettled = {name: run for name, run in likely.items() if run is not None}
        self.to_simulate: dict = {}
        self.futures: dict[str, cf.Future] = {}
        self.warm = False

    def logged_ids(self) -> set[str]:
        """The runs whose logs the sweep is to return (``keep_logs``)."""
        return {
            run.id for run in self.unsettled.values() if run.scenario.internal_loop.kind == "ideal"
        }

    def settled(self, rid: str, record: dict) -> None:
        """A run's record is in (its ``_logs`` taken out of it)."""
        logs = record.pop("_logs", None)
        for name, run in list(self.unsettled.items()):
            if run.id != rid:
                continue
            del self.unsettled[name]
            path = _early_replay_path(self.out / name, run)
            if logs is not None:
                self.futures[name] = self.pool.submit(
                    _write_logged_replay, path, run.scenario, logs
                )
            elif is_done(record):  # a failed run is not shown
                self.to_simulate[name] = (path, run)
        if self.warm:
            self.warmed()

    def warmed(self) -> None:
        """The kernels are warm: simulate the replays of runs settled without logs."""
        self.warm = True
        for name, (path, run) in self.to_simulate.items():
            self.futures[name] = self.pool.submit(_write_replay, path, run.scenario)
        self.to_simulate.clear()


def reproduce(
    out: Path,
    *,
    quick: bool = False,
    alphas: int | None = None,
    overrides: dict | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    quiet: bool = False,
    stale_after: float = DEFAULT_STALE_AFTER_S,
    optimal: bool = False,
    reconfigure: bool = False,
) -> Reproduction:
    """Run both cases (11 alphas and 51 x 51 maps with ``quick``, else 101 and 101).

    ``overrides``: dotted-path scenario settings applied to both cases;
    ``workers``, ``scheduler``, ``quiet``, ``stale_after``: as for
    :func:`~drake_constrained.studies.sweep.run_sweep`. ``optimal`` adds the horizon
    optimum (:data:`OPTIMAL_QUICK` or :data:`OPTIMAL_FULL`); ``reconfigure`` the
    SQP with ``controller.reconfigure: auto`` at every alpha (docs/reconfigure.md).
    """
    out = Path(out)
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    planned = plan(
        quick=quick, alphas=alphas, overrides=overrides, optimal=optimal, reconfigure=reconfigure
    )._replace(started=start)
    # One process beside this one (spawn: clean Drake) for what needs no worker's
    # slot: the maps and the likely replays while the sweep runs, each study's
    # files as soon as its runs are in (a second process would cost its start-up,
    # ~1.5 s of CPU, to save less).
    pool = cf.ProcessPoolExecutor(
        max_workers=1,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=pool_worker.exit_fast,
    )
    try:
        done = _reproduce(
            out,
            pool,
            planned,
            workers=workers,
            scheduler=scheduler,
            quiet=quiet,
            stale_after=stale_after,
        )
    except BaseException:  # Ctrl-C or an error: stop the maps or replays at once
        # (the pool has no public way to stop a running task; its processes are ours)
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return done


class _Plan(NamedTuple):
    """What :func:`reproduce` planned, for :func:`_reproduce`: the cases' base
    scenarios, their runs, the reach study's, all of them in the sweep's order,
    the alpha grid, the methods, the settings of the report, and when it started
    (``time.perf_counter()`` [s])."""

    bases: dict
    runs_by_case: dict
    reach_runs: list
    all_runs: list
    grid: np.ndarray
    methods: tuple
    quick: bool
    n_alphas: int
    overrides: dict
    started: float


def plan(
    *,
    quick: bool = False,
    alphas: int | None = None,
    overrides: dict | None = None,
    optimal: bool = False,
    reconfigure: bool = False,
) -> _Plan:
    """What :func:`reproduce` runs, with the same arguments (``started``: now)."""
    overrides = dict(overrides or {})
    n_alphas = alphas or (11 if quick else 101)
    grid = alpha_grid(n_alphas)
    bases = {name: load_scenario(name, overrides) for name in CASES}
    methods = (
        ALL_METHODS
        + (("sqp-reconfigure",) if reconfigure else ())
        + (("optimal",) if optimal else ())
    )
    optimal_alphas, optimal_options = OPTIMAL_QUICK if quick else OPTIMAL_FULL

    def options_for(base) -> dict:
        # The quick horizon never exceeds a (shortened) task.
        horizon = optimal_options.get("horizon")
        if horizon is None:
            return dict(optimal_options)
        return {**optimal_options, "horizon": min(horizon, base.duration)}

    runs_by_case = {
        name: study_runs(
            base, grid, methods, optimal_alphas=optimal_alphas, optimal_options=options_for(base)
        )
        for name, base in bases.items()
    }
    # The reach study is full only in a full reproduce (101 alphas, not --quick).
    reach_runs = kinematic_reach.study_runs(bases["case1"], quick=quick or n_alphas < 101)
    all_runs = run_order([reach_runs, runs_by_case["case1"], runs_by_case["case2"]])
    parts = (bases, runs_by_case, reach_runs, all_runs, grid, methods, quick, n_alphas)
    return _Plan(*parts, overrides, time.perf_counter())


def _reproduce(
    out: Path, pool, plan: _Plan, *, workers, scheduler, quiet, stale_after
) -> Reproduction:
    robot = plan.bases["case1"].robot
    absent = _visualization_absent(quiet=True)
    likely = {name: _likely_shown(runs) for name, runs in plan.runs_by_case.items()}
    early = _EarlyReplays(out, pool, likely if absent is None else {})
    maps_future = []

    def start_helper() -> None:
        # After the sweep has warmed the compiled kernels: the maps, then the
        # likely replays of runs found done.
        maps_future.append(pool.submit(_maps_of, out, robot, 51 if plan.quick else 101))
        early.warmed()

    # Each study's files in the helper process as soon as its last run is in.
    studies = {
        **{
            name: (
                runs,
                _case_files,
                (name,),
                {
                    "settings": study_settings(plan.bases[name], plan.grid, plan.methods),
                    "base": plan.bases[name],
                },
            )
            for name, runs in plan.runs_by_case.items()
        },
        "kinematic_reach": (plan.reach_runs, _reach_files, (), {}),
    }
    waiting = {name: {r.id for r in runs} for name, (runs, *_) in studies.items()}
    settled: dict[str, dict] = {}
    written: dict[str, cf.Future] = {}

    def submit_study(name: str, records: dict) -> None:
        runs, task, args, kwargs = studies[name]
        mine = {r.id: records[r.id] for r in runs if r.id in records}
        written[name] = pool.submit(task, out, *args, runs, mine, **kwargs)

    def on_record(rid: str, record: dict) -> None:
        early.settled(rid, record)
        settled[rid] = record
        for name, ids in waiting.items():
            ids.discard(rid)
            if not ids and name not in written:
                submit_study(name, settled)

    outcome = run_sweep(
        plan.all_runs,
        out,
        workers=workers,
        scheduler=scheduler,
        quiet=quiet,
        description="reproduce",
        stale_after=stale_after,
        on_start=start_helper,
        on_record=on_record,
        keep_logs=early.logged_ids(),
    )
    if not maps_future:  # every run was done already
        start_helper()
    early.warmed()  # likely runs settled without their logs after on_start
    for name in studies:  # a study some of whose runs were not settled (none here)
        if name not in written:
            submit_study(name, outcome.records)
    sweep_time = time.perf_counter() - plan.started

    cases = {}
    failed = outcome.failed > 0 or any(r["status"] == "failed" for r in outcome.records.values())
    for name in CASES:
        case = written[name].result()
        case["replay"] = _case_replay(
            out / name,
            case["shown"],
            plan.runs_by_case[name],
            likely[name],
            early.futures.get(name),
            pool,
            quiet,
        )
        case["scenario"] = plan.bases[name]
        failed |= case["replay"]["status"].startswith("failed")
        cases[name] = case
    reach = written["kinematic_reach"].result()
    maps = maps_future[0].result()
    report = write_report(
        out / "report.md",
        cases=cases,
        maps=maps,
        paper=PAPER,
        sections=reach["markdown"],
        quick=plan.quick,
        n_alphas=plan.n_alphas,
        overrides=plan.overrides,
        timing={
            "sweep_s": sweep_time,
            "total_s": time.perf_counter() - plan.started,
            "computed": outcome.computed,
            "reused": outcome.reused,
        },
    )
    return Reproduction(
        report=report,
        cases=cases,
        computed=outcome.computed,
        reused=outcome.reused,
        failed=failed,
        wall_time_s=time.perf_counter() - plan.started,
    )


def _case_replay(case_dir: Path, shown, runs, likely, early, pool, quiet: bool) -> dict:
    """The replay of the case's shown run: the early one if it was of that run (moved
    into place), else one simulated now in the helper process."""
    if shown is None:
        status = {"status": "no finished run to replay", "path": None}
    else:
        status = _visualization_absent(quiet)
    if status is None and early is not None and likely.id == shown["id"]:
        status = _outcome(early)
        if status["path"] is not None:
            status = {"status": "written", "path": status["path"].replace(case_dir / "replay.html")}
        early = None
    if status is None:
        scenario = next(r.scenario for r in runs if r.id == shown["id"])
        status = _outcome(pool.submit(_write_replay, case_dir / "replay.html", scenario))
    if early is not None:  # of another run: not shown
        _outcome(early)
        _early_replay_path(case_dir, likely).unlink(missing_ok=True)
    return status
