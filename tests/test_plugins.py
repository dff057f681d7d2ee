"""A user's controller in our harness: ``controller.kind = "package.module:Class"``.

The two controllers below are defined here, in the test module, and named by
``test_plugins:Class``: pytest puts tests/ on ``sys.path`` (no ``__init__.py``,
the default ``prepend`` import mode), and the sweep's spawned workers get the
parent's ``sys.path``, so they import this module too. This module is imported
already when those kinds are read (no code runs to import it), so the import gate
lets them through; the gate itself is tested with modules written to a temporary
folder, which record being imported, and with an installed entry point.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.framework import LeafSystem

from drake_constrained.cli import run as cli_run
from drake_constrained.errors import ValidationError
from drake_constrained.laws.kinematic import KinematicLaw
from drake_constrained.laws.kinematic import command as kinematic_law_command
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate
from drake_constrained.systems.controllers import ControllerSystem, StepResult


class NullSpaceBlend(ControllerSystem):
    """Kinematic control whose null-space gains blend with alpha: K_k = 5 alpha,
    K_r = 0.5 (1 - alpha). Swept over alpha by ``pareto``."""

    sweeps_alpha = True

    def __init__(self, problem, period, alpha, K_p):
        super().__init__(problem, period, "null_space_blend")
        self.alpha, self.K_p = alpha, np.asarray(K_p, dtype=float)

    def compute(self, t, theta, p_d, p_d_dot, p_d_next, previous=None):
        # The package's law as a function of its constants: the paper's gradient
        # law (no speed bound), compiled for plane and point as our controller is.
        law = KinematicLaw(
            period=self.period,
            K_p=self.K_p,
            speed_limit=np.full(self.problem.arm.n, np.inf),
            K_k=5.0 * self.alpha,
            K_r=0.5 * (1.0 - self.alpha),
        )
        return StepResult(kinematic_law_command(self.problem, law, theta, p_d, p_d_dot))

    @classmethod
    def from_settings(cls, problem, period, settings):
        return cls(problem, period, settings.alpha, settings.K_p)


class HoldStill(LeafSystem):
    """Not a ControllerSystem: a bare LeafSystem with the same ports, commanding zero."""

    def __init__(self, n: int):
        super().__init__()
        for name, size in (("theta", n), ("p_d", 3), ("p_d_dot", 3), ("p_d_next", 3)):
            self.DeclareVectorInputPort(name, size)
        self.DeclareVectorOutputPort("theta_dot_d", n, lambda c, out: out.SetZero())
        self.DeclareVectorOutputPort("status", 2, lambda c, out: out.SetZero())

    @classmethod
    def from_settings(cls, problem, period, settings):
        return cls(problem.arm.n)


class WrongPorts(HoldStill):
    @classmethod
    def from_settings(cls, problem, period, settings):
        return cls(problem.arm.n + 1)


def kind(cls) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def test_a_users_controller_runs_like_ours(arm):
    plugin = simulate(
        scenario=load_scenario(
            "case1",
            {"controller.kind": kind(NullSpaceBlend), "controller.alpha": 1.0, "duration": 0.5},
        ),
        arm=arm,
    )
    ours = simulate(
        scenario=load_scenario(
            "case1",
            {
                "controller.kind": "kinematic",
                "controller.K_k": 5.0,
                "controller.K_r": 0.0,
                "duration": 0.5,
            },
        ),
        arm=arm,
    )
    assert plugin.summary.controller == kind(NullSpaceBlend)
    # The same law through the same harness: the same numbers, bit for bit.
    np.testing.assert_array_equal(plugin.theta, ours.theta)
    assert plugin.summary.W_k == ours.summary.W_k
    assert np.isfinite(plugin.summary.solve_time_ms_median)


def test_a_bare_leaf_system_runs_untimed(arm):
    result = simulate(
        scenario=load_scenario("case1", {"controller.kind": kind(HoldStill), "duration": 0.3}),
        arm=arm,
    )
    np.testing.assert_array_equal(result.theta, np.tile(result.theta[0], (31, 1)))
    assert np.isnan(result.summary.solve_time_ms_median)  # it keeps no solve_times
    assert result.summary.solver_failures == 0


@pytest.mark.parametrize(
    "name, says",
    [
        ("no_such_module_here:Controller", "importing 'no_such_module_here'"),
        ("math:pi", "LeafSystem with a from_settings"),
        ("test_plugins:NoSuchClass", "LeafSystem with a from_settings"),
    ],
)
def test_a_kind_that_is_no_controller_is_named(name, says):
    with pytest.raises(ValidationError, match=says) as error:
        load_scenario("case1", {"controller.kind": name}, allow_import=True)
    assert error.value.field == "controller.kind"


def test_a_controller_with_wrong_ports_is_named(arm):
    with pytest.raises(ValidationError, match="input port 'theta' of size 7"):
        simulate(
            scenario=load_scenario("case1", {"controller.kind": kind(WrongPorts), "duration": 0.1}),
            arm=arm,
        )


def test_pareto_sweeps_a_users_controller(tmp_path, capsys):
    swept, once = kind(NullSpaceBlend), kind(HoldStill)
    out = tmp_path / "study"
    code = cli_run(
        [
            "pareto",
            "--scenario",
            "case1",
            "--alphas",
            "3",
            "--duration",
            "0.5",
            "--methods",
            f"{swept},{once},sqp",
            "--workers",
            "2",
            "--quiet",
            "--allow-import",
            "--out",
            str(out),
        ]
    )
    assert code == 0, capsys.readouterr().err
    pareto = json.loads((out / "pareto.json").read_text())
    runs = pareto["swept"][swept]["runs"]
    assert [e["alpha"] for e in runs] == [0.0, 0.5, 1.0]
    assert all(e["status"] == "ok" and e["dominated_by_sqp"] is not None for e in runs)
    # Different alphas, different gains: three different points.
    assert len({(e["W_k"], e["W_r"]) for e in runs}) == 3
    assert [b["method"] for b in pareto["baselines"]] == [once]
    rows = json.loads((out / "comparison.json").read_text())["rows"]
    assert {row["method"] for row in rows} == {"sqp", swept, once}
    assert (out / "pareto.png").stat().st_size > 0
    assert swept in (out / "comparison.md").read_text()


def test_simulate_command_takes_a_users_controller(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli_run(
        [
            "simulate",
            "--scenario",
            "case1",
            "--controller",
            kind(NullSpaceBlend),
            "--alpha",
            "0.5",
            "--duration",
            "0.3",
            "--quiet",
            "--allow-import",
            "--out",
            str(out),
        ]
    )
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["controller"] == kind(NullSpaceBlend)
    assert list(out.glob("*.png"))  # the figures are drawn for it too


# --- the import gate ----------------------------------------------------------------

TESTS = Path(__file__).resolve().parent


@pytest.fixture
def gated(tmp_path, monkeypatch):
    """A controller module on disk, not imported yet, that records its import in
    ``imported.txt``: (its kind, the marker, a scenario file naming it)."""
    name = f"gated_{os.getpid()}_{tmp_path.name}".replace("-", "_")
    marker = tmp_path / "imported.txt"
    (tmp_path / f"{name}.py").write_text(
        "import pathlib\n"
        f"pathlib.Path({str(marker)!r}).write_text('imported')\n"
        "from test_plugins import HoldStill\n\n\n"
        "class Hold(HoldStill):\n    pass\n"
    )
    scenario = tmp_path / "shared.yaml"
    scenario.write_text(f"duration: 0.2\ncontroller:\n  kind: {name}:Hold\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield f"{name}:Hold", marker, scenario
    sys.modules.pop(name, None)


def test_a_scenario_file_does_not_import_a_module_unless_allowed(gated):
    kind_, marker, scenario = gated
    with pytest.raises(ValidationError) as error:
        load_scenario(scenario)
    assert error.value.field == "controller.kind" and error.value.value == kind_
    assert "--allow-import" in str(error.value)
    assert "'drake_constrained.controllers'" in str(error.value)
    assert not marker.exists() and kind_.split(":")[0] not in sys.modules
    with pytest.raises(ValidationError, match="--allow-import"):
        load_scenario("case1", {"controller.kind": kind_})  # an override too
    assert not marker.exists()
    scenario_ = load_scenario(scenario, allow_import=True)
    assert marker.read_text() == "imported"
    result = simulate(scenario=scenario_)
    np.testing.assert_array_equal(result.theta, np.tile(result.theta[0], (21, 1)))


def test_every_command_refuses_an_import_in_one_line_and_allow_import_runs_it(
    gated, tmp_path, capsys
):
    kind_, marker, scenario = gated
    commands = [
        ["simulate", "--scenario", str(scenario), "--out", str(tmp_path / "a")],
        ["simulate", "--scenario", "case1", "--controller", kind_, "--out", str(tmp_path / "a")],
        ["pareto", "--scenario", "case1", "--methods", kind_, "--out", str(tmp_path / "b")],
        ["inspect", "--scenario", str(scenario)],
        ["reproduce", "--quick", "--set", f"controller.kind={kind_}", "--out", str(tmp_path / "c")],
        ["optimal", "--scenario", str(scenario), "--out", str(tmp_path / "d")],
    ]
    for argv in commands:
        assert cli_run(argv) == 2, argv
        err = capsys.readouterr().err
        (line,) = err.splitlines()
        assert f"controller.kind: got {kind_!r}" in line or f"methods: got {kind_!r}" in line
        assert "--allow-import" in line and "Traceback" not in err
    assert not marker.exists()
    # In a fresh process, as a user runs it: refused, then allowed.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(TESTS)])}
    argv = [
        sys.executable,
        "-m",
        "drake_constrained",
        "simulate",
        "--scenario",
        str(scenario),
        "--quiet",
        "--no-plots",
        "--out",
        str(tmp_path / "run"),
    ]
    refused = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=300)
    assert refused.returncode == 2 and "--allow-import" in refused.stderr
    assert not marker.exists()
    allowed = subprocess.run(
        [*argv, "--allow-import"], capture_output=True, text=True, env=env, timeout=300
    )
    assert allowed.returncode == 0, allowed.stderr
    assert marker.read_text() == "imported"
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["controller"] == kind_


@pytest.fixture
def installed(tmp_path, monkeypatch):
    """A controller installed as an entry point of drake_constrained.controllers
    (a distribution's metadata on sys.path, as pip leaves it)."""
    name = f"plugged_{os.getpid()}_{tmp_path.name}".replace("-", "_")
    (tmp_path / f"{name}.py").write_text(
        "from test_plugins import HoldStill\n\n\nclass Hold(HoldStill):\n    pass\n"
    )
    info = tmp_path / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        f"[drake_constrained.controllers]\nhold-still-{tmp_path.name} = {name}:Hold\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    yield f"hold-still-{tmp_path.name}", f"{name}:Hold"
    sys.modules.pop(name, None)


def test_an_installed_controller_needs_no_flag(installed, tmp_path, capsys):
    from drake_constrained.systems.controllers import installed_controllers

    entry, value = installed
    assert installed_controllers()[entry].value == value
    for kind_ in (entry, value):  # by its name, or by what it points to
        scenario = load_scenario("case1", {"controller.kind": kind_, "duration": 0.2})
        result = simulate(scenario=scenario)
        np.testing.assert_array_equal(result.theta, np.tile(result.theta[0], (21, 1)))
        sys.modules.pop(value.split(":")[0], None)
    out = tmp_path / "run"
    assert (
        cli_run(
            [
                "simulate",
                "--scenario",
                "case1",
                "--controller",
                entry,
                "--duration",
                "0.2",
                "--quiet",
                "--no-plots",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert json.loads((out / "summary.json").read_text())["controller"] == entry
    # An unknown plain name is still refused as before.
    with pytest.raises(SystemExit) as exit_:
        cli_run(
            ["simulate", "--scenario", "case1", "--controller", "hold-still", "--out", str(out)]
        )
    assert exit_.value.code == 2
    assert "installed controller's name" in capsys.readouterr().err
