"""The timeline of one ``reproduce`` (``reproduce_profile.py --timeline``): which
process is on a core when, and with what.

The CPU time of every process of the command's tree is sampled every
``PERIOD_S`` (psutil); what each does is read afterwards from the run's own files:
each record's worker pid, its end (the JSON's mtime) and its ``wall_time_s``
(simulate(), so a run's start is end - wall_time_s), and the mtimes of the files
the auxiliary process (maps, replays) and the coordinator (fronts, figures, the
reach study, the report) write.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

PERIOD_S = 0.25


class Sampler(threading.Thread):
    """CPU seconds (user + sys) of every process under ``pid``, every ``period``."""

    def __init__(self, pid: int, period: float = PERIOD_S):
        super().__init__(daemon=True)
        import psutil

        self.root = psutil.Process(pid)
        self.period = period
        self.start_wall = time.time()
        self.samples: list[tuple[float, dict[int, float]]] = []
        self.commands: dict[int, str] = {}
        self.halt = threading.Event()

    def run(self) -> None:
        import psutil

        while not self.halt.is_set():
            t = time.time() - self.start_wall
            row = {}
            try:
                processes = [self.root, *self.root.children(recursive=True)]
            except psutil.Error:
                break
            for process in processes:
                try:
                    times = process.cpu_times()
                    if process.pid not in self.commands:
                        self.commands[process.pid] = " ".join(process.cmdline())
                except psutil.Error:
                    continue
                row[process.pid] = times.user + times.system
            self.samples.append((t, row))
            self.halt.wait(self.period)

    def stop(self) -> None:
        self.halt.set()
        self.join()


def _short(label: dict) -> str:
    method = label.get("method", "?")
    if label.get("study") == "gains":
        return f"Kr {label['law'][:3]} {label['loop'][:3]} {label['K_r']:g}"
    if label.get("study") == "equal_tracking":
        extra = f" d{label['delta']:g}" if "delta" in label else ""
        return f"eq {method[:3]} a{label['alpha']:g}{extra}"
    if "alpha" in label:
        return f"{method[:3]} a{label['alpha']:g}"
    if "experiment" in label:
        return f"kin exp{label['experiment']}"
    return method


def events(out: Path, start_wall: float) -> tuple[list[dict], list[tuple[float, str]]]:
    """The runs (worker pid, start, end [s from the start], label) and the other
    files' times (t, file)."""
    runs = []
    for path in sorted((out / "runs").glob("*.json")):
        record = json.loads(path.read_text())
        if not record.get("summary"):
            continue
        end = path.stat().st_mtime - start_wall
        case = record["settings"].get("name", "")
        runs.append(
            {
                "pid": record["worker"]["pid"],
                "start": end - float(record["summary"]["wall_time_s"]),
                "end": end,
                "label": f"{case[-1:]}:{_short(record['label'])}",
            }
        )
    files = []
    for path in out.rglob("*"):
        if path.is_file() and path.parent.name not in ("runs", "claims"):
            files.append((path.stat().st_mtime - start_wall, str(path.relative_to(out))))
    return runs, sorted(files)


def _roles(sampler: Sampler, runs: list[dict]) -> dict[int, str]:
    workers = sorted({r["pid"] for r in runs})
    roles = {}
    for pid, command in sampler.commands.items():
        if pid in workers:
            roles[pid] = f"worker{workers.index(pid) + 1}"
        elif "reproduce" in command and "py-spy" not in command:
            roles[pid] = "coord"
        elif "spawn_main" in command:
            roles[pid] = "aux"
        else:
            roles[pid] = "other"  # py-spy, the resource tracker
    return roles


def timeline(sampler: Sampler, out: Path, step: float = 1.0) -> dict:
    """Per bin of ``step`` s: each role's CPU share of one core and what it runs."""
    runs, files = events(out, sampler.start_wall)
    roles = _roles(sampler, runs)
    names = ["coord", "worker1", "worker2", "aux", "other"]
    end = sampler.samples[-1][0] if sampler.samples else 0.0
    bins = [{"t": i * step, **{n: 0.0 for n in names}} for i in range(int(end / step) + 1)]
    previous: dict[int, float] = {}
    last_t = 0.0
    for t, row in sampler.samples:
        for pid, cpu in row.items():
            used = cpu - previous.get(pid, 0.0)
            previous[pid] = cpu
            role = roles.get(pid, "other")
            if role not in names:
                role = "other"
            # spread over the interval since the last sample
            first, last = int(last_t / step), min(int(t / step), len(bins) - 1)
            for i in range(first, last + 1):
                bins[i][role] += used / (last - first + 1) / step
        last_t = t
    pids = {v: k for k, v in roles.items()}
    for b in bins:
        for w in ("worker1", "worker2"):
            pid = pids.get(w)
            active = [
                r["label"]
                for r in runs
                if r["pid"] == pid and r["start"] < b["t"] + step and r["end"] > b["t"]
            ]
            b[f"{w}_runs"] = ", ".join(active)
        b["files"] = ", ".join(name for t, name in files if b["t"] <= t < b["t"] + step)
    totals = {n: sum(b[n] for b in bins) * step for n in names}
    first_run = min((r["start"] for r in runs), default=0.0)
    last_run = max((r["end"] for r in runs), default=0.0)
    cores = len(os.sched_getaffinity(0))

    def unused(lo: float, hi: float) -> float:
        # Core-seconds the command's processes left unused over [lo, hi) (on an idle
        # machine: idle cores; under load, others may have used them).
        total = 0.0
        for b in bins:
            overlap = min(hi, b["t"] + step) - max(lo, b["t"])
            if overlap > 0:
                busy = sum(b[n] for n in names)
                total += max(0.0, cores - busy) * overlap
        return total

    return {
        "bins": bins,
        "cpu_s": totals,
        "first_run_start_s": first_run,
        "last_run_end_s": last_run,
        "end_s": end,
        "files": files,
        "cores": cores,
        "unused_start_core_s": unused(0.0, first_run),
        "unused_tail_core_s": unused(last_run, end),
    }


def print_timeline(line: dict) -> None:
    print(
        f"\ntimeline: first run starts at {line['first_run_start_s']:.1f} s, last ends at "
        f"{line['last_run_end_s']:.1f} s, the command ends at {line['end_s']:.1f} s; CPU "
        + ", ".join(f"{k} {v:.1f} s" for k, v in line["cpu_s"].items())
    )
    if "unused_start_core_s" in line:
        print(
            f"core-seconds unused by the command ({line['cores']} cores): before the first "
            f"run {line['unused_start_core_s']:.1f}, after the last "
            f"{line['unused_tail_core_s']:.1f}"
        )
    print("   t  coord  wrk1  wrk2   aux other | worker1 runs | worker2 runs | files written")
    for b in line["bins"]:
        print(
            f"{b['t']:4.0f}  {100 * b['coord']:4.0f}% {100 * b['worker1']:4.0f}% "
            f"{100 * b['worker2']:4.0f}% {100 * b['aux']:4.0f}% {100 * b['other']:4.0f}% | "
            f"{b['worker1_runs'][:40]} | {b['worker2_runs'][:40]} | {b['files']}"
        )
