"""A robot description as users get one, written on the fly (for tests).

:func:`write_user_model` copies the Baxter right arm's URDF into a ROS-style package
folder and makes it look like a public description package:

- the folder is ``robot_description/`` but its package.xml declares
  ``baxter_description_ros``, and the URDF refers to ``package://robot_description/``;
- the red links' visuals are COLLADA files (valid, red), their collisions COLLADA too
  (which Drake cannot take a convex hull of);
- ``right_lower_shoulder``'s visual is an STL (Meshcat does not draw it), its
  collision a cylinder; ``right_wrist``'s visual mesh is missing, with no collision;
- extra links and joints besides the arm's: a head on a revolute pan joint, a left
  arm stub of two revolute joints, and two prismatic gripper fingers.

With ``vendor=True`` the package sits in ``vendor/robot_description_v2/`` and the
URDF in ``models/``, so nothing next to the model serves as the package: only
``robot.packages`` finds it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from drake_constrained.maths.robot import MODELS_DIR

RED_LINKS = ("right_upper_shoulder", "right_upper_elbow", "right_upper_forearm")
PACKAGE = "robot_description"
DECLARED = "baxter_description_ros"


def collada_box(half: tuple[float, float, float], rgba=(0.8, 0.05, 0.05, 1.0)) -> str:
    """A COLLADA 1.4.1 document of one box (12 triangles) with a coloured material."""
    hx, hy, hz = half
    corners = [(sx * hx, sy * hy, sz * hz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    faces = [
        (0, 1, 3),
        (0, 3, 2),
        (4, 6, 7),
        (4, 7, 5),
        (0, 4, 5),
        (0, 5, 1),
        (2, 3, 7),
        (2, 7, 6),
        (0, 2, 6),
        (0, 6, 4),
        (1, 5, 7),
        (1, 7, 3),
    ]
    positions = " ".join(f"{c:g}" for corner in corners for c in corner)
    indices = " ".join(str(i) for face in faces for i in face)
    color = " ".join(f"{c:g}" for c in rgba)
    return f"""<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="meter" meter="1"/><up_axis>Z_UP</up_axis></asset>
  <library_effects><effect id="red-effect"><profile_COMMON><technique sid="common">
    <phong><diffuse><color>{color}</color></diffuse></phong>
  </technique></profile_COMMON></effect></library_effects>
  <library_materials><material id="red" name="red">
    <instance_effect url="#red-effect"/></material></library_materials>
  <library_geometries><geometry id="box" name="box"><mesh>
    <source id="box-positions">
      <float_array id="box-positions-array" count="24">{positions}</float_array>
      <technique_common><accessor source="#box-positions-array" count="8" stride="3">
        <param name="X" type="float"/><param name="Y" type="float"/>
        <param name="Z" type="float"/></accessor></technique_common>
    </source>
    <vertices id="box-vertices"><input semantic="POSITION" source="#box-positions"/></vertices>
    <triangles material="red" count="12">
      <input semantic="VERTEX" source="#box-vertices" offset="0"/><p>{indices}</p>
    </triangles>
  </mesh></geometry></library_geometries>
  <library_visual_scenes><visual_scene id="scene"><node id="node">
    <instance_geometry url="#box"><bind_material><technique_common>
      <instance_material symbol="red" target="#red"/>
    </technique_common></bind_material></instance_geometry>
  </node></visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>
"""


def _mesh(parent: ET.Element, uri: str) -> None:
    geometry = parent.find("geometry")
    for child in list(geometry):
        geometry.remove(child)
    ET.SubElement(geometry, "mesh", filename=uri)


def _link(
    root: ET.Element, name: str, parent: str, joint: str, kind: str, xyz: str, axis: str = "0 0 1"
) -> None:
    link = ET.SubElement(root, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "mass", value="0.5")
    ET.SubElement(
        inertial, "inertia", ixx="0.001", iyy="0.001", izz="0.001", ixy="0", ixz="0", iyz="0"
    )
    visual = ET.SubElement(link, "visual")
    ET.SubElement(ET.SubElement(visual, "geometry"), "box", size="0.05 0.05 0.05")
    element = ET.SubElement(root, "joint", name=joint, type=kind)
    ET.SubElement(element, "parent", link=parent)
    ET.SubElement(element, "child", link=name)
    ET.SubElement(element, "origin", xyz=xyz, rpy="0 0 0")
    ET.SubElement(element, "axis", xyz=axis)
    if kind != "fixed":
        ET.SubElement(element, "limit", lower="-0.5", upper="0.5", velocity="1", effort="10")


def write_user_model(root_dir: Path, vendor: bool = False) -> Path:
    """Write the model (module docstring) under ``root_dir``; returns the URDF's path."""
    if vendor:
        package_dir = root_dir / "vendor" / f"{PACKAGE}_v2"
        model_dir = root_dir / "models"
    else:
        package_dir = root_dir / PACKAGE
        model_dir = package_dir / "urdf"
    (package_dir / "meshes").mkdir(parents=True, exist_ok=True)
    model_dir.mkdir(parents=True, exist_ok=True)
    (package_dir / "package.xml").write_text(
        f'<?xml version="1.0"?>\n<package format="2"><name>{DECLARED}</name>'
        "<version>1.0.0</version><description>test</description>"
        '<maintainer email="a@b.invalid">t</maintainer><license>BSD</license></package>\n'
    )
    root = ET.parse(MODELS_DIR / "baxter_right_arm.urdf").getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    url = f"package://{PACKAGE}/meshes"
    for name in RED_LINKS:
        link = links[name]
        (package_dir / "meshes" / f"{name}.dae").write_text(collada_box((0.06, 0.06, 0.12)))
        _mesh(link.find("visual"), f"{url}/{name}.dae")
        for collision in link.findall("collision"):
            _mesh(collision, f"{url}/{name}_collision.dae")
        (package_dir / "meshes" / f"{name}_collision.dae").write_text(
            collada_box((0.06, 0.06, 0.12))
        )
    (package_dir / "meshes" / "right_lower_shoulder.stl").write_text("solid s\nendsolid s\n")
    _mesh(links["right_lower_shoulder"].find("visual"), f"{url}/right_lower_shoulder.stl")
    wrist = links["right_wrist"]
    for collision in wrist.findall("collision"):
        wrist.remove(collision)
    if wrist.find("visual") is None:
        visual = ET.SubElement(wrist, "visual")
        ET.SubElement(visual, "geometry")
    _mesh(wrist.find("visual"), f"{url}/missing_wrist.dae")
    _link(root, "head", "torso", "head_pan", "revolute", "0.06 0 0.69")
    _link(root, "left_stub_1", "torso", "left_s0", "revolute", "0.02 0.22 0.11")
    _link(root, "left_stub_2", "left_stub_1", "left_s1", "revolute", "0.07 0 0.27", axis="0 1 0")
    _link(
        root,
        "right_finger_l",
        "right_gripper_base",
        "right_finger_l_joint",
        "prismatic",
        "0 0.02 0.02",
        axis="0 1 0",
    )
    _link(
        root,
        "right_finger_r",
        "right_gripper_base",
        "right_finger_r_joint",
        "prismatic",
        "0 -0.02 0.02",
        axis="0 1 0",
    )
    path = model_dir / "robot.urdf"
    ET.ElementTree(root).write(path, encoding="unicode", xml_declaration=True)
    return path


def user_scenario(model: Path, packages: dict | None = None, **overrides) -> dict:
    """A scenario's data for the model (Baxter's joints, frames and q0)."""
    robot = {
        "model": str(model),
        "name": "user_baxter",
        "joint_names": [
            "right_s0",
            "right_s1",
            "right_e0",
            "right_e1",
            "right_w0",
            "right_w1",
            "right_w2",
        ],
        "base_frame": "base",
        "end_effector_frame": "right_gripper",
        "constraint_joint": 4,
        "constraint_offset": [0.05, 0.0, 0.0],
    }
    if packages is not None:
        robot["packages"] = packages
    return {
        "name": "user_model",
        "robot": robot,
        "q0": [
            0.0,
            -0.5235987755982988,
            1.5707963267948966,
            0.7853981633974483,
            -1.0471975511965976,
            0.7853981633974483,
            0.0,
        ],
        **overrides,
    }
