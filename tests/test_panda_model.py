"""models/panda_arm.urdf against Franka's published modified-DH table, computed here
independently of Drake (a plain numpy product of the DH transforms)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario

#: Franka's modified (Craig) DH table: (a_{i-1} [m], d_i [m], alpha_{i-1} [rad]),
#: joints 1..7 and the flange (theta = 0).
FRANKA_DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
FLANGE_DH = (0.0, 0.107, 0.0)
FRANKA_LOWER = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
FRANKA_UPPER = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
FRANKA_SPEED = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)


def modified_dh(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """T_{i-1,i} = RotX(alpha) TransX(a) RotZ(theta) TransZ(d) (Craig's convention)."""
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_frames(q: np.ndarray) -> list[np.ndarray]:
    """Poses of DH frames 1..7 and the flange in the base frame."""
    X = np.eye(4)
    frames = []
    for (a, d, alpha), theta in zip(FRANKA_DH, q, strict=True):
        X = X @ modified_dh(a, d, alpha, theta)
        frames.append(X)
    frames.append(X @ modified_dh(*FLANGE_DH, 0.0))
    return frames


@pytest.fixture(scope="module")
def panda():
    return load_arm(load_scenario("panda_case1").robot)


def configurations(arm, count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [np.zeros(7), *(rng.uniform(arm.q_lower, arm.q_upper) for _ in range(count))]


def test_forward_kinematics_matches_the_published_dh_table(panda):
    plant = panda.plant
    context = plant.CreateDefaultContext()
    names = [f"panda_link{i}" for i in range(1, 9)]
    for q in configurations(panda, 20, seed=3):
        plant.SetPositions(context, panda.full_positions(q))
        for name, X_dh in zip(names, dh_frames(q), strict=True):
            X = plant.CalcRelativeTransform(
                context, plant.world_frame(), plant.GetFrameByName(name)
            )
            np.testing.assert_allclose(
                X.GetAsMatrix4(), X_dh, atol=1e-12, err_msg=f"{name} at q = {q}"
            )


def test_flange_at_zero_is_franka_s_published_position(panda):
    # Franka's zero pose puts the flange at (a7, 0, d1 + d3 + d5 - d_flange).
    plant = panda.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.zeros(7))
    p = plant.CalcRelativeTransform(
        context, plant.world_frame(), plant.GetFrameByName("panda_link8")
    ).translation()
    np.testing.assert_allclose(p, [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107], atol=1e-12)


def test_limits_are_franka_s(panda):
    np.testing.assert_array_equal(panda.q_lower, FRANKA_LOWER)
    np.testing.assert_array_equal(panda.q_upper, FRANKA_UPPER)
    np.testing.assert_array_equal(panda.v_max, FRANKA_SPEED)


def test_the_arm_does_not_collide_with_itself():
    from pydrake.geometry import SceneGraph
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    arm = load_arm(load_scenario("panda_case1").robot, plant=plant)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    assert isinstance(scene_graph, SceneGraph)
    inspector = scene_graph.model_inspector()
    assert inspector.num_geometries() > 0
    plant_context = plant.GetMyContextFromRoot(context)
    for q in configurations(arm, 5, seed=4):
        plant.SetPositions(plant_context, arm.full_positions(q))
        query = plant.get_geometry_query_input_port().Eval(plant_context)
        assert query.ComputePointPairPenetration() == []
