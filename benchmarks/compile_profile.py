"""Where a fresh clone's first run spends its time: numba's compile events, per kind.

    .venv/bin/python benchmarks/compile_profile.py [--set KEY=VALUE ...] [--kinds 0,2]
        [--isolated] [--parts 2] [--top 25] [--reproduce] [--json FILE]

The kinds are those of the quick reproduce's pending runs (with the ``--set``
overrides), in the order the sweep's warm-up takes them
(:func:`~drake_constrained.studies.warm_up.warm_up_settings`); each is warmed as
the warm-up does (two control steps). numba's cache is a new empty temporary folder
(``NUMBA_CACHE_DIR``, set before numba is imported: no other cache is read or
written), so every kernel is compiled as on a fresh clone.

- default: every kind in this one process, in order; per kind its wall time and the
  total of numba's compile events it caused (a kind after another pays only for the
  kernels not compiled yet), then the kernels by exclusive compile time (their
  callees' compiles left out) with the number of compiles (one per signature) and,
  with ``--signatures``, the signatures of those compiled more than once;
- ``--isolated``: each kind in its own process with its own empty cache: what the
  kind costs alone (the cost model of
  :data:`~drake_constrained.studies.warm_up.COMPILE_COST_S`);
- ``--parts N``: the warm-up's split of the kinds between N workers
  (:func:`~drake_constrained.studies.warm_up.split_settings`), each part in its
  own process, all at once, on one shared empty cache (as the pool's workers do):
  each part's wall and CPU time;
- ``--reproduce``: ``drake-constrained reproduce --quick --quiet`` (with the
  overrides) in a subprocess, first on an empty cache, then again on the cache it
  left (a new output folder each time): wall, CPU (user + sys of the process tree)
  and peak RSS (``ru_maxrss``: the largest single process) of each, and how many
  of numba's cache files each wrote (the warm run's should be 0: a kernel
  compiled again, e.g. an index entry lost to two workers writing at once).

Runs against the venv's package: the same script times a before and an after (the
modes that need the warm-up's split need a package that has it). Nothing is kept:
the temporary folders are removed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def parse_sets(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = value
    return out


def kinds(overrides: dict) -> list[dict]:
    """The settings of one run of each kind of the quick reproduce, warm-up order."""
    from drake_constrained.studies.reproduction import plan
    from drake_constrained.studies.warm_up import warm_up_settings

    return warm_up_settings(plan(quick=True, overrides=overrides).all_runs)


def describe(one: dict) -> str:
    c, loop = one["controller"], one["internal_loop"]["kind"]
    return f"{c['kind']}/{loop}"


def profile(settings: list[dict], top: int, signatures: bool) -> dict:
    """Warm each of ``settings`` here, recording numba's compile events."""
    from numba.core import event

    from drake_constrained.studies.warm_up import warm_up

    recorder_context = event.install_recorder("numba:compile")
    recorder = recorder_context.__enter__()
    per_kind = []
    for one in settings:
        before, wall = len(recorder.buffer), time.perf_counter()
        cpu = time.process_time()
        warm_up([one])
        per_kind.append(
            {
                "kind": describe(one),
                "wall_s": time.perf_counter() - wall,
                "cpu_s": time.process_time() - cpu,
                "compile_s": _outermost(recorder.buffer[before:]),
            }
        )
    recorder_context.__exit__(None, None, None)
    exclusive, inclusive, count, sigs = _by_kernel(recorder.buffer)
    ranked = sorted(exclusive, key=lambda name: -exclusive[name])[:top]
    return {
        "kinds": per_kind,
        "compile_s": sum(exclusive.values()),
        "kernels": [
            {
                "kernel": name,
                "exclusive_s": exclusive[name],
                "inclusive_s": inclusive[name],
                "compiles": count[name],
                **({"signatures": sigs[name]} if signatures and count[name] > 1 else {}),
            }
            for name in ranked
        ],
    }


def _name(data: dict) -> str:
    function = getattr(data["dispatcher"], "py_func", None)
    if function is None:
        return str(data["dispatcher"])
    return f"{function.__module__.split('.')[-1]}.{function.__qualname__}"


def _outermost(buffer) -> float:
    """The time covered by the outermost compile events of ``buffer`` [s]."""
    depth, total, opened = 0, 0.0, 0.0
    for stamp, ev in buffer:
        if ev.is_start:
            depth += 1
            if depth == 1:
                opened = stamp
        else:
            depth -= 1
            if depth == 0:
                total += stamp - opened
    return total


def _by_kernel(buffer):
    """Per kernel: exclusive and inclusive compile time [s], compiles, signatures."""
    stack, exclusive, inclusive, count, sigs = [], {}, {}, {}, {}
    for stamp, ev in buffer:
        if ev.is_start:
            stack.append([_name(ev.data), stamp, 0.0, str(ev.data.get("args", ""))])
            continue
        name, opened, children, args = stack.pop()
        duration = stamp - opened
        inclusive[name] = inclusive.get(name, 0.0) + duration
        exclusive[name] = exclusive.get(name, 0.0) + duration - children
        count[name] = count.get(name, 0) + 1
        sigs.setdefault(name, []).append(args)
        if stack:
            stack[-1][2] += duration
    return exclusive, inclusive, count, sigs


def run_child(argv: list[str], cache: str | None) -> tuple[dict, float, float, int]:
    """``argv`` in a subprocess with ``NUMBA_CACHE_DIR=cache`` (a new empty folder if
    None): its JSON on stdout (or {}), wall [s], CPU of its tree [s], ru_maxrss [MB]."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache or tempfile.mkdtemp(prefix="numba-"))
    start = time.perf_counter()
    process = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, text=True)
    out = process.stdout.read()
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - start
    if cache is None:
        shutil.rmtree(env["NUMBA_CACHE_DIR"], ignore_errors=True)
    if process.returncode:
        sys.exit(f"{argv} failed ({process.returncode})")
    try:
        data = json.loads(out) if out.strip() else {}
    except json.JSONDecodeError:
        data = {}
    return data, wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss // 1024


def _cache_files(folder: str) -> dict[str, int]:
    """numba's cache files under ``folder`` and their mtimes [ns]."""
    return {str(path): path.stat().st_mtime_ns for path in Path(folder).rglob("*.nb[ic]")}


def reproduce(sets: list[str]) -> list[dict]:
    """The quick reproduce on an empty cache, then on the cache it left."""
    cli = str(Path(sys.executable).with_name("drake-constrained"))
    cache = tempfile.mkdtemp(prefix="numba-")
    rows = []
    try:
        for label in ("empty cache", "warm cache"):
            out = tempfile.mkdtemp(prefix="reproduce-")
            argv = [cli, "reproduce", "--quick", "--quiet", "--out", out]
            for item in sets:
                argv += ["--set", item]
            before = _cache_files(cache)
            _, wall, cpu, rss = run_child(argv, cache)
            shutil.rmtree(out, ignore_errors=True)
            after = _cache_files(cache)
            written = sum(1 for path, stamp in after.items() if before.get(path) != stamp)
            rows.append(
                {
                    "run": label,
                    "wall_s": wall,
                    "cpu_s": cpu,
                    "peak_rss_mb": rss,
                    "cache_files_written": written,
                }
            )
            print(
                f"reproduce --quick, {label}: {wall:.1f} s wall, {cpu:.1f} s CPU, {rss} MB, "
                f"{written} cache files written",
                flush=True,
            )
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return rows


def parts(sets: list[str], n: int) -> list[dict]:
    """The warm-up's split between ``n`` workers, one process per part, at once,
    on one shared empty cache."""
    from drake_constrained.studies.warm_up import split_settings

    split = split_settings(kinds(parse_sets(sets)), n)
    cache = tempfile.mkdtemp(prefix="numba-")
    me = [sys.executable, __file__, *(f"--set={s}" for s in sets), "--top", "0", "--child"]
    processes = []
    start = time.perf_counter()
    for i in range(len(split)):
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        argv = [*me, "--part", f"{i},{n}"]
        processes.append(subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, text=True))
    rows = []
    for i, process in enumerate(processes):
        data = json.loads(process.stdout.read())
        _, _, usage = os.wait4(process.pid, 0)
        rows.append(
            {
                "part": i,
                "kinds": [k["kind"] for k in data["kinds"]],
                "wall_s": sum(k["wall_s"] for k in data["kinds"]),
                "cpu_s": usage.ru_utime + usage.ru_stime,
                "compile_s": data["compile_s"],
            }
        )
    wall = time.perf_counter() - start
    shutil.rmtree(cache, ignore_errors=True)
    for row in rows:
        print(
            f"part {row['part']}: {row['wall_s']:.1f} s wall, {row['cpu_s']:.1f} s CPU, "
            f"compile {row['compile_s']:.1f} s: {', '.join(row['kinds'])}"
        )
    print(f"all parts: {wall:.1f} s wall (with the processes' start)")
    return rows


def _shared_kernels(rows: list[dict]) -> None:
    """Per pair of kinds warmed alone, the exclusive compile time of the kernels both
    compile (the top ``--top`` of each): what two workers compiling them at once
    would both pay."""
    times = [{k["kernel"]: k["exclusive_s"] for k in row["kernels"]} for row in rows]
    for i, a in enumerate(rows):
        for j in range(i + 1, len(rows)):
            both = set(times[i]) & set(times[j])
            shared = sum(min(times[i][k], times[j][k]) for k in both)
            if shared >= 0.5:
                print(f"shared by {a['kind']} and {rows[j]['kind']}: {shared:.1f} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--kinds", help="indices of the kinds to warm, in this order")
    parser.add_argument("--isolated", action="store_true")
    parser.add_argument("--parts", type=int, help="time the warm-up's split between N")
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--signatures", action="store_true")
    parser.add_argument("--reproduce", action="store_true")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--part", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.reproduce or args.parts:
        result = {"reproduce": reproduce(args.set)} if args.reproduce else {}
        if args.parts:
            result["parts"] = parts(args.set, args.parts)
    elif args.isolated:
        me = [sys.executable, __file__, *(f"--set={s}" for s in args.set), "--child"]
        result = {"isolated": []}
        for i in range(len(kinds(parse_sets(args.set)))):
            data, wall, cpu, _ = run_child([*me, "--top", str(args.top), "--kinds", str(i)], None)
            row = {
                **data["kinds"][0],
                "process_wall_s": wall,
                "process_cpu_s": cpu,
                "kernels": data["kernels"],
            }
            result["isolated"].append(row)
            print(
                f"{row['kind']:28s} alone: compile {row['compile_s']:5.1f} s, "
                f"warm-up {row['wall_s']:5.1f} s wall; process {wall:5.1f} s, {cpu:5.1f} s CPU",
                flush=True,
            )
        _shared_kernels(result["isolated"])
    else:
        if not args.child:  # a new empty cache before numba is imported
            os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="numba-")
        settings = kinds(parse_sets(args.set))
        if args.part:
            from drake_constrained.studies.warm_up import split_settings

            i, n = map(int, args.part.split(","))
            settings = split_settings(settings, n)[i]
        elif args.kinds:
            settings = [settings[int(i)] for i in args.kinds.split(",")]
        result = profile(settings, args.top, args.signatures)
        if not args.child:
            shutil.rmtree(os.environ["NUMBA_CACHE_DIR"], ignore_errors=True)
        if args.child:
            print(json.dumps(result))
            return 0
        for row in result["kinds"]:
            print(
                f"{row['kind']:28s} compile {row['compile_s']:5.1f} s, "
                f"{row['wall_s']:5.1f} s wall, {row['cpu_s']:5.1f} s CPU"
            )
        print(f"total compile (exclusive, summed) {result['compile_s']:.1f} s")
        for row in result["kernels"]:
            print(
                f"{row['exclusive_s']:6.2f} excl {row['inclusive_s']:6.2f} incl "
                f"{row['compiles']:3d}x {row['kernel']}"
            )
            for signature in row.get("signatures", ()):
                print(f"        {signature}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
