"""Where ``reproduce``'s time goes: wall, CPU, memory, per kind of run, per phase.

    .venv/bin/python benchmarks/reproduce_profile.py [--full] [--set KEY=VALUE ...]
        [--spy] [--timeline] [--fresh] [--out DIR] [--json FILE]

Runs ``drake-constrained reproduce [--quick] --set ... --out DIR --quiet`` in a
subprocess (``--quick`` unless ``--full``; ``--set controller.solver=sqp-daqp`` is
the issue-24 timing; no ``--set`` the default, SNOPT) and prints:

- wall time, the CPU time of the process and all its children (user + sys, from
  ``RUSAGE_CHILDREN``: the less load-sensitive figure), the largest resident set of
  any one of them (``ru_maxrss``), and the load average before and after (the
  machine is shared: a figure means little when the load exceeds the 2 cores);
- per kind of run (study, method, loop, duration): count and the sum of the runs'
  own ``wall_time_s`` (simulate(), building the diagram included), from the records;
- with ``--spy`` (``pip install py-spy``): the run sampled at 100 Hz in every
  process (``py-spy record --subprocesses``), its samples split by process and
  phase (worker start-up, the warm-up, the runs, the maps, the replays, the
  coordinator's figures) and, inside the runs, by what ``simulate`` spends them on
  (each controller's step, the monitor, the divergence stop, the trajectory, the
  Simulator's own C++ (the plant's step on the dynamic loop), building, the summary).
  Sampled seconds of threads that are on a core or waiting for one: under load
  they exceed the CPU time; read the shares.

``--timeline`` samples every process's CPU time every 0.25 s (psutil) and prints,
per second, each one's share of a core (the coordinator, the two workers, the
auxiliary process of the maps and replays) beside the runs each worker is in and
the files written then (``benchmarks/_timeline.py``): the critical path.

``--fresh`` first clones this repository's HEAD into a temporary folder, makes a
venv there (``pip install -e .``: ~1 min, not timed) and times the clone's command:
a new user's first run, with an empty numba cache (the kernels compiled in it).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: Phases of a sampled stack, first match wins: (name, a frame it holds).
PHASES = (
    ("worker: warm-up (kernels)", "warm_up ("),
    ("aux: index maps", "_maps_of ("),
    ("aux: replays", "_write_replay ("),
    ("worker: runs", "execute (drake_constrained/studies/execution.py"),
    ("worker: start-up (imports, arm)", "pool_worker.py"),
    ("coordinator: fronts (write_study)", "write_study (drake_constrained/studies/front_files.py"),
    ("coordinator: reach study", "write_study (drake_constrained/studies/kinematic_reach"),
    ("coordinator: report", "write_report ("),
    ("coordinator: path figures", "_path_figure ("),
    ("coordinator: sweep loop", "run_sweep ("),
)

SIMULATE = "simulate (drake_constrained/simulation.py"
#: Frames between simulate() and what it runs: a run's advance, screened or watched.
ADVANCE_FRAMES = {"_advance", "advance_screened"}

#: Inside simulate(): the Python frame right below it (C++ in between is not seen).
RUN_PARTS = {
    "SqpController._update": "SQP step",
    "QpController._update": "QP step",
    "ControllerSystem._update": "controller step (kinematic, QP, diffik)",
    "Monitor._calc": "monitor (p_e, w_k, w_r, f)",
    "Monitor.fill": "monitor (p_e, w_k, w_r, f, the velocity residuals: from the logs)",
    "Monitor.first_may_stop": "divergence stop (the screen of the logs)",
    "DivergenceWatch._publish": "divergence stop (a publish event at T)",
    "DivergenceStop.__call__": "divergence stop (Simulator monitor)",
    "TrajectorySource._calc_path": "trajectory",
    "TrajectorySource._calc_p_d": "trajectory (its p_d port alone)",
    "_collect": "summary (_collect)",
    "build_diagram": "building the diagram",
    "": "Simulator's C++ (plant step, integrator)",
}


def _process_of(frames: list[str]) -> str:
    """'coordinator' or 'child' (py-spy names each child process after its parent)."""
    return "child" if len(frames) > 1 and frames[1].startswith("process ") else "coordinator"


def _phase(stack: str, process: str) -> str:
    for name, frame in PHASES:
        if frame in stack:
            return name
    if "_find_and_load" in stack:
        return "worker/aux: imports" if process == "child" else "coordinator: imports"
    return f"{process}: other"


def split_samples(raw: Path, rate: float = 100.0) -> dict:
    """Sampled seconds by phase and, inside simulate(), by part (``py-spy -f raw``)."""
    phases, parts, controllers = (collections.Counter() for _ in range(3))
    for line in raw.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not count.isdigit():
            continue
        seconds = int(count) / rate
        frames = stack.split(";")
        phases[_phase(stack, _process_of(frames))] += seconds
        below = [i for i, f in enumerate(frames) if f.startswith(SIMULATE)]
        if below:
            # The first frame below simulate that is not its advance (the screened
            # stretches, simulation._advance, divergence.advance_screened).
            inner = [f.split(" (")[0] for f in frames[below[-1] + 1 :]]
            inner = [name for name in inner if name not in ADVANCE_FRAMES]
            child = inner[0] if inner else ""
            parts[RUN_PARTS.get(child, "other" if child else RUN_PARTS[""])] += seconds
            for name in (
                "KinematicController",
                "SqpController",
                "QpController",
                "ConstrainedDiffIkController",
                "DiffIkController",
            ):
                if f"{name}.compute" in stack:
                    controllers[name] += seconds
                    break
    return {
        "phases_s": dict(phases.most_common()),
        "simulate_parts_s": dict(parts.most_common()),
        "controller_compute_s": dict(controllers.most_common()),
    }


def run_kinds(out: Path) -> dict:
    """Per kind of run: count and the sum of the runs' wall_time_s [s]."""
    kinds: dict[str, list] = {}
    for path in sorted((out / "runs").glob("*.json")):
        record = json.loads(path.read_text())
        if not record.get("summary"):
            continue
        label, settings = record["label"], record["settings"]
        key = (
            f"{label.get('study', 'front')} {label['method']} "
            f"{settings['controller'].get('solver', '') if label['method'] == 'sqp' else ''}"
            f" {settings['internal_loop']['kind']} {settings['duration']:g} s"
        )
        entry = kinds.setdefault(" ".join(key.split()), [0, 0.0])
        entry[0] += 1
        entry[1] += float(record["summary"]["wall_time_s"])
    return {
        k: {"runs": n, "wall_s": w} for k, (n, w) in sorted(kinds.items(), key=lambda kv: -kv[1][1])
    }


def fresh_clone(folder: Path) -> Path:
    """This repository's HEAD cloned into ``folder`` with a venv; its command."""
    subprocess.run(["git", "clone", "-q", str(ROOT), str(folder / "repo")], check=True)
    subprocess.run([sys.executable, "-m", "venv", str(folder / "repo" / ".venv")], check=True)
    pip = folder / "repo" / ".venv" / "bin" / "pip"
    subprocess.run(
        [str(pip), "install", "-q", "-e", str(folder / "repo")],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return folder / "repo" / ".venv" / "bin" / "drake-constrained"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="the full reproduce (not --quick)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="reproduce's --set (repeatable)",
    )
    parser.add_argument("--spy", action="store_true", help="sample it with py-spy")
    parser.add_argument(
        "--timeline", action="store_true", help="print who is on a core when (psutil)"
    )
    parser.add_argument(
        "--fresh",
        action="store_true",
        help="time a fresh clone of HEAD (new venv, empty numba cache)",
    )
    parser.add_argument("--workers", type=int, help="reproduce's --workers")
    parser.add_argument("--out", type=Path, help="reproduce's folder (kept; default: temporary)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the figures")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="reproduce_profile_") as scratch:
        scratch = Path(scratch)
        exe = (
            fresh_clone(scratch)
            if args.fresh
            else Path(sys.executable).with_name("drake-constrained")
        )
        out = args.out or scratch / "out"
        command = [str(exe), "reproduce", "--out", str(out), "--quiet"]
        command += [] if args.full else ["--quick"]
        for item in args.set:
            command += ["--set", item]
        if args.workers:
            command += ["--workers", str(args.workers)]
        raw = scratch / "spy.txt"
        if args.spy:
            spy = Path(sys.executable).with_name("py-spy")
            command = [
                str(spy),
                "record",
                "--subprocesses",
                "-r",
                "100",
                "-f",
                "raw",
                "-o",
                str(raw),
                "--nonblocking",
                "--",
                *command,
            ]
        report = {
            "command": " ".join(command),
            "load_start": list(os.getloadavg()),
            "cores": len(os.sched_getaffinity(0)),
        }
        print(f"load average {report['load_start']} on {report['cores']} cores", flush=True)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        sampler = None
        if args.timeline:
            sys.path.insert(0, str(Path(__file__).resolve().parent))
            from _timeline import Sampler

            sampler = Sampler(process.pid)
            sampler.start()
        stdout, stderr = process.communicate()
        done = subprocess.CompletedProcess(command, process.returncode, stdout, stderr)
        report["wall_s"] = time.perf_counter() - start
        if sampler is not None:
            from _timeline import timeline

            sampler.stop()
            report["timeline"] = timeline(sampler, out)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        report["load_end"] = list(os.getloadavg())
        report["exit_code"] = done.returncode
        report["cpu_user_s"] = after.ru_utime - before.ru_utime
        report["cpu_sys_s"] = after.ru_stime - before.ru_stime
        report["peak_rss_mb"] = after.ru_maxrss / 1024
        report["run_kinds"] = run_kinds(out)
        if args.spy and raw.exists():
            report["samples"] = split_samples(raw)
    print(
        f"{report['command']}\n  exit {report['exit_code']}, {report['wall_s']:.1f} s wall, "
        f"CPU {report['cpu_user_s']:.1f} s user + {report['cpu_sys_s']:.1f} s sys, "
        f"peak RSS {report['peak_rss_mb']:.0f} MB (one process); load average "
        f"{report['load_start'][0]:.1f} -> {report['load_end'][0]:.1f}"
    )
    if done.returncode != 0:
        print(done.stderr[-2000:], file=sys.stderr)
    print("\nper kind of run: runs, sum of their wall_time_s [s]")
    for kind, entry in report["run_kinds"].items():
        print(f"  {kind:<48}{entry['runs']:5d}{entry['wall_s']:9.1f}")
    for title, key in (
        ("sampled seconds by phase", "phases_s"),
        ("inside simulate()", "simulate_parts_s"),
        ("controllers' compute()", "controller_compute_s"),
    ):
        if "samples" in report:
            print(f"\n{title}")
            for name, seconds in report["samples"][key].items():
                print(f"  {name:<48}{seconds:8.1f}")
    if "timeline" in report:
        from _timeline import print_timeline

        print_timeline(report["timeline"])
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
