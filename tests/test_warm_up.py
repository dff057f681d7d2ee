"""The local workers' warm-up shared between them (studies/warm_up.py's parts,
studies/pool_worker.py's SharedWarmUp): every kind warmed exactly once, the stamp
left only when every part went through, a renewed pool not held by it."""

from __future__ import annotations

import multiprocessing
import threading
from collections import Counter

import pytest

from drake_constrained.scenario import load_scenario
from drake_constrained.scenario_data import to_dict
from drake_constrained.studies import pool_worker
from drake_constrained.studies import warm_up as warm_up_module
from drake_constrained.studies.records import make_run
from drake_constrained.studies.reproduction import plan
from drake_constrained.studies.sweep import run_sweep
from drake_constrained.studies.warm_up import (
    FAMILIES,
    common_first,
    split_settings,
    warm_stamp,
    warm_up_settings,
)


def _kind(one: dict) -> tuple[str, str]:
    return one["controller"]["kind"], one["internal_loop"]["kind"]


def _cost(part: list[dict]) -> float:
    return sum(
        warm_up_module.COMPILE_COST_S.get(_kind(one), warm_up_module.UNKNOWN_COST_S) for one in part
    )


@pytest.mark.parametrize("overrides", [{}, {"controller.solver": "sqp-daqp"}])
def test_the_parts_hold_every_kind_of_the_reproduce_once_by_family(overrides):
    settings = warm_up_settings(plan(quick=True, overrides=overrides).all_runs)
    parts = split_settings(settings)
    flat = [one for part in parts for one in part]
    # Every kind exactly once (the settings themselves, not copies of some).
    assert sorted(map(id, flat)) == sorted(map(id, settings))
    assert len({repr(_kind(one)) for one in settings}) == len(settings) == 6
    # A family's kinds in one part (their kernels would compile twice in two at
    # once), in the settings' order; every other kind a part of its own.
    for part in parts:
        families = {FAMILIES.get(one["controller"]["kind"]) for one in part}
        assert len(families) == 1
        assert families != {None} or len(part) == 1
        order = [settings.index(one) for one in part]
        assert order == sorted(order)
    kinematic = next(p for p in parts if p[0]["controller"]["kind"] == "kinematic")
    assert Counter(one["internal_loop"]["kind"] for one in kinematic) == {
        "ideal": 1,
        "dynamic": 1,
    }
    # The kinds whose kernels every kind compiles too (diffik's: the chain, the
    # indices, the run's series) first, alone; then the most costly first.
    assert common_first(parts)
    assert {one["controller"]["kind"] for one in parts[0]} == {"diffik", "diffik-constrained"}
    costs = [_cost(part) for part in parts[1:]]
    assert costs == sorted(costs, reverse=True)
    assert parts[1][0]["controller"]["kind"] == "sqp"


def test_an_unknown_kind_is_a_part_of_its_own():
    base = to_dict(load_scenario("case1"))
    users = {**base, "controller": {**base["controller"], "kind": "my_package.module:Law"}}
    parts = split_settings([users, base, dict(users)])
    assert sorted(len(part) for part in parts) == [1, 1, 1]


class _Recorder:
    """warm_up's stand-in: records the parts warmed, fails those named."""

    def __init__(self, failing=()):
        self.calls, self.failing = [], failing

    def __call__(self, settings, stamp=None):
        assert stamp is None  # the shared warm-up leaves the stamp itself
        self.calls.append([one["name"] for one in settings])
        return not any(one["name"] in self.failing for one in settings)


def _shared(tmp_path, parts, first_alone=False):
    context = multiprocessing.get_context("spawn")
    named = [[{"name": name} for name in part] for part in parts]
    return pool_worker.SharedWarmUp(context, named, tmp_path / "warm.stamp", first_alone)


def test_one_worker_alone_warms_every_part_then_leaves_the_stamp(tmp_path, monkeypatch):
    recorder = _Recorder()
    monkeypatch.setattr(warm_up_module, "warm_up", recorder)
    shared = _shared(tmp_path, [["sqp"], ["kinematic", "dynamic"], ["qp"]])
    assert not shared.done()
    shared.run()
    assert recorder.calls == [["sqp"], ["kinematic", "dynamic"], ["qp"]]
    assert shared.done() and shared.stamp.exists()
    assert list(shared.counts) == [3, 3, 0, 0]
    # A later worker (another of the pool, started last) finds nothing left.
    shared.run()
    assert len(recorder.calls) == 3


def test_a_part_that_fails_leaves_no_stamp_but_ends_the_warm_up(tmp_path, monkeypatch):
    recorder = _Recorder(failing={"qp"})
    monkeypatch.setattr(warm_up_module, "warm_up", recorder)
    shared = _shared(tmp_path, [["sqp"], ["qp"], ["diffik"]])
    shared.run()
    assert len(recorder.calls) == 3  # the parts after it warmed all the same
    assert shared.done() and not shared.stamp.exists()
    assert list(shared.counts)[:3] == [3, 3, 1]


def test_the_common_part_ends_before_another_starts(tmp_path, monkeypatch):
    """Another worker holds the first part (every kind's kernels): this one waits
    for it to end, then takes the rest (not the first again)."""
    recorder = _Recorder()
    monkeypatch.setattr(warm_up_module, "warm_up", recorder)
    shared = _shared(tmp_path, [["diffik"], ["sqp"], ["kinematic"]], first_alone=True)
    shared.counts[0] = 1  # taken by the other worker, not ended
    worker = threading.Thread(target=shared.run)
    worker.start()
    worker.join(timeout=0.5)
    assert worker.is_alive() and recorder.calls == []  # held
    with shared.lock:  # the other worker ends the first part
        shared.counts[1] += 1
    worker.join(timeout=30)
    assert not worker.is_alive()
    assert recorder.calls == [["sqp"], ["kinematic"]]
    assert shared.done() and shared.stamp.exists()


def test_a_renewed_pool_abandons_what_is_left(tmp_path, monkeypatch):
    """A worker that died in its part never ends it: the next pool's workers must
    not wait for it, nor warm the rest (the runs compile what they need)."""
    recorder = _Recorder()
    monkeypatch.setattr(warm_up_module, "warm_up", recorder)
    shared = _shared(tmp_path, [["sqp"], ["qp"]])
    shared.counts[0] = 1  # a worker took the first part, then died
    shared.abandon()
    assert shared.done()
    shared.run()  # returns at once
    assert recorder.calls == [] and not shared.stamp.exists()


def test_a_sweeps_two_workers_take_every_part_and_leave_the_stamp(tmp_path, monkeypatch):
    """On a small sweep of two kinds: both parts taken and ended in the workers
    (the coordinator's SharedWarmUp sees their counts), the stamp written, the
    records those of a sweep without a warm-up (the warm-up keeps nothing)."""
    from drake_constrained.studies.executors import Executors

    base = load_scenario(
        "case1", {"duration": 0.05, "controller.kind": "sqp", "controller.solver": "sqp-daqp"}
    )
    runs = [
        make_run(base.with_overrides({"controller.alpha": a}), {"method": "sqp", "alpha": a})
        for a in (0.0, 1.0)
    ] + [
        make_run(
            base.with_overrides({"controller.kind": "kinematic", "controller.alpha": a}),
            {"method": "kinematic", "alpha": a},
        )
        for a in (0.0, 1.0)
    ]
    stamp = warm_stamp(runs)
    if stamp is None:
        pytest.skip("numba's cache folder is not there to stamp")
    stamp.unlink(missing_ok=True)
    made, shared = Executors.__init__, []

    def recording(self, workers, scheduler, robot_spec, warm=None):
        made(self, workers, scheduler, robot_spec, warm)
        shared.append(self.warm_state)

    monkeypatch.setattr(Executors, "__init__", recording)
    outcome = run_sweep(runs, tmp_path / "warmed", workers=2, quiet=True)
    (state,) = shared
    assert len(state.parts) == 2
    assert list(state.counts) == [2, 2, 0, 0]
    assert stamp.exists()
    assert outcome.failed == 0 and outcome.computed == 4
    # The next sweep skips the warm-up (the stamp), and computes the same records.
    again = run_sweep(runs, tmp_path / "stamped", workers=2, quiet=True)
    assert shared[1] is None
    for rid, record in outcome.records.items():
        assert again.records[rid]["summary"]["W_k"] == record["summary"]["W_k"]
        assert again.records[rid]["summary"]["W_r"] == record["summary"]["W_r"]
