"""What the controller sees, drawn (systems/debug_view.py): the tube, the ellipsoid of
J_rp, the joints coloured by their distance to a limit and the indices' chart, in
the HTML replay as headless Chromium shows it, checked in the page's three.js scene
against independent computations, and hidden by their control-panel toggles."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Meshcat

from drake_constrained.maths.indices import constrained_jacobian
from drake_constrained.meshcat_replay import save_replay
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import build_diagram
from drake_constrained.systems.controllers import ControlProblem
from drake_constrained.systems.debug_view import (
    DEBUG_PATHS,
    ELLIPSOID_SCALE,
    LEVELS,
    level_of,
)
from test_visualization import ARTIFACTS, DevTools, require_chromium, screenshot

#: The replay's time the geometry is checked at [s] (a drawing sample).
AT = 1.0

# Each drawn item's pose and size in the scene (in W: the viewer's z-up root undone),
# and which colour level of each joint is visible.
GEOMETRY = """(() => {
  const tree = viewer.scene_tree, inv = viewer.scene.matrixWorld.clone().invert();
  const world = (path) => {
    const o = tree.find(path).object; o.updateWorldMatrix(true, false);
    return inv.clone().multiply(o.matrixWorld).elements; };
  const box = tree.find(['tube', 'box', '<object>']).object;
  const joints = [];
  for (let i = 0; ; i++) {
    const node = tree.find(['joint_limits', 'joint_' + i]);
    if (!node.object.children.length) break;
    const visible = [];
    for (let l = 0; l < LEVELS; l++)
      if (tree.find(['joint_limits', 'joint_' + i, 'level_' + l]).object.visible)
        visible.push(l);
    joints.push({matrix: world(['joint_limits', 'joint_' + i]), visible: visible});
  }
  const chart = tree.find(['indices', 'w_r']).object.children.filter(c => c.visible);
  return {tube: world(['tube', 'box']), box: box.children.length ?
            box.children[0].geometry.parameters : box.geometry.parameters,
          ellipsoid: world(['ellipsoid', 'axes', 'shape']), joints: joints,
          chart_visible: chart.length,
          chart_total: tree.find(['indices', 'w_r']).object.children.length};
})()""".replace("LEVELS", str(LEVELS))

TOGGLE_OFF = """(() => {
  const names = NAMES, out = {};
  for (const n of names) {
    const node = viewer.scene_tree.find([n]);
    node.vis_controller.setValue(false);  // what a click on its checkbox does
    out[n] = node.object.visible;
  }
  viewer.set_dirty(); viewer.render();
  return out;
})()""".replace("NAMES", json.dumps([p.strip("/") for p in DEBUG_PATHS]))


def _matrix(elements) -> np.ndarray:
    return np.array(elements, dtype=float).reshape(4, 4).T  # three.js: column-major


def yellow_pixels(image: np.ndarray) -> int:
    """Pixels of the translucent yellow ellipsoid (and the w_k chart line)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return int(np.count_nonzero((r > 0.55) & (g > 0.5) & (r - b > 0.3) & (g - b > 0.3)))


def test_replay_draws_the_tube_the_ellipsoid_and_the_limits_and_toggles_hide_them(arm):
    executable = require_chromium()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario("case1", {"duration": 2.0, "controller.kind": "sqp"})
    html = ARTIFACTS / "debug_replay.html"
    result = save_replay(scenario, html, arm=arm, meshcat=Meshcat())
    profile = Path(tempfile.mkdtemp(prefix="chromium-", dir=ARTIFACTS))
    devtools = DevTools(executable, profile)
    try:
        image, info, png = screenshot(devtools, html, AT, GEOMETRY)
        hidden, hidden_info, hidden_png = screenshot(devtools, html, AT, TOGGLE_OFF)
    finally:
        devtools.close()
        shutil.rmtree(profile, ignore_errors=True)
    (ARTIFACTS / "debug_replay.png").write_bytes(png)
    (ARTIFACTS / "debug_replay_hidden.png").write_bytes(hidden_png)
    drawn = info["probe"]
    i = int(np.argmin(np.abs(result.t - AT)))
    assert result.t[i] == pytest.approx(AT)
    theta = result.theta[i]
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    cfg = problem.kinematics.at(theta)

    # The tube: a cube of side 2 delta around p_d(t).
    np.testing.assert_allclose(_matrix(drawn["tube"])[:3, 3], result.p_d[i], atol=1e-6)
    side = 2 * scenario.controller.delta
    assert [drawn["box"][k] for k in ("width", "height", "depth")] == pytest.approx([side] * 3)

    # The ellipsoid: centred at p_e, M M^T = scale^2 J_rp J_rp^T (its axes and radii,
    # whatever the signs of the axes), against J J^T's eigen-decomposition.
    M = _matrix(drawn["ellipsoid"])
    np.testing.assert_allclose(M[:3, 3], cfg.p_WE, atol=1e-6)
    J = constrained_jacobian(cfg, problem.constraint).J_rp
    JJ = J @ J.T
    np.testing.assert_allclose(M[:3, :3] @ M[:3, :3].T, ELLIPSOID_SCALE**2 * JJ, atol=1e-6)
    radii = np.sort(np.linalg.norm(M[:3, :3], axis=0))
    np.testing.assert_allclose(radii, ELLIPSOID_SCALE * np.sqrt(np.linalg.eigvalsh(JJ)), rtol=1e-5)

    # The joints: a sphere on each axis, the one level of its distance to a limit.
    context = arm.plant.CreateDefaultContext()
    q = arm.plant.GetPositions(context)
    q[arm.q_indices] = theta
    arm.plant.SetPositions(context, q)
    half = 0.5 * (arm.q_upper - arm.q_lower)
    margin = np.minimum(theta - arm.q_lower, arm.q_upper - theta)
    expected_levels = np.minimum((LEVELS * (1 - margin / half)).astype(int), LEVELS - 1)
    assert len(drawn["joints"]) == arm.n
    for j, name in enumerate(arm.spec.joint_names):
        origin = (
            arm.plant.GetJointByName(name).frame_on_child().CalcPoseInWorld(context).translation()
        )
        np.testing.assert_allclose(_matrix(drawn["joints"][j]["matrix"])[:3, 3], origin, atol=1e-6)
        assert drawn["joints"][j]["visible"] == [int(expected_levels[j])], j
    assert list(level_of(1 - margin / half)) == list(expected_levels)
    # The chart has grown to t: segments of later samples are still hidden.
    assert 0 < drawn["chart_visible"] < drawn["chart_total"]

    # The toggles: each hides its item, and the yellow ellipsoid leaves the picture.
    assert hidden_info["probe"] == {p.strip("/"): False for p in DEBUG_PATHS}
    before, after = yellow_pixels(image), yellow_pixels(hidden)
    (ARTIFACTS / "debug_pixel_counts.json").write_text(
        json.dumps({"yellow": before, "yellow_hidden": after})
    )
    assert before > 500 and after < 0.1 * before, (before, after)


def test_the_drawings_are_built_for_every_controller_and_kind(arm):
    from drake_constrained.systems.visualization import add_meshcat

    meshcat = Meshcat()
    for kind, constraint in (("kinematic", "plane"), ("qp", "point"), ("sqp", "body")):
        scenario = load_scenario(
            "case1",
            {
                "duration": 0.5,
                "controller.kind": kind,
                "constraint.kind": constraint,
                "constraint.H": None,
            },
        )
        view = add_meshcat(meshcat)
        built = build_diagram(scenario, arm=arm, extras=[view])
        built.diagram.ForcedPublish(built.diagram.CreateDefaultContext())
        assert meshcat.HasPath("/tube/box") == (kind != "kinematic")
        for path in ("/ellipsoid/axes/shape", "/joint_limits/joint_6/level_0", "/indices/axes"):
            assert meshcat.HasPath(path), (kind, path)
