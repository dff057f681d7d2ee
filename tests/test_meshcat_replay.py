"""A replay from a run's own logs is the same animation as the run simulated again
with the view (every Meshcat command the page carries, its numbers to rounding)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from pydrake.geometry import Meshcat

from drake_constrained.errors import ValidationError
from drake_constrained.meshcat_replay import save_logged_replay, save_replay
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from test_visualization import embedded_commands


@pytest.fixture(scope="module")
def meshcat() -> Meshcat:
    return Meshcat()


def _is_uuid(value) -> bool:
    return isinstance(value, str) and len(value) == 36 and value.count("-") == 4


def differences(a, b, where: str, uuids: dict, out: list, out32: list) -> None:
    """Walk two decoded commands: the same structure, strings and uuids (renamed
    consistently, they are random), the numbers' absolute differences into ``out``
    (those of float32 arrays, the lines' points, into ``out32``)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            differences(a[key], b[key], f"{where}/{key}", uuids, out, out32)
    elif isinstance(a, list | tuple):
        assert isinstance(b, list | tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            differences(x, y, f"{where}[{i}]", uuids, out, out32)
    elif isinstance(a, float):
        out.append(abs(a - b))
    elif isinstance(a, msgpack.ExtType):  # typed arrays (Meshcat's ext codes)
        assert isinstance(b, msgpack.ExtType) and a.code == b.code, where
        dtype = {0x17: np.float32, 0x18: np.float64}.get(a.code)
        if a.data != b.data:
            assert dtype is not None, (where, a.code)
            x, y = np.frombuffer(a.data, dtype), np.frombuffer(b.data, dtype)
            assert x.shape == y.shape, where
            (out32 if dtype is np.float32 else out).append(float(np.max(np.abs(x - y))))
    elif isinstance(a, bytes) and where.endswith("]") and "array" in where:
        # A geometry's float32 array, as raw bytes.
        assert isinstance(b, bytes) and len(a) == len(b) and len(a) % 4 == 0, where
        x, y = np.frombuffer(a, np.float32), np.frombuffer(b, np.float32)
        out32.append(float(np.max(np.abs(x.astype(float) - y))))
    elif _is_uuid(a):
        assert _is_uuid(b) and uuids.setdefault(a, b) == b, where
    else:
        assert a == b, (where, a, b)


def assert_same_animation(first, second) -> None:
    """Two replays' pages carry the same commands, their numbers to rounding: in
    doubles, and one float32 rounding (~6e-8 at 1 m) in the lines' points."""
    a = embedded_commands(first.read_text())
    b = embedded_commands(second.read_text())
    assert len(a) == len(b) > 100  # the scene, the frames, the markers, the trace
    numbers: list[float] = []
    numbers32: list[float] = []
    uuids: dict = {}
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        differences(x, y, f"command {i}", uuids, numbers, numbers32)
    assert len(numbers) > 1000 and len(numbers32) > 10
    assert max(numbers) < 1e-12
    assert max(numbers32) < 1e-6


def test_a_logged_replay_of_the_simulated_replays_run_is_that_replay(meshcat, arm, tmp_path):
    # The QP on the point constraint: here the view's events (splitting the
    # integration steps) change the run itself (by ~1e-2 rad in 2 s), so a replay
    # of the run's logs must be fed the replay's own run to be the same page.
    scenario = load_scenario(
        "case1", {"duration": 2.0, "controller.kind": "qp", "constraint.kind": "point"}
    )
    simulated = tmp_path / "simulated.html"
    result = save_replay(scenario, simulated, arm=arm, meshcat=meshcat)
    logged = save_logged_replay(scenario, result.t, result.theta, tmp_path / "logged.html", arm=arm)
    assert_same_animation(simulated, logged)


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_the_reproductions_logged_replay_is_its_simulated_replay(meshcat, arm, tmp_path, case):
    # The run the reproduction replays (the SQP at alpha = 1 with sqp-daqp, the
    # tube drawn): the view does not change it, so the replay of the sweep's own
    # run (its logs, simulated without the view) is the simulated replay.
    scenario = load_scenario(
        case, {"duration": 2.0, "controller.solver": "sqp-daqp", "controller.alpha": 1.0}
    )
    simulated = tmp_path / "simulated.html"
    result = save_replay(scenario, simulated, arm=arm, meshcat=meshcat)
    run = simulate(scenario=scenario, arm=arm)
    assert np.max(np.abs(result.theta - run.theta)) < 1e-12
    logged = save_logged_replay(scenario, run.t, run.theta, tmp_path / "logged.html", arm=arm)
    assert_same_animation(simulated, logged)


def test_a_logged_replay_is_of_the_ideal_loop_only(arm, tmp_path):
    scenario = load_scenario("case1", {"duration": 0.1, "internal_loop.kind": "dynamic"})
    t = np.linspace(0.0, 0.1, 11)
    with pytest.raises(ValidationError, match="ideal"):
        save_logged_replay(scenario, t, np.zeros((11, 7)), tmp_path / "r.html", arm=arm)
