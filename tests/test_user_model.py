"""Robot descriptions as users get them (tests/user_model.py): package:// URLs to a
package whose name differs from its package.xml's, COLLADA meshes, meshes Drake
cannot show, many joints besides the arm's. Every command works, every replaced
mesh is named once, and the kinematics are the built-in model's.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml
from pydrake.geometry import SceneGraph
from pydrake.multibody.plant import MultibodyPlant

from drake_constrained.cli import run
from drake_constrained.errors import ValidationError
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import MODELS_DIR, PAPER_THETA0, load_arm
from drake_constrained.model_files import prepare_model
from drake_constrained.scenario_data import from_dict
from user_model import DECLARED, PACKAGE, RED_LINKS, user_scenario, write_user_model

#: The files write_user_model makes Drake unable to use: three COLLADA collision
#: meshes, an STL visual and a missing visual.
BAD_FILES = 5


def load_with_scene_graph(spec):
    """(arm, scene graph): the arm in a plant registered with a SceneGraph, so that
    geometry is resolved (where "refers to unknown package" stopped the Meshcat
    view). The caller keeps the scene graph alive as long as the plant."""
    scene_graph = SceneGraph()
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    return load_arm(spec, plant=plant), scene_graph


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@pytest.fixture
def warned():
    """The messages of the package's logger during the test (read from its own
    handler: the CLI stops it propagating to the root, where caplog listens)."""
    handler = _Collect()
    logger = logging.getLogger("drake_constrained")
    logger.addHandler(handler)
    yield handler.messages
    logger.removeHandler(handler)


def test_a_package_folder_next_to_the_model_is_used_as_is(tmp_path):
    model = write_user_model(tmp_path)
    source = prepare_model(model, None, model.parent / "package.xml")
    # The URDF says robot_description; the folder's package.xml says otherwise.
    assert source.packages == {PACKAGE: (tmp_path / PACKAGE).resolve()}
    assert DECLARED not in source.packages
    # The valid COLLADA visuals are kept, the rest replaced or left out.
    assert len(source.notes) == BAD_FILES
    assert not any(f"{link}.dae" in note for link in RED_LINKS for note in source.notes)


def test_the_model_loads_with_geometry_and_keeps_the_kinematics(tmp_path, warned):
    spec = from_dict(user_scenario(write_user_model(tmp_path))).robot
    arm, scene_graph = load_with_scene_graph(spec)
    messages = list(warned)
    # One line per file Drake cannot use, naming it; a second load says nothing.
    assert len(messages) == BAD_FILES
    for name in (
        "right_lower_shoulder.stl",
        "missing_wrist.dae",
        *(f"{link}_collision.dae" for link in RED_LINKS),
    ):
        assert sum(name in m for m in messages) == 1, messages
    load_with_scene_graph(spec)
    assert len(warned) == BAD_FILES
    # Five joints besides the arm's (head, left stub, two fingers), at defaults.
    assert arm.plant.num_positions() == arm.n + 5
    assert arm.plant.geometry_source_is_registered()
    # The kinematics are the built-in model's, computed through another plant.
    built_in = Kinematics(load_arm())
    user = Kinematics(arm)
    for q in (np.array(PAPER_THETA0), np.array(PAPER_THETA0) + 0.3):
        a, b = built_in.at(q), user.at(q)
        np.testing.assert_allclose(b.p_WE, a.p_WE, atol=1e-12)
        np.testing.assert_allclose(b.Jv_WE, a.Jv_WE, atol=1e-12)
        np.testing.assert_allclose(b.p_WC, a.p_WC, atol=1e-12)


def test_robot_packages_names_a_package_kept_elsewhere(tmp_path, warned):
    model = write_user_model(tmp_path, vendor=True)
    # Nothing next to models/robot.urdf serves as the package: every mesh of it is
    # replaced or left out, each line saying where to name the package.
    load_with_scene_graph(from_dict(user_scenario(model)).robot)
    missing = [m for m in warned if "robot.packages" in m]
    assert len(missing) == BAD_FILES + len(RED_LINKS)  # and the COLLADA visuals
    packages = {PACKAGE: f"../vendor/{PACKAGE}_v2"}
    spec = from_dict(user_scenario(model, packages)).robot
    assert spec.packages == packages
    source = prepare_model(model, spec.packages, None)
    assert source.packages[PACKAGE] == (tmp_path / "vendor" / f"{PACKAGE}_v2").resolve()
    assert len(source.notes) == BAD_FILES
    assert not any("robot.packages" in note for note in source.notes)
    load_with_scene_graph(spec)


def test_a_bad_package_folder_is_named(tmp_path):
    model = write_user_model(tmp_path, vendor=True)
    spec = from_dict(user_scenario(model, {PACKAGE: "no/such/folder"})).robot
    with pytest.raises(ValidationError, match=f"robot.packages.{PACKAGE}"):
        load_arm(spec)


@pytest.mark.parametrize("model", ["baxter_right_arm.urdf", "panda_arm.urdf"])
def test_models_that_need_nothing_are_parsed_as_they_are(model):
    source = prepare_model(MODELS_DIR / model, None, MODELS_DIR / "package.xml")
    assert source.text is None and source.notes == []


def test_every_command_works_with_such_a_model(tmp_path, capsys):
    model = write_user_model(tmp_path)
    scenario = tmp_path / "user.yaml"
    scenario.write_text(yaml.safe_dump(user_scenario(model, duration=0.3)))
    assert run(["inspect", "--scenario", str(scenario), "--json"]) == 0
    html = tmp_path / "replay.html"
    assert (
        run(
            [
                "simulate",
                "--scenario",
                str(scenario),
                "--out",
                str(tmp_path / "out"),
                "--no-plots",
                "--quiet",
                "--html",
                str(html),
                "--meshcat-wait",
                "0",
            ]
        )
        == 0
    )
    assert html.stat().st_size > 0
    # The dynamic loop registers its plant with a SceneGraph too.
    assert (
        run(
            [
                "simulate",
                "--scenario",
                str(scenario),
                "--out",
                str(tmp_path / "dyn"),
                "--no-plots",
                "--quiet",
                "--set",
                "internal_loop.kind=dynamic",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if ": warning: " in line]
    # One line per file, once per process, in the CLI's own format.
    assert len(lines) == BAD_FILES, err
    assert all(
        line.startswith("drake-constrained inspect: warning: robot.model: ") for line in lines
    ), lines


def test_the_stand_in_runs_from_the_link_origin_to_its_child_joints(tmp_path):
    from pydrake.math import RollPitchYaw

    from drake_constrained.model_files import STAND_IN_RADIUS, fix_geometry

    urdf = """<robot name="r">
      <link name="a"><visual><geometry><mesh filename="gone.dae"/></geometry>
        <material name="m"><color rgba="1 0 0 1"/></material></visual></link>
      <link name="b"/><link name="c"/>
      <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
        <origin xyz="0.1 0.2 -0.2"/><axis xyz="0 0 1"/></joint>
      <joint name="j2" type="revolute"><parent link="a"/><child link="c"/>
        <origin xyz="0.3 0.2 -0.2"/><axis xyz="0 0 1"/></joint></robot>"""
    text, notes = fix_geometry(urdf, tmp_path, {})
    assert len(notes) == 1 and "gone.dae" in notes[0] and "cylinder" in notes[0]
    visual = ET.fromstring(text).find("link/visual")
    tip = np.array([0.2, 0.2, -0.2])  # the mean of the two child joints
    origin = visual.find("origin")
    np.testing.assert_allclose([float(v) for v in origin.get("xyz").split()], tip / 2, atol=1e-12)
    R = RollPitchYaw([float(v) for v in origin.get("rpy").split()]).ToRotationMatrix()
    np.testing.assert_allclose(R.matrix()[:, 2], tip / np.linalg.norm(tip), atol=1e-12)
    cylinder = visual.find("geometry/cylinder")
    assert float(cylinder.get("length")) == pytest.approx(np.linalg.norm(tip))
    assert float(cylinder.get("radius")) == STAND_IN_RADIUS
    assert visual.find("material") is not None  # the link keeps its colour
