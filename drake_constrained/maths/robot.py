"""The robot: which model file, which joints, which frames, and its limits.

An :class:`ArmSpec` is plain data (it comes from a scenario file); :func:`load_arm`
turns it into an :class:`Arm`, a finalised Drake ``MultibodyPlant`` with the arm's
joints, frames and limits looked up once. Nothing here assumes Baxter: the
Baxter right arm is :data:`BAXTER_RIGHT_ARM`, one spec among others.

Conventions: joint indices in the paper's sense are 1-based (``constraint_joint
= 4`` is theta4); arrays are 0-based. Angles in radians, lengths in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint

from drake_constrained.errors import ValidationError
from drake_constrained.model_files import prepare_model

#: The package's root folder (drake_constrained/).
_PACKAGE_DIR = Path(__file__).resolve().parents[1]


def data_dir(name: str) -> Path:
    """The folder ``models`` or ``sims``: inside the installed package, or the repo's."""
    installed = _PACKAGE_DIR / name
    if installed.is_dir():
        return installed
    return _PACKAGE_DIR.parent / name


MODELS_DIR = data_dir("models")

#: theta(0) of the paper's experiments [rad].
PAPER_THETA0 = (0.0, -math.pi / 6, math.pi / 2, math.pi / 4, -math.pi / 3, math.pi / 4, 0.0)


@dataclass(frozen=True)
class ArmSpec:
    """What the package needs to know about a serial arm.

    Attributes:
        model: URDF or SDF file; a relative path is taken from ``models/``.
        joint_names: the n revolute joints, base to tip (theta1..thetan).
        base_frame: the model frame welded to Drake's world; it is the paper's
            inertial frame F_0, and every world-frame quantity is expressed in it.
        end_effector_frame: F_e; its origin is the tracked point.
        constraint_joint: k, 1-based; the constraint point lies on the link that
            joint k moves (F_k, the joint's child frame, origin on its axis).
        constraint_offset: p_KC, the constraint point in F_k [m].
        q_lower, q_upper: joint position limits [rad]; ``None`` takes the model's.
        v_max: joint speed limits [rad/s]; ``None`` takes the model's.
        package_xml: ``package.xml`` for ``package://`` URLs in the model.
        packages: package name -> folder for ``package://`` URLs (relative folders
            are taken from the model's folder); a package the model names that is
            in neither is looked for next to the model
            (:mod:`~drake_constrained.model_files`).
        name: a short label used in reports.
    """

    model: str
    joint_names: tuple[str, ...]
    base_frame: str
    end_effector_frame: str
    constraint_joint: int
    constraint_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q_lower: tuple[float, ...] | None = None
    q_upper: tuple[float, ...] | None = None
    v_max: tuple[float, ...] | None = None
    package_xml: str | None = "package.xml"
    packages: dict[str, str] | None = None
    name: str = "arm"

    @property
    def n(self) -> int:
        return len(self.joint_names)


#: The paper's robot: Baxter's right arm, constraint 50 mm past theta4 along F_4's x.
BAXTER_RIGHT_ARM = ArmSpec(
    model="baxter_right_arm.urdf",
    joint_names=(
        "right_s0",
        "right_s1",
        "right_e0",
        "right_e1",
        "right_w0",
        "right_w1",
        "right_w2",
    ),
    base_frame="base",
    end_effector_frame="right_gripper",
    constraint_joint=4,
    constraint_offset=(0.050, 0.0, 0.0),
    name="baxter_right_arm",
)


def resolve_model_path(spec: ArmSpec) -> Path:
    path = Path(spec.model)
    if not path.is_absolute():
        path = MODELS_DIR / path
    if not path.is_file():
        raise ValidationError("robot.model", spec.model, f"no such file ({path})")
    return path


@dataclass
class Arm:
    """A finalised continuous-time plant of the arm, with its joints and frames.

    Attributes:
        spec: the data it was built from.
        plant: the ``MultibodyPlant`` (finalised; gravity on, time step as asked).
        q_lower, q_upper: position limits [rad], shape (n,).
        v_max: speed limits [rad/s], shape (n,).
        q_indices, v_indices: where each arm joint sits in the plant's q and v.
    """

    spec: ArmSpec
    plant: MultibodyPlant
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    q_indices: np.ndarray
    v_indices: np.ndarray
    joints: list = field(repr=False)
    default_positions: np.ndarray = field(repr=False)

    @property
    def n(self) -> int:
        return self.spec.n

    @property
    def k(self) -> int:
        return self.spec.constraint_joint

    @property
    def world_frame(self):
        return self.plant.world_frame()

    @property
    def end_effector_frame(self):
        return self.plant.GetFrameByName(self.spec.end_effector_frame)

    @property
    def constraint_link_frame(self):
        """F_k: the child frame of joint k (origin on joint k's axis)."""
        return self.joints[self.k - 1].frame_on_child()

    def full_positions(self, q: np.ndarray) -> np.ndarray:
        """The plant's position vector with the arm joints at ``q`` and any other joint
        at its default."""
        if self.plant.num_positions() == self.n and np.array_equal(
            self.q_indices, np.arange(self.n)
        ):
            return np.asarray(q, dtype=float)
        full = self.default_positions.copy()
        full[self.q_indices] = q
        return full

    def check_configuration(self, q, field_name: str = "q") -> np.ndarray:
        """``q`` as a float array, or :class:`ValidationError` naming the bad entry."""
        try:
            q = np.asarray(q, dtype=float).reshape(-1)
        except (TypeError, ValueError) as error:
            raise ValidationError(field_name, q, f"{self.n} numbers [rad]") from error
        if q.size != self.n:
            raise ValidationError(field_name, q.tolist(), f"exactly {self.n} joint angles [rad]")
        for i, (value, lo, hi) in enumerate(zip(q, self.q_lower, self.q_upper, strict=True)):
            name = f"{field_name}[{i + 1}] ({self.spec.joint_names[i]})"
            # float(): the message shows "nan", not numpy's "np.float64(nan)".
            if not math.isfinite(value):
                raise ValidationError(name, float(value), "a finite angle [rad]")
            if not lo <= value <= hi:
                raise ValidationError(
                    name, float(value), f"the joint limits are [{lo:g}, {hi:g}] rad"
                )
        return q


def _limits(spec_value, model_value, n: int, field_name: str) -> np.ndarray:
    if spec_value is None:
        return np.asarray(model_value, dtype=float)
    values = np.asarray(spec_value, dtype=float)
    if values.shape != (n,) or not np.all(np.isfinite(values)):
        raise ValidationError(field_name, list(spec_value), f"{n} finite numbers")
    return values


def _check_serial_chain(plant: MultibodyPlant, spec: ArmSpec, joints: list) -> None:
    """Raise :class:`ValidationError` unless the joints form one chain, base to tip.

    Joint i+1 must be outboard of joint i (its parent body moves with joint i), and
    the end-effector must move with joint n. The kinematics rely on it: joint i's
    axis is column i of the end-effector's angular Jacobian, and the Jacobian
    derivatives assume joint i is upstream of joint j for i < j.
    """
    for i in range(len(joints) - 1):
        moved = set(plant.GetBodiesKinematicallyAffectedBy([joints[i].index()]))
        if joints[i + 1].parent_body().index() not in moved:
            raise ValidationError(
                f"robot.joint_names[{i + 2}]",
                spec.joint_names[i + 1],
                f"a joint downstream of robot.joint_names[{i + 1}] = "
                f"{spec.joint_names[i]!r} (the joints must form one serial chain, "
                "listed base to tip)",
            )
    moved = set(plant.GetBodiesKinematicallyAffectedBy([joints[-1].index()]))
    end_effector = plant.GetFrameByName(spec.end_effector_frame)
    if end_effector.body().index() not in moved:
        raise ValidationError(
            "robot.end_effector_frame",
            spec.end_effector_frame,
            f"a frame downstream of the last joint {spec.joint_names[-1]!r}",
        )


def _add_model(plant: MultibodyPlant, spec: ArmSpec, path: Path):
    """Parse the model at ``path`` into ``plant`` (its packages and meshes made
    loadable first, docs/own_robot.md); the model instance, its base frame checked."""
    parser = Parser(plant)
    package_map = parser.package_map()
    xml = None
    if spec.package_xml:
        xml = Path(spec.package_xml)
        if not xml.is_absolute():
            xml = path.parent / xml
    # Packages named in the scenario, the package.xml, then folders next to the
    # model; meshes Drake cannot show replaced (docs/own_robot.md).
    source = prepare_model(path, spec.packages, xml, known=package_map.Contains)
    for name, folder in source.packages.items():
        if not package_map.Contains(name):
            package_map.Add(name, str(folder))
    try:
        if source.text is None:
            (model,) = parser.AddModels(str(path))
        else:
            (model,) = parser.AddModelsFromString(source.text, "urdf")
    except (RuntimeError, ValueError) as error:
        first_line = str(error).strip().splitlines()[0] if str(error) else "parse error"
        raise ValidationError(
            "robot.model", spec.model, f"Drake cannot parse it: {first_line}"
        ) from error
    if not plant.HasFrameNamed(spec.base_frame, model):
        raise ValidationError("robot.base_frame", spec.base_frame, "a frame of the model")
    return model


def _revolute_joints(plant: MultibodyPlant, spec: ArmSpec, model) -> list:
    """The joints ``spec.joint_names`` of ``model``, each checked to be revolute."""
    joints = []
    for i, name in enumerate(spec.joint_names):
        if not plant.HasJointNamed(name, model):
            raise ValidationError(f"robot.joint_names[{i + 1}]", name, "a joint of the model")
        joint = plant.GetJointByName(name, model)
        if not isinstance(joint, RevoluteJoint):
            raise ValidationError(
                f"robot.joint_names[{i + 1}]", name, f"a revolute joint (it is {joint.type_name()})"
            )
        joints.append(joint)
    return joints


def load_arm(
    spec: ArmSpec = BAXTER_RIGHT_ARM, *, time_step: float = 0.0, plant: MultibodyPlant | None = None
) -> Arm:
    """Parse the model into ``plant`` (a new one if ``None``), weld its base, finalise.

    Pass ``plant`` to load into one made by ``AddMultibodyPlant`` in a builder
    (it must not be finalised yet). ``time_step`` is used only for a new plant.
    """
    if not spec.joint_names:
        raise ValidationError("robot.joint_names", [], "at least one joint name")
    if not 1 <= spec.constraint_joint <= spec.n:
        raise ValidationError(
            "robot.constraint_joint", spec.constraint_joint, f"an integer in 1..{spec.n}"
        )
    path = resolve_model_path(spec)
    if plant is None:
        plant = MultibodyPlant(time_step)
    model = _add_model(plant, spec, path)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(spec.base_frame, model))
    if not plant.HasFrameNamed(spec.end_effector_frame, model):
        raise ValidationError(
            "robot.end_effector_frame", spec.end_effector_frame, "a frame of the model"
        )
    joints = _revolute_joints(plant, spec, model)
    plant.Finalize()
    _check_serial_chain(plant, spec, joints)
    n = spec.n
    q_lower = _limits(
        spec.q_lower, [j.position_lower_limits()[0] for j in joints], n, "robot.q_lower"
    )
    q_upper = _limits(
        spec.q_upper, [j.position_upper_limits()[0] for j in joints], n, "robot.q_upper"
    )
    if np.any(q_lower >= q_upper):
        raise ValidationError(
            "robot.q_lower", q_lower.tolist(), "each lower limit below its upper limit"
        )
    v_max = _limits(spec.v_max, [j.velocity_upper_limits()[0] for j in joints], n, "robot.v_max")
    arm = Arm(
        spec=spec,
        plant=plant,
        q_lower=q_lower,
        q_upper=q_upper,
        v_max=v_max,
        q_indices=np.array([j.position_start() for j in joints]),
        v_indices=np.array([j.velocity_start() for j in joints]),
        joints=joints,
        default_positions=plant.GetDefaultPositions(),
    )
    return arm
