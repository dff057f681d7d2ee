"""Figures 5 and 6: the grids (``maps``), the plots and ``drake-constrained maps``."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.image import imread

from drake_constrained.cli import run
from drake_constrained.errors import ValidationError
from drake_constrained.maths.index_maps import index_map, joint_grid, paper_maps
from drake_constrained.maths.indices import w_r
from drake_constrained.maths.inspection import anchored_constraint

W_K_PEAK = 1.64e-4  # [m^3]


@pytest.fixture(scope="module")
def maps(kin):
    return paper_maps(kin, resolution=41)


def test_grids_span_the_joint_limits(arm, maps):
    fig5, fig6 = maps
    for m, (jx, jy) in ((fig5, (2, 3)), (fig6, (5, 6))):
        assert (m.x_joint, m.y_joint) == (jx, jy)
        assert m.values.shape == (41, 41)
        for axis, joint in ((m.x, jx), (m.y, jy)):
            assert axis[0] == arm.q_lower[joint - 1]
            assert axis[-1] == arm.q_upper[joint - 1]


def test_fig5_w_k_depends_on_theta3_only_and_peaks_as_the_paper(maps):
    fig5, _ = maps
    # Rows are theta2, columns theta3: every theta2 row is the same curve.
    np.testing.assert_allclose(
        fig5.values, fig5.values[:1].repeat(41, axis=0), rtol=1e-8, atol=1e-13
    )
    curve = fig5.values[0]
    expected = W_K_PEAK * np.abs(np.sin(2 * fig5.y))
    np.testing.assert_allclose(curve, expected, rtol=5e-3, atol=1e-12)
    assert curve.max() == pytest.approx(W_K_PEAK, rel=0.01)  # a point near pi/4
    assert curve[20] < 1e-12  # theta3 = 0 is the middle of the grid


def test_fig6_w_r_holds_theta1_to_4_at_theta0(kin, q0, maps):
    _, fig6 = maps
    np.testing.assert_array_equal(fig6.q_ref, q0)
    constraint = anchored_constraint(kin, "plane", q0)
    for i, j in ((0, 0), (10, 30), (40, 17)):
        q = q0.copy()
        q[4], q[5] = fig6.x[i], fig6.y[j]
        assert fig6.values[i, j] == pytest.approx(w_r(kin.at(q), constraint), rel=1e-12)
    assert np.all(fig6.values > 0)
    # theta6 = 0 is a wrist singularity: the minimum lies on the theta6 ~ 0 row.
    _, j_min = np.unravel_index(np.argmin(fig6.values), fig6.values.shape)
    assert abs(fig6.y[j_min]) < 0.1
    assert 0.08 < fig6.values.max() < 0.12


def test_bad_grid_requests_are_rejected(kin):
    with pytest.raises(ValidationError, match="at least 2"):
        joint_grid(kin, 2, 1)
    with pytest.raises(ValidationError, match="w_k"):
        index_map(kin, "w_x", 2, 3, 5)
    with pytest.raises(ValidationError, match="Constraint"):
        index_map(kin, "w_r", 5, 6, 5)


def test_maps_command_writes_figures_and_data(tmp_path, capsys):
    out = tmp_path / "figures"
    assert run(["maps", "--out", str(out), "--resolution", "41"]) == 0
    stdout = capsys.readouterr().out
    assert "fig5_w_k.png" in stdout
    for stem in ("fig5_w_k", "fig6_w_r"):
        image = imread(out / f"{stem}.png")
        assert image.ndim == 3 and min(image.shape[:2]) > 300
        assert np.ptp(image[..., :3]) > 0.5  # not blank
    fig5 = np.load(out / "fig5_w_k.npz")
    assert set(fig5.files) == {"theta2", "theta3", "w_k", "q_ref"}
    assert fig5["w_k"].shape == (41, 41)
    assert fig5["w_k"].max() == pytest.approx(W_K_PEAK, rel=0.01)
    i_max = np.argmax(fig5["w_k"][0])
    assert min(abs(fig5["theta3"][i_max] - odd * math.pi / 4) for odd in (-3, -1, 1, 3)) < 0.1
    fig6 = np.load(out / "fig6_w_r.npz")
    assert set(fig6.files) == {"theta5", "theta6", "w_r", "q_ref"}
    assert fig6["w_r"].shape == (41, 41)


@pytest.mark.parametrize("resolution", ["1", "abc", "5000"])
def test_maps_command_rejects_a_bad_resolution(tmp_path, capsys, resolution):
    with pytest.raises(SystemExit) as exit_:
        run(["maps", "--out", str(tmp_path), "--resolution", resolution])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and resolution in err
    assert not list(tmp_path.iterdir())


def test_maps_command_refuses_a_file_as_out(tmp_path, capsys):
    target = tmp_path / "file.txt"
    target.write_text("x")
    assert run(["maps", "--out", str(target), "--resolution", "3"]) == 2
    err = capsys.readouterr().err
    assert "a folder" in err and "Traceback" not in err
