"""Per-step time of every controller on case I, in one run on one machine.

    .venv/bin/python benchmarks/step_time.py [--duration S] [--rounds N] [--json FILE]
                                             [--reproduce]

Prints, for the kinematic, SQP (SNOPT), SQP (our sqp-daqp), QP (OSQP), QP (daqp:
its compiled fast path on case I's plane; ``--controllers qp-daqp-program`` adds
the same QP through its MathematicalProgram path, the one before, and
``sqp-daqp-python`` and ``qp-daqp-python`` the SQP's and the QP fast path's
Python loops, the ones before their compiled loops) and Drake
differential-IK (``diffik``) controllers, the
per-step solve time (``status[:, 2]`` of the simulation: the wall time around
``compute()``; also its thread CPU time) as median / p95 / p99 [ms], each
median's ratio to the differential-IK figures of the same run, and the
simulation overhead per step ((AdvanceTo wall time - sum of step times) / steps).
A bare ``DoDifferentialInverseKinematics`` call on the states a diffik run
visited separates Drake's solve from our LeafSystem shell.

Rounds (``--rounds``, 3): every controller runs once per round, in rotation, and
the bare call is timed again right after each run; each ratio is taken within its
round (a controller's figure over the bare call's median of a few seconds later)
and the table shows medians over rounds. This machine's speed drifts by up to 2x
within minutes, so a ratio of figures taken minutes apart can be off by that much.

``--reproduce`` also times ``drake-constrained reproduce --quick`` and the full
``reproduce`` (subprocesses into temporary folders) and reports each worker's peak
resident memory (psutil, polled every 0.2 s, and ``RUSAGE_CHILDREN`` ru_maxrss).

Then the rows of issue 16's target table, as ratios to the bare call of the same
run: one evaluation of the indices and gradients (numpy path, compiled kernel on
Drake's kinematics, compiled kinematics + kernel; best of 30 batches, in us),
each per-step solver's median and p99, and case I at T = 1 ms with sqp-daqp
(share of steps whose solve exceeded T; ``--khz-duration``).

The machine (cores, CPU model, load average before and after) is printed too:
the figures mean little when the load average exceeds the cores in use.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

#: Load average above which the figures are flagged as unreliable.
LOAD_WARNING = 1.5

#: Controllers timed through the closed loop, in print order: name -> overrides.
CONTROLLERS = {
    "kinematic": {"controller.kind": "kinematic"},
    "sqp-snopt": {"controller.kind": "sqp", "controller.solver": "snopt"},
    "sqp-daqp": {"controller.kind": "sqp", "controller.solver": "sqp-daqp"},
    "qp-osqp": {"controller.kind": "qp", "controller.qp_solver": "osqp"},
    "qp-daqp": {"controller.kind": "qp", "controller.qp_solver": "daqp"},
    "diffik": {"controller.kind": "diffik"},
    # controller.reconfigure (docs/reconfigure.md): the same controllers heading for
    # a better family first (case I, alpha 0.5: it does), revisits included; the
    # search at initialisation is not a step (the summary's search_wall_time_s).
    "sqp-daqp-reconfigure": {
        "controller.kind": "sqp",
        "controller.solver": "sqp-daqp",
        "controller.reconfigure": "auto",
    },
    "qp-daqp-reconfigure": {
        "controller.kind": "qp",
        "controller.qp_solver": "daqp",
        "controller.reconfigure": "auto",
    },
}
#: Rows timed only when ``--controllers`` names them: the QP on daqp through its
#: MathematicalProgram path (``QpController(fast_path=False)``, the path before
#: the compiled one), for before/after figures from one run.
REFERENCE_PATHS = {
    "qp-daqp-program": CONTROLLERS["qp-daqp"],
    # sqp-daqp's Python loop (SqpController(fast_path=False)) and the
    # QP fast path's (QpController(compiled=False)): the paths before
    # their compiled loops (issue 24).
    "sqp-daqp-python": CONTROLLERS["sqp-daqp"],
    "qp-daqp-python": CONTROLLERS["qp-daqp"],
}
#: The controller's keyword arguments that select each reference path.
_REFERENCE_KEYWORDS = {
    "qp-daqp-program": {"fast_path": False},
    "sqp-daqp-python": {"fast_path": False},
    "qp-daqp-python": {"compiled": False},
}


def time_evaluation(scenario, arm) -> dict:
    """One evaluation of w_k, w_r and their gradients [us], best of 30 batches, at
    configurations near theta(0): the numpy path and the compiled kernel on Drake's
    kinematics (a new q each call), and the compiled chain + kernel. Thread CPU
    time, so that a shared machine's preemption does not count."""
    from drake_constrained.maths.chain import CompiledChain
    from drake_constrained.maths.indices import evaluate_indices
    from drake_constrained.maths.step_terms import WorldStepProgram
    from drake_constrained.systems.controllers import ControlProblem

    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    kinematics, constraint = problem.kinematics, problem.constraint
    rng = np.random.default_rng(0)
    qs = [problem.q0 + 1e-2 * rng.standard_normal(arm.n) for _ in range(200)]
    chain = CompiledChain(arm)
    program = WorldStepProgram(
        chain.data, constraint.D_W, constraint.p_WC0, scenario.period, -500.0, -500.0, 1
    )
    program.theta = problem.q0
    grad, rows = np.empty(arm.n), np.empty(3 + constraint.m)
    jacobian = np.empty((3 + constraint.m, arm.n))
    xs = [(q - problem.q0) / scenario.period for q in qs]
    cases = {
        "numpy_us": lambda i: evaluate_indices(kinematics.at(qs[i]), constraint),
        "compiled_on_drake_us": lambda i: evaluate_indices(
            kinematics.at(qs[i]), constraint, compiled=True
        ),
        "drake_kinematics_only_us": lambda i: kinematics.at(qs[i]),
        "compiled_chain_program_us": lambda i: program(xs[i], grad, rows, jacobian),
    }
    out = {}
    for name, call in cases.items():
        call(0)
        best = float("inf")
        for _ in range(30):
            kinematics._last = None  # a fresh configuration every call
            start = time.thread_time()
            for i in range(len(qs)):
                call(i)
            best = min(best, (time.thread_time() - start) / len(qs))
        out[name] = 1e6 * best
    return out


def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "nproc": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0)),
        "cpu_model": model,
        "python": platform.python_version(),
        "host": platform.node(),
    }


def load_average() -> list[float]:
    return list(os.getloadavg())


def percentiles_ms(seconds: np.ndarray) -> dict:
    ms = 1e3 * np.asarray(seconds)
    return {
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(np.mean(ms)),
        "max_ms": float(np.max(ms)),
    }


class _CallbackClock:
    """Counts the SQP controller's two Python callables (cost, constraint rows) and
    their thread CPU time while installed: what is left of a SNOPT step is SNOPT,
    Drake's SnoptSolver and the pybind marshalling of the AutoDiff arguments."""

    def __init__(self):
        self.calls, self.seconds = 0, 0.0

    def __enter__(self):
        # The callables are the SQP law's (laws/sqp.py).
        from drake_constrained.laws.sqp import SqpLaw as SqpController

        self._saved = {
            name: getattr(SqpController, name) for name in ("_objective", "_constraint_rows")
        }
        for name, function in self._saved.items():
            setattr(SqpController, name, self._timed(function))
        return self

    def __exit__(self, *exc):
        from drake_constrained.laws.sqp import SqpLaw as SqpController

        for name, function in self._saved.items():
            setattr(SqpController, name, function)

    def _timed(self, function):
        def timed(controller, x):
            start = time.thread_time()
            try:
                return function(controller, x)
            finally:
                self.calls += 1
                self.seconds += time.thread_time() - start

        return timed


def run_closed_loop(
    scenario, arm, callbacks: _CallbackClock | None = None, controller_factory=None
) -> dict:
    """simulate() as drake_constrained.simulation does it, with AdvanceTo timed alone.
    ``callbacks``: count the SQP's Python callables (installed while building, as the
    program binds them then); ``controller_factory`` as for ``build_diagram``."""
    from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

    from drake_constrained.simulation import build_diagram, solve_times

    if callbacks is not None:
        with callbacks:
            built = build_diagram(scenario, arm=arm, controller_factory=controller_factory)
    else:
        built = build_diagram(scenario, arm=arm, controller_factory=controller_factory)
    # Thread CPU time of every compute() as well: on a shared machine the wall time
    # also counts the time the process waited for a core.
    controller, cpu = built.wiring.controller, []
    compute = controller.compute

    def timed_compute(*args, **kwargs):
        start = time.thread_time()
        result = compute(*args, **kwargs)
        cpu.append(time.thread_time() - start)
        return result

    controller.compute = timed_compute
    simulator = Simulator(built.diagram)
    ResetIntegratorFromFlags(simulator, "explicit_euler", scenario.period)
    simulator.Initialize()
    N = scenario.steps
    start = time.perf_counter()
    simulator.AdvanceTo(N * scenario.period)
    wall = time.perf_counter() - start
    context = simulator.get_context()
    logs = {name: logger.FindLog(context) for name, logger in built.loggers.items()}
    status = logs["status"].data().T[1 : N + 1]
    step = solve_times(built.wiring.controller, N)
    return {
        "steps": int(N),
        "advance_wall_s": wall,
        "step_s": step,
        "step_cpu_s": np.asarray(cpu[-N:]),
        "theta": logs["theta"].data().T[: N + 1],
        "t": logs["theta"].sample_times()[: N + 1],
        "command": logs["theta_dot_d"].data().T[1 : N + 1],
        "fallback_steps": int(np.count_nonzero(status[:, 0] != 0)),
        "overhead_per_step_s": (wall - float(step.sum())) / N,
        "wiring": built.wiring,
    }


def program_path(scenario, kind: str = "qp-daqp-program"):
    """A controller factory: the scenario's controller on the reference path
    ``kind`` of :data:`REFERENCE_PATHS` (the QP's MathematicalProgram path or its
    fast path's Python loop, sqp-daqp's Python loop)."""
    from drake_constrained.systems.controllers.qp import QpController
    from drake_constrained.systems.controllers.sqp import SqpController

    cls = SqpController if scenario.controller.kind == "sqp" else QpController
    keywords = _REFERENCE_KEYWORDS[kind]

    def factory(problem, period):
        return cls.from_settings(problem, period, scenario.controller, **keywords)

    return factory


def bare_diffik(scenario, arm, theta: np.ndarray, t: np.ndarray) -> np.ndarray:
    """DoDifferentialInverseKinematics alone (timed), on the diffik run's states."""
    from pydrake.multibody.inverse_kinematics import DoDifferentialInverseKinematics

    from drake_constrained.simulation import make_path
    from drake_constrained.systems.controllers import ControlProblem
    from drake_constrained.systems.controllers.diffik import DiffIkController

    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    controller = DiffIkController.from_settings(problem, scenario.period, scenario.controller)
    path = make_path(scenario, problem)
    plant, context = arm.plant, arm.plant.CreateDefaultContext()
    frame_E, params = arm.end_effector_frame, controller._params
    V_WE = np.zeros(6)
    times = np.empty(len(theta) - 1)
    cpu = np.empty(len(theta) - 1)
    for i, (q, ti) in enumerate(zip(theta[:-1], t[:-1], strict=True)):
        p_d, p_d_dot = path.evaluate(float(ti))
        p_e = problem.kinematics.at(q).p_WE
        V_WE[3:] = controller.K_p * (p_d - p_e) + p_d_dot
        plant.SetPositions(context, arm.full_positions(q))
        start, start_cpu = time.perf_counter(), time.thread_time()
        DoDifferentialInverseKinematics(plant, context, V_WE, frame_E, params)
        times[i] = time.perf_counter() - start
        cpu[i] = time.thread_time() - start_cpu
    return times, cpu


class _PeakMemory:
    """Polls the RSS of a process tree (psutil) and keeps each pid's peak."""

    def __init__(self, pid: int, interval: float = 0.2):
        self.peaks: dict[int, dict] = {}
        self._pid, self._interval = pid, interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _poll(self):
        try:
            import psutil
        except ImportError:
            return
        try:
            root = psutil.Process(self._pid)
        except psutil.Error:
            return
        while not self._stop.is_set():
            try:
                processes = [root] + root.children(recursive=True)
            except psutil.Error:
                break
            for process in processes:
                try:
                    rss = process.memory_info().rss
                    name = " ".join(process.cmdline()[:3])[-60:]
                except psutil.Error:
                    continue
                entry = self.peaks.setdefault(process.pid, {"rss": 0, "cmd": name})
                entry["rss"] = max(entry["rss"], rss)
            self._stop.wait(self._interval)


def time_reproduce(quick: bool, workers: int | None) -> dict:
    exe = Path(sys.executable).with_name("drake-constrained")
    with tempfile.TemporaryDirectory(prefix="bench_reproduce_") as out:
        command = [str(exe), "reproduce", "--out", out, "--quiet"]
        if quick:
            command.append("--quick")
        if workers:
            command += ["--workers", str(workers)]
        start = time.perf_counter()
        process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        with _PeakMemory(process.pid) as memory:
            output, _ = process.communicate()
        wall = time.perf_counter() - start
    peaks = sorted(memory.peaks.items(), key=lambda item: -item[1]["rss"])
    workers_mb = [entry["rss"] / 2**20 for pid, entry in peaks if pid != process.pid]
    coordinator = memory.peaks.get(process.pid, {"rss": 0})["rss"] / 2**20
    return {
        "command": " ".join(command[1:]),
        "exit_code": process.returncode,
        "wall_s": wall,
        "peak_rss_worker_max_mb": max(workers_mb, default=float("nan")),
        "peak_rss_coordinator_mb": coordinator,
        "processes_seen": len(peaks),
        # Max over every waited-for descendant so far (cumulative over the script).
        "rusage_children_maxrss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
        "tail": output.strip().splitlines()[-3:],
    }


def print_targets(report: dict) -> None:
    """The rows of issue 16's target table, as measured in this run."""
    evaluation = report["evaluation"]
    print(
        "\nissue 16 targets, sqp-daqp's and qp-daqp's since issue 24 (ratios to the "
        "bare DoDifferentialInverseKinematics call of this run)"
    )
    print(
        f"  indices + gradients, one evaluation: numpy {evaluation['numpy_us']:.1f} us, "
        f"compiled on Drake's kinematics {evaluation['compiled_on_drake_us']:.1f} us "
        f"(Drake's kinematics alone {evaluation['drake_kinematics_only_us']:.1f}), "
        f"compiled kinematics + indices + rows "
        f"{evaluation['compiled_chain_program_us']:.1f} us  [target <= 20 us]"
    )
    # sqp-daqp and qp-daqp: issue 24's targets (issue 16's were 2x / 5x and 1.5x).
    targets = {
        "sqp-snopt": "<= 8x / <= 20x",
        "sqp-daqp": "<= 1x / <= 3x",
        "sqp-daqp-python": "(before) <= 1x / <= 3x",
        "qp-osqp": "<= 1.5x (median)",
        "qp-daqp": "<= 1x (median)",
        "qp-daqp-python": "(before) <= 1x (median)",
        "qp-daqp-program": "<= 1.5x (median)",
        # issue 22: within 1.2x of the same controller without it (see below).
        "sqp-daqp-reconfigure": "<= 1.2x sqp-daqp's",
        "qp-daqp-reconfigure": "<= 1.2x qp-daqp's",
    }
    for name, target in targets.items():
        figures = report["controllers"].get(name)
        if figures is None:
            continue
        # Both over the bare call's median, as the table has them (each
        # round's ratio, median over rounds); wall time, then thread CPU time.
        print(
            f"  {name:<15} median {figures['ratio_to_bare_call_median']:6.2f}x  "
            f"p99 {figures['ratio_to_bare_call_p99']:6.2f}x  (CPU time: "
            f"{figures['cpu_ratio_to_bare_call_median']:.2f}x / "
            f"{figures['cpu_ratio_to_bare_call_p99']:.2f}x)  [target {target}]"
        )
    snopt = report["controllers"].get("sqp-snopt", {}).get("callbacks")
    if snopt is not None:
        print(
            f"  sqp-snopt per step (CPU): our callables {snopt['calls_per_step']:.1f} "
            f"calls, {snopt['callback_cpu_ms_per_step']:.3f} ms; the rest (SNOPT, "
            f"Drake, pybind, the step's shell) {snopt['rest_cpu_ms_per_step']:.3f} ms "
            f"= {snopt['rest_ratio_to_bare_call_cpu']:.2f}x the bare call on its own"
        )
    khz = report.get("sqp_daqp_1khz")
    if khz is not None:
        print(
            f"  case I at T = 1 ms, sqp-daqp: {100 * khz['deadline_miss_fraction']:.2f} % "
            f"of {khz['steps']} steps over T (median {khz['median_ms']:.3f} ms, "
            f"p99 {khz['p99_ms']:.3f} ms; CPU time over T: "
            f"{100 * khz['deadline_miss_fraction_cpu']:.2f} %)  [target <= 1 %]"
        )


def summarize_rounds(rounds: list[dict]) -> dict:
    """One controller's figures over rounds: medians of each figure, and of each
    round's ratios to the bare call timed right after it (median and p99 over the
    bare call's median, wall and thread CPU time)."""

    def median(key, where=lambda r: r):
        return float(np.median([where(r)[key] for r in rounds]))

    def ratios(numerator):
        return float(np.median([numerator(r) / r["bare"]["median_ms"] for r in rounds]))

    def cpu_ratios(key):
        return float(np.median([r["cpu"][key] / r["bare"]["cpu"]["median_ms"] for r in rounds]))

    out = {
        key: median(key)
        for key in (
            "median_ms",
            "p95_ms",
            "p99_ms",
            "mean_ms",
            "max_ms",
            "advance_wall_s",
            "overhead_per_step_ms",
        )
    }
    out["cpu"] = {key: median(key, lambda r: r["cpu"]) for key in ("median_ms", "p95_ms", "p99_ms")}
    out["steps"] = rounds[0]["steps"]
    out["fallback_steps"] = max(r["fallback_steps"] for r in rounds)
    out["ratio_to_bare_call_median"] = ratios(lambda r: r["median_ms"])
    out["ratio_to_bare_call_p99"] = ratios(lambda r: r["p99_ms"])
    out["cpu_ratio_to_bare_call_median"] = cpu_ratios("median_ms")
    out["cpu_ratio_to_bare_call_p99"] = cpu_ratios("p99_ms")
    if "callbacks" in rounds[0]:
        out["callbacks"] = {
            key: median(key, lambda r: r["callbacks"]) for key in rounds[0]["callbacks"]
        }
        out["callbacks"]["rest_ratio_to_bare_call_cpu"] = float(
            np.median(
                [
                    r["callbacks"]["rest_cpu_ms_per_step"] / r["bare"]["cpu"]["median_ms"]
                    for r in rounds
                ]
            )
        )
    out["rounds"] = rounds
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0, help="t_f [s] (40)")
    parser.add_argument("--scenario", default="case1", help="scenario name (case1)")
    parser.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS),
        help="comma-separated subset of " + ",".join([*CONTROLLERS, *REFERENCE_PATHS]),
    )
    parser.add_argument(
        "--rounds", type=int, default=3, help="times each controller is run, in rotation (3)"
    )
    parser.add_argument(
        "--khz-duration",
        type=float,
        default=10.0,
        help="t_f [s] of the 1 kHz sqp-daqp run (10; 0 skips it)",
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the figures")
    parser.add_argument(
        "--reproduce",
        action="store_true",
        help="also time reproduce --quick and the full reproduce",
    )
    parser.add_argument("--workers", type=int, help="reproduce's --workers")
    parser.add_argument(
        "--save-commands",
        type=Path,
        metavar="FILE",
        help="save each controller's commands (npz) to compare runs",
    )
    args = parser.parse_args(argv)

    from drake_constrained.maths.robot import load_arm
    from drake_constrained.scenario import load_scenario

    report = {
        "machine": machine(),
        "load_start": load_average(),
        "duration_s": args.duration,
        "scenario": args.scenario,
    }
    print(
        f"machine: {report['machine']['nproc']} cores "
        f"({report['machine']['usable_cores']} usable), {report['machine']['cpu_model']}"
    )
    print(f"load average at start: {report['load_start']}")
    if report["load_start"][0] > LOAD_WARNING:
        print(
            f"WARNING: load average {report['load_start'][0]:.2f} > {LOAD_WARNING}: "
            "the figures are inflated by other processes",
            file=sys.stderr,
        )

    base = load_scenario(args.scenario).with_overrides({"duration": args.duration})
    arm = load_arm(base.robot)
    kinds = args.controllers.split(",")
    # The bare call is timed on the states of a diffik run, right after every
    # controller's run: the machine's speed drifts within a run (2x seen between
    # minutes), so each ratio divides two figures taken a few seconds apart.
    diffik = base.with_overrides(CONTROLLERS["diffik"])
    states = run_closed_loop(diffik, arm)
    rounds: dict[str, list[dict]] = {kind: [] for kind in kinds}
    commands = {}
    for round_ in range(args.rounds):
        for kind in kinds:
            scenario = base.with_overrides({**CONTROLLERS, **REFERENCE_PATHS}[kind])
            clock = _CallbackClock() if kind == "sqp-snopt" else None
            run = run_closed_loop(
                scenario,
                arm,
                clock,
                program_path(scenario, kind) if kind in REFERENCE_PATHS else None,
            )
            wall, cpu = bare_diffik(diffik, arm, states["theta"], states["t"])
            figures = {
                **percentiles_ms(run["step_s"]),
                "steps": run["steps"],
                "cpu": percentiles_ms(run["step_cpu_s"]),
                "fallback_steps": run["fallback_steps"],
                "advance_wall_s": run["advance_wall_s"],
                "overhead_per_step_ms": 1e3 * run["overhead_per_step_s"],
                "bare": {**percentiles_ms(wall), "cpu": percentiles_ms(cpu)},
            }
            if clock is not None:
                steps = run["steps"]
                figures["callbacks"] = {
                    "calls_per_step": clock.calls / steps,
                    "callback_cpu_ms_per_step": 1e3 * clock.seconds / steps,
                    "rest_cpu_ms_per_step": 1e3
                    * (float(np.sum(run["step_cpu_s"])) - clock.seconds)
                    / steps,
                }
            rounds[kind].append(figures)
            commands[kind] = run["command"]
        print(f"round {round_ + 1} of {args.rounds} done", flush=True)
    results = {kind: summarize_rounds(figures) for kind, figures in rounds.items()}
    bares = [figures["bare"] for figures in sum(rounds.values(), [])]
    bare = {
        "median_ms": float(np.median([b["median_ms"] for b in bares])),
        "p95_ms": float(np.median([b["p95_ms"] for b in bares])),
        "p99_ms": float(np.median([b["p99_ms"] for b in bares])),
        "cpu": {"median_ms": float(np.median([b["cpu"]["median_ms"] for b in bares]))},
        "measurements": len(bares),
    }
    if "diffik" in results:
        reference = rounds["diffik"]
        for kind, figures in results.items():
            figures["ratio_to_diffik_median"] = float(
                np.median(
                    [
                        r["median_ms"] / d["median_ms"]
                        for r, d in zip(rounds[kind], reference, strict=True)
                    ]
                )
            )
    results["diffik_bare_call"] = {**bare, "ratio_to_bare_call_median": 1.0}
    report["controllers"] = results
    report["rounds"] = args.rounds

    print(
        f"\ncase {args.scenario}, {args.duration:g} s, "
        f"T = {base.period:g} s, alpha = {base.controller.alpha:g}, "
        f"{args.rounds} rounds (medians over rounds; ratios to the bare call timed "
        "after each run)"
    )
    print(
        f"{'controller':<18}{'median':>9}{'p95':>9}{'p99':>9}{'x diffik':>10}"
        f"{'x bare':>9}{'sim ovh':>9}  [ms per step]"
    )
    for kind, figures in results.items():
        overhead = figures.get("overhead_per_step_ms")
        print(
            f"{kind:<18}{figures['median_ms']:9.3f}{figures['p95_ms']:9.3f}"
            f"{figures['p99_ms']:9.3f}"
            f"{figures.get('ratio_to_diffik_median', float('nan')):10.2f}"
            f"{figures.get('ratio_to_bare_call_median', float('nan')):9.2f}"
            + (f"{overhead:9.3f}" if overhead is not None else f"{'':9}")
        )

    report["evaluation"] = time_evaluation(base, arm)
    if args.khz_duration > 0:
        khz = base.with_overrides(
            {**CONTROLLERS["sqp-daqp"], "period": 0.001, "duration": args.khz_duration}
        )
        run = run_closed_loop(khz, arm)
        report["sqp_daqp_1khz"] = {
            **percentiles_ms(run["step_s"]),
            "steps": run["steps"],
            "fallback_steps": run["fallback_steps"],
            "deadline_miss_fraction": float(np.mean(run["step_s"] > khz.period)),
            "deadline_miss_fraction_cpu": float(np.mean(run["step_cpu_s"] > khz.period)),
        }
    print_targets(report)

    if args.save_commands:
        np.savez(args.save_commands, **commands)

    if args.reproduce:
        report["reproduce"] = {}
        for quick in (True, False):
            name = "quick" if quick else "full"
            print(f"\nreproduce {name} ...", flush=True)
            figures = time_reproduce(quick, args.workers)
            report["reproduce"][name] = figures
            print(
                f"reproduce {name}: {figures['wall_s']:.1f} s wall, exit "
                f"{figures['exit_code']}, worker peak RSS "
                f"{figures['peak_rss_worker_max_mb']:.0f} MB, coordinator "
                f"{figures['peak_rss_coordinator_mb']:.0f} MB (ru_maxrss of children "
                f"{figures['rusage_children_maxrss_mb']:.0f} MB)"
            )

    report["load_end"] = load_average()
    print(f"\nload average at end: {report['load_end']}")
    if report["load_end"][0] > LOAD_WARNING:
        print(
            f"WARNING: load average {report['load_end'][0]:.2f} > {LOAD_WARNING}", file=sys.stderr
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
