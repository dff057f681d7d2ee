"""``inspect --meshcat``: Drake's JointSliders driven headless (Meshcat.SetSliderValue)
to a known configuration give the values ``inspect --json`` prints there."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.geometry import Meshcat

from drake_constrained.cli import run
from drake_constrained.maths.inspection import limit_margins
from drake_constrained.scenario import load_scenario
from drake_constrained.systems.inspect_view import (
    SLIDER_STEP,
    InspectView,
    report_line,
    value_slider_name,
)
from fault_injection import fault_env


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def _inspect_json(argv, capsys) -> dict:
    code = run(["inspect", "--json", *argv])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


@pytest.mark.parametrize(
    "scenario, q",
    [
        ("case1", [0.2, -0.4, 1.3, 0.9, -0.8, 0.6, 0.3]),
        ("panda_surgery", [0.1, 0.2, -0.1, -1.9, 0.1, 2.0, 0.5]),
    ],
)
def test_the_sliders_at_a_configuration_give_inspect_jsons_values(meshcat, capsys, scenario, q):
    s = load_scenario(scenario)
    view = InspectView(s.robot, s.constraint, s.q0, meshcat=meshcat)
    first = view.update(force=True)
    np.testing.assert_allclose(first["q"], s.q0, atol=SLIDER_STEP / 2)
    for name, value in zip(s.robot.joint_names, q, strict=True):
        meshcat.SetSliderValue(name, value)
    values = view.update()
    assert values is not None
    np.testing.assert_allclose(values["q"], q, atol=1e-12)  # on the sliders' grid
    assert view.update() is None  # nothing moved since
    reference = _inspect_json(
        ["--scenario", scenario, "--q=" + ",".join(repr(v) for v in values["q"])], capsys
    )
    assert values["w_k"] == pytest.approx(reference["w_k"], rel=1e-12, abs=1e-15)
    assert values["w_r"] == pytest.approx(reference["w_r"], rel=1e-12)
    np.testing.assert_allclose(values["f"], reference["f"], rtol=1e-12, atol=1e-15)
    # The margins against the limits, computed here from the arm's.
    arm = view.arm
    expected = np.minimum(np.array(q) - arm.q_lower, arm.q_upper - np.array(q))
    np.testing.assert_allclose(values["margins"], expected, atol=1e-12)
    np.testing.assert_allclose(limit_margins(q, arm.q_lower, arm.q_upper), expected)
    # In the view: the control panel's value sliders, the constraint point.
    assert meshcat.GetSliderValue(value_slider_name("w_r [cm^3]")) == pytest.approx(
        1e6 * values["w_r"], abs=0.01
    )
    assert meshcat.GetSliderValue(
        value_slider_name(f"margin {s.robot.joint_names[0]} [rad]")
    ) == pytest.approx(expected[0], abs=1e-4)
    for path in (
        "/drake/robot",
        "/constraint/point",
        "/inspect/end_effector/x",
        "/ellipsoid/axes/shape",
        "/joint_limits/joint_0/level_0",
    ):
        assert meshcat.HasPath(path), path
    line = report_line(values, s.robot.joint_names)
    assert f"w_r = {values['w_r']:.4e} m^3" in line and values["nearest_limit"] in line
    assert values["nearest_limit"] == s.robot.joint_names[int(np.argmin(expected))]


def test_inspect_meshcat_command_prints_the_values_and_ends(capsys):
    code = run(["inspect", "--meshcat-wait", "0.2", "--q=0.1,-0.5,1.5,0.8,-1,0.7,0.1"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "Meshcat: http://" in err
    reference = _inspect_json(["--q=0.1,-0.5,1.5,0.8,-1,0.7,0.1"], capsys)
    assert f"w_r = {reference['w_r']:.4e} m^3" in out.splitlines()[0]


def test_inspect_meshcat_wait_must_be_seconds(capsys):
    with pytest.raises(SystemExit) as exit_info:
        run(["inspect", "--meshcat-wait", "soon"])
    assert exit_info.value.code == 2
    assert "--meshcat-wait" in capsys.readouterr().err


def test_ctrl_c_ends_inspect_meshcat():
    import os
    import signal
    import subprocess
    import sys
    import time

    process = subprocess.Popen(
        [sys.executable, "-m", "drake_constrained", "inspect", "--meshcat"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # Ctrl-C as Python's default even from a background job (it inherits SIGINT
        # ignored: the hang of 2026-12-24's CI runs started with `nohup ... &`);
        # faulthandler prints every thread's stack on SIGABRT: what a hang was doing.
        env={**os.environ, **fault_env(ctrl_c=True), "PYTHONFAULTHANDLER": "1"},
    )
    try:
        deadline = time.monotonic() + 120
        for line in process.stderr:  # wait until the view is up
            if "Meshcat: http://" in line or time.monotonic() > deadline:
                break
        first = process.stdout.readline()  # the values at the start
        process.send_signal(signal.SIGINT)
        try:
            out, err = process.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            # Seen once in CI (2026-12-24), never reproduced: keep where it hung.
            process.send_signal(signal.SIGABRT)
            _, stacks = process.communicate(timeout=30)
            raise AssertionError(f"no end 60 s after SIGINT; its threads:\n{stacks}") from None
    finally:
        if process.poll() is None:
            process.kill()
    assert "w_k = " in first
    assert process.returncode == 0, err
    assert "stopped" in err
