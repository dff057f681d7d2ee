"""``inspect --meshcat``: the arm under Drake's ``JointSliders``, its indices live.

:class:`InspectView` builds a small Diagram: Drake's ``JointSliders`` (one MeshCat
slider per joint of the model, within its limits) -> ``MultibodyPositionToGeometryPose``
-> a ``SceneGraph`` drawn by a ``MeshcatVisualizer``. At each :meth:`InspectView.update`
it reads the sliders' q and, when it changed, redraws the arm and, in the world
frame W: the constraint (anchored at theta(0), as ``inspect`` anchors it) and the
constraint point p_WC(q), the end-effector frame F_e (x, y, z axes as red, green,
blue lines under ``/inspect/end_effector``), and :mod:`.debug_view`'s ellipsoid
of J_rp and joints coloured by their distance to a limit. The values w_k, w_r
[cm^3], f [mm] and each joint's margin to its nearer limit [rad] are shown in
MeshCat's control panel as read-only value sliders (:data:`VALUE_PREFIX` ...) and
returned for the terminal. The numbers are ``inspect --json``'s: the same
kinematics, constraint and indices.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.geometry import (
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    SceneGraph,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.meshcat import JointSliders
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from drake_constrained.laws.problem import ControlProblem, index_scales
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.maths.inspection import limit_margins
from drake_constrained.maths.robot import load_arm
from drake_constrained.systems.debug_view import DEBUG_PATHS, DebugDrawings
from drake_constrained.systems.visualization import (
    CAMERA_POSITION,
    CAMERA_TARGET,
    CONSTRAINT_PATH,
    ROBOT_PREFIX,
    draw_constraint,
)

INSPECT_PATH = "/inspect"
#: Names of the read-only value sliders start with this (they sort after the joints).
VALUE_PREFIX = "~ "
#: The joint sliders' step [rad] (a value set is rounded to it).
SLIDER_STEP = 1e-3
#: Length of the end-effector frame's axes [m].
FRAME_LENGTH = 0.12
AXIS_RGBA = (Rgba(0.9, 0.1, 0.1, 1.0), Rgba(0.1, 0.8, 0.1, 1.0), Rgba(0.1, 0.2, 0.9, 1.0))


def value_slider_name(what: str) -> str:
    """The control-panel name of the value ``what`` (e.g. ``w_r [m^3]``)."""
    return f"{VALUE_PREFIX}{what}"


class InspectView:
    """The live inspection of one arm (see the module docstring).

    Args:
        spec: the arm (:class:`~drake_constrained.maths.robot.ArmSpec`).
        constraint_spec: the constraint, anchored at ``theta0``.
        theta0: theta(0) [rad], the sliders' start and the constraint's anchor.
        meshcat: the server (a new one if ``None``).
    """

    def __init__(self, spec, constraint_spec, theta0, meshcat: Meshcat | None = None):
        self.meshcat = meshcat if meshcat is not None else Meshcat()
        meshcat = self.meshcat
        for path in ("/drake", CONSTRAINT_PATH, INSPECT_PATH, *DEBUG_PATHS):
            meshcat.Delete(path)
        self.arm = load_arm(spec)
        theta0 = self.arm.check_configuration(theta0, "q")
        self.problem = ControlProblem.create(self.arm, constraint_spec, theta0)

        builder = DiagramBuilder()
        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        plant = MultibodyPlant(0.0)
        plant.set_name("geometry_plant")
        plant.RegisterAsSourceForSceneGraph(scene_graph)
        self._geometry_arm = load_arm(spec, plant=plant)
        q_start = self._geometry_arm.default_positions.copy()
        q_start[self._geometry_arm.q_indices] = theta0
        # The arm's limits (a scenario may narrow the model's), 1 mrad steps.
        nq = plant.num_positions()
        lower, upper = np.full(nq, -10.0), np.full(nq, 10.0)
        lower[self._geometry_arm.q_indices] = np.maximum(self.arm.q_lower, -10.0)
        upper[self._geometry_arm.q_indices] = np.minimum(self.arm.q_upper, 10.0)
        self.sliders = builder.AddNamedSystem(
            "joint_sliders",
            JointSliders(
                meshcat,
                plant,
                initial_value=q_start,
                lower_limit=lower,
                upper_limit=upper,
                step=SLIDER_STEP,
            ),
        )
        to_pose = builder.AddNamedSystem(
            "positions_to_geometry_pose", MultibodyPositionToGeometryPose(plant)
        )
        builder.Connect(self.sliders.get_output_port(), to_pose.get_input_port())
        builder.Connect(
            to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
        )
        params = MeshcatVisualizerParams()
        params.role = Role.kIllustration
        params.prefix = ROBOT_PREFIX
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
        self.diagram = builder.Build()
        self.diagram.set_name("inspect")
        self._context = self.diagram.CreateDefaultContext()
        self._sliders_context = self.sliders.GetMyContextFromRoot(self._context)

        draw_constraint(meshcat, self.problem.constraint)
        for i, rgba in enumerate(AXIS_RGBA):
            axis = np.zeros((3, 2))
            axis[i, 1] = FRAME_LENGTH
            meshcat.SetLine(f"{INSPECT_PATH}/end_effector/{'xyz'[i]}", axis, 4.0, rgba)
        # Not in the Diagram: drawn on demand (no tube, no chart: no path here).
        self._drawings = DebugDrawings(meshcat, self.problem, 1.0, 1.0, delta=None, record=False)
        meshcat.SetCameraPose(np.array(CAMERA_POSITION), np.array(CAMERA_TARGET))
        self._add_value_sliders()
        self._last: np.ndarray | None = None

    def _add_value_sliders(self) -> None:
        meshcat, arm = self.meshcat, self.arm
        scales = index_scales(self.problem)
        # cm^3 and mm: the panel shows a few digits of each.
        self._values = {
            "w_k [cm^3]": (0.0, 2e6 * scales.w_k, 0.01),
            "w_r [cm^3]": (0.0, 3e6 * scales.w_r, 0.01),
        }
        if self.problem.constraint.holonomic:
            for i in range(self.problem.constraint.m):
                self._values[f"f_{i} [mm]"] = (-1000.0, 1000.0, 0.001)
        half = 0.5 * (arm.q_upper - arm.q_lower)
        for name, h in zip(arm.spec.joint_names, half, strict=True):
            upper = float(h) if np.isfinite(h) else 10.0
            self._values[f"margin {name} [rad]"] = (-upper, upper, 1e-4)
        for what, (lower, upper, step) in self._values.items():
            name = value_slider_name(what)
            meshcat.DeleteSlider(name, strict=False)
            meshcat.AddSlider(name, lower, upper, step, lower)

    def positions(self) -> np.ndarray:
        """theta [rad] from the sliders now (the arm's joints of the model's q)."""
        q = self.sliders.get_output_port().Eval(self._sliders_context)
        return np.asarray(q)[self._geometry_arm.q_indices].copy()

    def update(self, force: bool = False) -> dict | None:
        """Redraw when the sliders moved (or ``force``); returns the values
        (``q``, ``w_k``, ``w_r``, ``f`` (``None`` for ``body``), ``margins``
        [rad], ``nearest_limit`` joint name), or ``None`` if nothing moved."""
        theta = self.positions()
        if not force and self._last is not None and np.array_equal(theta, self._last):
            return None
        self._last = theta
        self.diagram.ForcedPublish(self._context)
        problem, arm = self.problem, self.arm
        cfg = problem.kinematics.at(theta)
        constraint = problem.constraint
        indices = evaluate_indices(cfg, constraint)
        f = constraint.residual(cfg) if constraint.holonomic else None
        margins = limit_margins(theta, arm.q_lower, arm.q_upper)
        meshcat = self.meshcat
        meshcat.SetTransform(
            f"{CONSTRAINT_PATH}/point", RigidTransform(RotationMatrix(cfg.R_WC), cfg.p_WC)
        )
        meshcat.SetTransform(
            f"{INSPECT_PATH}/end_effector", RigidTransform(RotationMatrix(cfg.R_WE), cfg.p_WE)
        )
        self._drawings.draw(0.0, theta, None)
        shown = {"w_k [cm^3]": 1e6 * indices.w_k, "w_r [cm^3]": 1e6 * indices.w_r}
        if f is not None:
            shown.update({f"f_{i} [mm]": 1e3 * v for i, v in enumerate(f)})
        shown.update(
            {
                f"margin {name} [rad]": v
                for name, v in zip(arm.spec.joint_names, margins, strict=True)
            }
        )
        for what, value in shown.items():
            lower, upper, _ = self._values[what]
            meshcat.SetSliderValue(value_slider_name(what), float(np.clip(value, lower, upper)))
        nearest = int(np.argmin(margins))
        return {
            "q": theta.tolist(),
            "w_k": float(indices.w_k),
            "w_r": float(indices.w_r),
            "f": None if f is None else [float(v) for v in f],
            "margins": margins.tolist(),
            "nearest_limit": arm.spec.joint_names[nearest],
        }

    def run(self, report, period: float = 0.05, duration: float | None = None) -> None:
        """Poll the sliders every ``period`` [s] and call ``report(values)`` after each
        redraw, for ``duration`` [s] or until Ctrl-C (KeyboardInterrupt, left to
        the caller)."""
        report(self.update(force=True))
        end = None if duration is None else time.monotonic() + duration
        while end is None or time.monotonic() < end:
            time.sleep(period)
            values = self.update()
            if values is not None:
                report(values)


def report_line(values: dict, joint_names) -> str:
    """One terminal line of :meth:`InspectView.update`'s values."""
    f = values["f"]
    nearest = values["nearest_limit"]
    margin = values["margins"][list(joint_names).index(nearest)]
    residual = "" if f is None else (" f = [" + ", ".join(f"{1e3 * v:+.3f}" for v in f) + "] mm,")
    return (
        f"w_k = {values['w_k']:.4e} m^3, w_r = {values['w_r']:.4e} m^3,{residual} "
        f"nearest limit: {nearest} {margin:+.3f} rad"
    )
