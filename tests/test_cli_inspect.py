"""``drake-constrained inspect``: the JSON contract, the text output, bad input."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drake_constrained.cli import run
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.maths.inspection import DESCRIPTION_KEYS, anchored_constraint
from drake_constrained.maths.robot import PAPER_THETA0

P_E_THETA0_MM = (966.4, -414.6, 602.1)


def run_cli(argv, capsys):
    """(exit code, stdout, stderr) of the CLI run in-process."""
    try:
        code = run(argv)
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def inspect_json(argv, capsys) -> dict:
    code, out, err = run_cli(["inspect", "--json", *argv], capsys)
    assert code == 0, err
    assert err == ""
    return json.loads(out)  # exactly one JSON document, or this raises


def test_json_at_theta0(kin, q0, capsys):
    info = inspect_json([], capsys)
    assert list(info) == list(DESCRIPTION_KEYS)
    assert set(info) == {
        "q",
        "p_e",
        "p_c",
        "w_k",
        "w_r",
        "grad_w_k",
        "grad_w_r",
        "constraint_jacobian",
        "ee_position_jacobian",
        "constraint_kind",
        "f",
    }
    assert info["q"] == list(PAPER_THETA0)
    assert info["f"] == [0.0]  # the plane is anchored at theta(0)
    np.testing.assert_allclose(np.array(info["p_e"]) * 1e3, P_E_THETA0_MM, atol=1.0)
    assert info["constraint_kind"] == "plane"
    assert np.array(info["constraint_jacobian"]).shape == (1, 4)
    assert np.array(info["ee_position_jacobian"]).shape == (3, 7)
    assert len(info["grad_w_k"]) == len(info["grad_w_r"]) == 7
    cfg = kin.at(q0)
    expected = evaluate_indices(cfg, anchored_constraint(kin, "plane"))
    np.testing.assert_allclose(info["p_c"], cfg.p_WC, atol=1e-12)
    np.testing.assert_allclose(info["ee_position_jacobian"], cfg.Jv_WE, atol=1e-12)
    assert info["w_r"] == pytest.approx(expected.w_r, rel=1e-12)
    assert info["w_k"] < 1e-12  # theta3 = pi/2 is a zero of w_k
    np.testing.assert_allclose(info["grad_w_r"], expected.grad_w_r, atol=1e-12)


@pytest.mark.parametrize(("kind", "m"), [("plane", 1), ("point", 3), ("body", 1)])
def test_json_constraint_kinds(capsys, kind, m):
    info = inspect_json(["--constraint", kind], capsys)
    assert info["constraint_kind"] == kind
    assert np.array(info["constraint_jacobian"]).shape == (m, 4)


def test_json_at_a_given_q(kin, capsys):
    q = [0.1, -0.4, 0.7, 1.2, 0.3, 0.5, -0.2]
    info = inspect_json(["--q", ",".join(map(str, q))], capsys)
    assert info["q"] == q
    np.testing.assert_allclose(info["p_e"], kin.at(np.array(q)).p_WE, atol=1e-12)
    # theta3 = 0.7: away from the zeros of w_k = peak |sin 2 theta3|.
    assert info["w_k"] == pytest.approx(1.6425e-4 * math.sin(1.4), rel=1e-3)


def test_negative_first_angle_with_equals_sign(capsys):
    info = inspect_json(["--q=-0.5,0,0.5,1,0,0.5,0"], capsys)
    assert info["q"][0] == -0.5


def test_text_output_states_units(capsys):
    code, out, err = run_cli(["inspect"], capsys)
    assert code == 0 and err == ""
    for unit in ("[rad]", "[mm]", "[m^3]", "[m^3/rad]", "[m/rad]"):
        assert unit in out
    assert "966.4, -414.6, 602.1" in out
    assert "plane" in out


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--q", "0,0,0"], "exactly 7"),
        (["--q", "0,0,0,0,0,0,0,0"], "exactly 7"),
        (["--q", "0,a,0,0,0,0,0"], "'a'"),
        (["--q", "0,,0,0,0,0,0"], "not a number"),
        (["--q", "nan,0,0,0,0,0,0"], "finite"),
        (["--q", "0,0,inf,0,0,0,0"], "finite"),
        (["--q", "0,1.5,0,0,0,0,0"], "1.04"),  # theta2's upper limit
        (["--q", "0,0,0,-0.2,0,0,0"], "-0.05"),  # theta4's lower limit
        (["--q=-2,0,0,0,0,0,0"], "-1.7"),
        (["--constraint", "wall"], "wall"),
        (["--q"], "expected one argument"),
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, argv, named):
    code, out, err = run_cli(["inspect", "--json", *argv], capsys)
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
    assert named in err
    assert "np.float64" not in err


def test_out_of_range_names_the_joint_and_its_limits(capsys):
    _, _, err = run_cli(["inspect", "--q", "0,0,3.1,0,0,0,0"], capsys)
    assert "q[3] (right_e0)" in err
    assert "[-3.02, 3.02] rad" in err
    assert "got 3.1" in err


def _console_script() -> str:
    script = Path(sys.executable).parent / "drake-constrained"
    if script.is_file():
        return str(script)
    found = shutil.which("drake-constrained")
    if found is None:
        pytest.fail("the drake-constrained console script is not installed")
    return found


def test_console_script_json_and_bad_input():
    script = _console_script()
    done = subprocess.run(
        [script, "inspect", "--json"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    info = json.loads(done.stdout)
    np.testing.assert_allclose(np.array(info["p_e"]) * 1e3, P_E_THETA0_MM, atol=1.0)
    bad = subprocess.run(
        [script, "inspect", "--q", "0,5,0,0,0,0,0"], capture_output=True, text=True, timeout=120
    )
    assert bad.returncode == 2
    assert bad.stdout == ""
    assert len(bad.stderr.strip().splitlines()) == 1
    assert "Traceback" not in bad.stderr
    assert "1.04" in bad.stderr
