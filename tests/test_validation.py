"""Bad input is refused at the boundary: before any simulation, one line, exit code 2.

Every case runs twice: through the CLI in-process (``cli.run``: exit code 2, exactly
one stderr line naming the field and the value, no traceback, nothing written) and
through the Python API (:func:`load_scenario`, which also runs
:func:`check_scenario`), which raises :class:`ValidationError` with the same message.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from drake_constrained.cli import run
from drake_constrained.errors import DrakeConstrainedError, ValidationError
from drake_constrained.maths.constraint import adjoint
from drake_constrained.maths.kinematics import Kinematics, body_jacobian
from drake_constrained.maths.robot import PAPER_THETA0, load_arm
from drake_constrained.scenario import check_scenario, load_scenario
from drake_constrained.scenario_data import Scenario, to_dict
from drake_constrained.simulation import simulate

PREFIX = "drake-constrained simulate: error: "


def base_data() -> dict:
    """A valid, short scenario as plain data (the paper's Baxter arm and theta(0))."""
    data = to_dict(Scenario())
    data.update(name="bad", duration=0.05)
    return data


def with_value(path: str, value) -> dict:
    """base_data() with the dotted ``path`` set to ``value`` (list indices allowed)."""
    data = base_data()
    node = data
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    for key in keys[:-1]:
        node = node[key]
    node[keys[-1]] = value
    return data


def write(tmp_path: Path, content) -> Path:
    """A scenario file in tmp_path: ``content`` is data (dumped as YAML) or raw text."""
    path = tmp_path / "bad.yaml"
    text = content if isinstance(content, str) else yaml.safe_dump(content)
    path.write_text(text)
    return path


def run_cli(argv, capsys) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of the CLI run in-process."""
    try:
        code = run(argv)
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def simulate_argv(scenario: Path | str, out: Path, *extra: str) -> list[str]:
    return [
        "simulate",
        "--scenario",
        str(scenario),
        "--out",
        str(out),
        "--no-plots",
        "--quiet",
        *extra,
    ]


def assert_refused(argv, capsys, out: Path, field: str, value_text: str) -> str:
    """The CLI's refusal; returns the message after the command prefix."""
    code, stdout, err = run_cli(argv, capsys)
    assert code == 2, (stdout, err)
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert field in lines[0] and value_text in lines[0], lines[0]
    assert not out.exists(), "something was simulated or written"
    assert stdout == ""
    return lines[0].removeprefix(PREFIX)


# (id, file content: data or raw YAML text, field named, text of the value shown)
FILE_CASES = [
    ("unknown-key", {**base_data(), "durration": 3.0}, "durration", "3.0"),
    ("unknown-nested-key", with_value("controller.alpah", 0.3), "controller.alpah", "0.3"),
    ("string-for-number", with_value("period", "fast"), "period", "'fast'"),
    ("bool-for-number", with_value("controller.alpha", True), "controller.alpha", "True"),
    (
        "bool-for-integer",
        with_value("controller.kink_branch", False),
        "controller.kink_branch",
        "False",
    ),
    (
        "float-for-integer",
        with_value("controller.kink_branch", 1.5),
        "controller.kink_branch",
        "1.5",
    ),
    ("nan", "duration: .nan\n", "duration", "nan"),
    ("infinity", "controller:\n  delta: .inf\n", "controller.delta", "inf"),
    ("section-not-mapping", with_value("controller", 3), "controller", "3"),
    ("scalar-for-list", with_value("trajectory.amplitude", 0.1), "trajectory.amplitude", "0.1"),
    ("list-too-short", with_value("controller.K_p", [1.0, 2.0]), "controller.K_p", "[1.0, 2.0]"),
    ("nested-list-in-q0", with_value("q0", [0.0, [1.0], 0, 0, 0, 0, 0]), "q0[1]", "[1.0]"),
    (
        "string-in-H",
        with_value("constraint.H", [[1, "x", 0, 0, 0, 0]]),
        "constraint.H[0][1]",
        "'x'",
    ),
    ("alpha-above-1", with_value("controller.alpha", 1.5), "controller.alpha", "1.5"),
    ("alpha-below-0", with_value("controller.alpha", -0.1), "controller.alpha", "-0.1"),
    ("period-zero", with_value("period", 0.0), "period", "0.0"),
    ("period-negative", with_value("period", -0.01), "period", "-0.01"),
    ("duration-zero", with_value("duration", 0), "duration", "0.0"),
    ("delta-zero", with_value("controller.delta", 0.0), "controller.delta", "0.0"),
    ("delta-negative", with_value("controller.delta", -1e-3), "controller.delta", "-0.001"),
    (
        "velocity-bound-zero",
        with_value("controller.velocity_bound", 0.0),
        "controller.velocity_bound",
        "0.0",
    ),
    ("unknown-controller", with_value("controller.kind", "lqr"), "controller.kind", "'lqr'"),
    ("unknown-constraint-kind", with_value("constraint.kind", "line"), "constraint.kind", "'line'"),
    ("q0-too-short", with_value("q0", [0.0] * 6), "q0", "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"),
    ("q0-too-long", with_value("q0", [0.0] * 8), "q0", "[0.0,"),
    ("q0-above-limit", with_value("q0", [2.0, *PAPER_THETA0[1:]]), "q0[1] (right_s0)", "2.0"),
    (
        "q0-below-limit",
        with_value("q0", [*PAPER_THETA0[:3], -0.5, *PAPER_THETA0[4:]]),
        "q0[4] (right_e1)",
        "-0.5",
    ),
    (
        "missing-model",
        with_value("robot.model", "no_such_arm.urdf"),
        "robot.model",
        "'no_such_arm.urdf'",
    ),
    (
        "unknown-end-effector-frame",
        with_value("robot.end_effector_frame", "right_claw"),
        "robot.end_effector_frame",
        "'right_claw'",
    ),
    (
        "unknown-base-frame",
        with_value("robot.base_frame", "pedestal"),
        "robot.base_frame",
        "'pedestal'",
    ),
    (
        "unknown-joint",
        with_value("robot.joint_names.3", "right_e9"),
        "robot.joint_names[4]",
        "'right_e9'",
    ),
    (
        "constraint-joint-out-of-range",
        with_value("robot.constraint_joint", 9),
        "robot.constraint_joint",
        "9",
    ),
    (
        "robot-field-missing",
        {**base_data(), "robot": {"model": "baxter_right_arm.urdf"}},
        "robot.joint_names",
        "nothing",
    ),
    (
        "H-flat-list-wrong-width",
        with_value("constraint.H", [1, 0, 0, 0, 0]),
        "constraint.H",
        "[1, 0, 0, 0, 0]",
    ),
    (
        "H-rows-wrong-width",
        with_value("constraint.H", [[1, 0, 0, 0, 0]]),
        "constraint.H[0]",
        "[1.0, 0.0, 0.0, 0.0, 0.0]",
    ),
    (
        "H-ragged",
        {
            **with_value("constraint.H", [[1, 0, 0, 0, 0, 0], [0, 1, 0]]),
            "constraint": {"kind": "point", "H": [[1, 0, 0, 0, 0, 0], [0, 1, 0]]},
        },
        "constraint.H[1]",
        "[0.0, 1.0, 0.0]",
    ),
    ("H-empty", with_value("constraint.H", []), "constraint.H", "[]"),
    (
        "H-dependent-rows",
        {
            **base_data(),
            "constraint": {"kind": "point", "H": [[1, 0, 0, 0, 0, 0], [2, 0, 0, 0, 0, 0]]},
        },
        "constraint.H",
        "linearly independent rows",
    ),
    (
        "H-angular-for-plane",
        with_value("constraint.H", [[0, 0, 0, 1, 0, 0]]),
        "constraint.H",
        "no angular part",
    ),
    (
        "H-two-rows-for-plane",
        with_value("constraint.H", [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]]),
        "constraint.H",
        "one row for the plane kind",
    ),
    (
        "H-more-rows-than-k",
        {**base_data(), "constraint": {"kind": "body", "H": np.eye(6)[:5].tolist()}},
        "constraint.H",
        "at most k = 4",
    ),
    (
        "dynamic-step-not-divisor",
        {
            **with_value("internal_loop.kind", "dynamic"),
            "internal_loop": {"kind": "dynamic", "time_step": 0.003},
        },
        "internal_loop.time_step",
        "0.003",
    ),
    ("empty-file", "", "scenario", "empty"),
    ("comments-only", "# nothing here\n", "scenario", "empty"),
    ("list-not-mapping", "- period: 0.01\n", "scenario", "a YAML mapping"),
    ("scalar-not-mapping", "42\n", "scenario", "a YAML mapping"),
    ("yaml-syntax-error", "period: [0.01\n", "scenario", "valid YAML"),
]


@pytest.mark.parametrize(
    "content, field, value_text",
    [case[1:] for case in FILE_CASES],
    ids=[case[0] for case in FILE_CASES],
)
def test_bad_scenario_file(tmp_path, capsys, content, field, value_text):
    path = write(tmp_path, content)
    out = tmp_path / "out"
    message = assert_refused(simulate_argv(path, out), capsys, out, field, value_text)
    with pytest.raises(ValidationError, match=re.escape(field)) as caught:
        load_scenario(path)
    assert str(caught.value) == message  # the same line, minus the command prefix
    assert caught.value.field == field
    assert isinstance(caught.value, DrakeConstrainedError)


def test_valid_base_scenario_runs(tmp_path, capsys):
    """The control: the file every case above spoils is accepted and simulated."""
    path = write(tmp_path, base_data())
    out = tmp_path / "out"
    code, _, err = run_cli(simulate_argv(path, out), capsys)
    assert code == 0, err
    assert (out / "summary.json").is_file()
    load_scenario(path)


def test_not_utf8(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_bytes(b"name: \xff\xfe\n")
    out = tmp_path / "out"
    assert_refused(simulate_argv(path, out), capsys, out, "scenario", str(path))
    with pytest.raises(ValidationError, match="UTF-8"):
        load_scenario(path)


def test_missing_scenario_file(tmp_path, capsys):
    path = tmp_path / "nowhere.yaml"
    out = tmp_path / "out"
    assert_refused(simulate_argv(path, out), capsys, out, "scenario", str(path))
    with pytest.raises(ValidationError, match="an existing scenario file"):
        load_scenario(path)


def test_constraint_the_arm_cannot_move_against(tmp_path, capsys, arm):
    """A body-kind H row in the left null space of Phi J_k^B at q0: A(q0) = 0."""
    cfg = Kinematics(arm).at(np.array(PAPER_THETA0))
    M = (
        adjoint(np.eye(3), np.array(arm.spec.constraint_offset))
        @ body_jacobian(cfg, "K")[:, : arm.k]
    )
    U, _, _ = np.linalg.svd(M)
    h = U[:, -1]  # orthogonal to range(M): H V_c^B = 0 whatever theta_dot
    assert np.abs(h @ M).max() < 1e-12
    data = {**base_data(), "constraint": {"kind": "body", "H": [h.tolist()]}}
    path = write(tmp_path, data)
    out = tmp_path / "out"
    assert_refused(simulate_argv(path, out), capsys, out, "constraint.H", "rank 0 < m = 1")
    with pytest.raises(ValidationError, match=r"A\(q0\) has rank 0"):
        load_scenario(path)


# CLI options: (id, extra argv, field named, value text)
OPTION_CASES = [
    ("alpha-flag-out-of-range", ["--controller", "sqp", "--alpha", "2"], "controller.alpha", "2.0"),
    ("alpha-flag-not-a-number", ["--alpha", "half"], "--alpha", "'half'"),
    ("duration-flag-zero", ["--duration", "0"], "duration", "0.0"),
    ("duration-flag-negative", ["--duration", "-1"], "duration", "-1.0"),
    ("duration-flag-infinite", ["--duration", "inf"], "duration", "inf"),
    ("set-delta-zero", ["--set", "controller.delta=0"], "controller.delta", "0"),
    ("set-period-negative", ["--set", "period=-0.01"], "period", "-0.01"),
    (
        "set-bool-for-number",
        ["--set", "controller.velocity_bound=yes"],
        "controller.velocity_bound",
        "True",
    ),
    ("set-unknown-key", ["--set", "controller.gain=3"], "controller.gain", "3"),
    ("set-not-a-section", ["--set", "period.x=3"], "period.x", "3"),
    ("set-without-equals", ["--set", "controller.alpha"], "--set", "'controller.alpha'"),
    ("set-q0-wrong-length", ["--set", "q0=[0, 0, 0]"], "q0", "[0.0, 0.0, 0.0]"),
    ("set-q0-outside-limits", ["--set", "q0=[0, 0, 0, 0, 0, 0, 4]"], "q0[7] (right_w2)", "4.0"),
    (
        "set-H-wrong-width",
        ["--set", "constraint.H=[[1, 0, 0]]"],
        "constraint.H[0]",
        "[1.0, 0.0, 0.0]",
    ),
    ("set-model-missing", ["--set", "robot.model=gone.urdf"], "robot.model", "'gone.urdf'"),
    ("unknown-controller-flag", ["--controller", "lqr"], "--controller", "'lqr'"),
    ("table2-out-of-range", ["--table2", "5"], "--table2", "5"),
    # The kind's own settings narrow a key: the MPC solves a horizon program.
    (
        "mpc-solver-not-a-horizon-solver",
        ["--controller", "mpc", "--set", "controller.solver=sqp-daqp"],
        "controller.solver",
        "'sqp-daqp'",
    ),
]


@pytest.mark.parametrize(
    "extra, field, value_text",
    [case[1:] for case in OPTION_CASES],
    ids=[case[0] for case in OPTION_CASES],
)
def test_bad_cli_option(tmp_path, capsys, extra, field, value_text):
    out = tmp_path / "out"
    assert_refused(simulate_argv("case1", out, *extra), capsys, out, field, value_text)


def test_out_is_a_file(tmp_path, capsys):
    out = tmp_path / "taken"
    out.write_text("not a folder")
    code, _, err = run_cli(simulate_argv("case1", out, "--duration", "0.05"), capsys)
    assert code == 2
    assert err.splitlines() == [f"{PREFIX}--out: got {str(out)!r}; a folder, not a file"]
    assert out.read_text() == "not a folder"


def test_python_scenario_is_checked_like_a_file():
    """A Scenario built in Python skips from_dict; check_scenario does the same checks."""
    with pytest.raises(ValidationError, match=r"^controller.delta: got -1.0; "):
        check_scenario(
            dataclasses.replace(
                Scenario(), controller=dataclasses.replace(Scenario().controller, delta=-1.0)
            )
        )
    with pytest.raises(ValidationError, match=r"^period: got 'fast'; a number"):
        check_scenario(dataclasses.replace(Scenario(), period="fast"))


def test_simulate_api_refuses_q0_outside_limits_with_the_same_message():
    bad = dataclasses.replace(Scenario(duration=0.05), q0=(0, 0, 0, 0, 0, 0, 4.0))
    with pytest.raises(ValidationError) as from_check:
        check_scenario(bad)
    with pytest.raises(ValidationError) as from_simulate:
        simulate(scenario=bad)
    assert str(from_check.value) == str(from_simulate.value)
    assert str(from_check.value).startswith("q0[7] (right_w2): got 4.0; the joint limits")


def test_check_scenario_returns_the_loaded_arm():
    arm = check_scenario(Scenario())
    reference = load_arm()
    np.testing.assert_array_equal(arm.q_lower, reference.q_lower)
    assert arm.plant.is_finalized()
    assert math.isclose(arm.q_upper[0], reference.q_upper[0])


def test_every_shipped_scenario_passes_every_check():
    for path in sorted(Path(__file__).resolve().parents[1].glob("sims/*.yaml")):
        check_scenario(load_scenario(path))
