"""Meshcat view of a closed-loop run, live or as a self-contained HTML replay.

:func:`add_meshcat` returns a :class:`MeshcatView`, an *extra* of
:func:`~drake_constrained.simulation.build_diagram` (a callable taking the
:class:`~drake_constrained.simulation.Wiring`). It draws, in Drake's world frame W
(the arm's base frame F_0):

``/drake/robot``
    the arm from the model's illustration geometry, moved by a
    ``MeshcatVisualizer``. The ideal loop has no plant in the diagram, and the
    ``dynamic`` loop's has no ``SceneGraph`` (no geometry query at its steps), so a
    geometry-only ``MultibodyPlant`` (registered with a ``SceneGraph``, not added
    as a system) is fed from theta through ``MultibodyPositionToGeometryPose``;
    the ``dynamic-python`` loop's plant and scene graph are used as they are.
``/constraint``
    where the constraint acts: for ``plane`` a translucent square patch through
    p_WC0 with normal D_W[:, 0]; for ``point`` a sphere at p_WC0 and a line along
    each constrained direction (columns of D_W); for every kind the moving
    constraint point p_WC(theta) as a small sphere (for ``body`` it carries the
    constrained directions of F_c, which turn with the link).
``/path``
    the desired path p_d(t) over the whole duration (a polyline) and the moving
    desired point p_d(t).
``/trace``
    the end-effector trace p_WE(theta(t)), one short segment per trace period.

With ``record=True`` the run is recorded as a Meshcat animation (the
visualizer's frames, the markers' transforms and, through the ``visible``
property, the trace segments appearing one by one); call :meth:`MeshcatView.finish`
after the simulation, then :meth:`MeshcatView.save_html` writes one HTML file that
plays the motion with no server. :func:`drake_constrained.meshcat_replay.save_replay`
does all of that for one scenario.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, ConstantVectorSource, MatrixGain
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from drake_constrained.errors import ValidationError
from drake_constrained.maths.constraint import ConstraintKind
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import Arm, load_arm

#: Meshcat paths of what this module draws.
ROBOT_PREFIX = "robot"  # MeshcatVisualizer's prefix: the arm is under /drake/robot
CONSTRAINT_PATH = "/constraint"
PATH_PATH = "/path"
TRACE_PATH = "/trace"

# Colours: none of them red, so the arm's red links stand out (the browser test
# counts red pixels).
PLANE_RGBA = Rgba(0.15, 0.45, 0.95, 0.3)
CONSTRAINT_RGBA = Rgba(0.1, 0.3, 0.9, 1.0)
CONSTRAINT_POINT_RGBA = Rgba(0.0, 0.85, 0.9, 0.55)
PATH_RGBA = Rgba(0.1, 0.65, 0.2, 1.0)
TRACE_RGBA = Rgba(0.45, 0.1, 0.75, 1.0)

#: Side of the plane patch [m]; radii of the point kind's anchor, of the moving
#: constraint point (translucent, wider than the 0.06 m links it sits in) and of the
#: desired point [m]; half-length of the constrained-direction lines [m].
PLANE_SIZE = 0.45
ANCHOR_RADIUS = 0.02
CONSTRAINT_POINT_RADIUS = 0.075
MARKER_RADIUS = 0.01
DIRECTION_HALF_LENGTH = 0.15

#: Where the camera looks from and at, relative to the arm's base [m]: the Baxter
#: arm reaches to about (0.97, -0.41, 0.60) at theta(0).
CAMERA_POSITION = (1.35, -1.15, 0.85)
CAMERA_TARGET = (0.5, -0.3, 0.25)


class _Trace:
    """The markers' trace of one run: the last end-effector point drawn [m, W] and
    the segments drawn so far."""

    def __init__(self):
        self.last_p_WE: np.ndarray | None = None
        self.segments = 0


class MarkerSystem(LeafSystem):
    """Moves the constraint-point and desired-point markers and extends the trace.

    Input ports ``theta`` (n) [rad] and ``p_d`` (3) [m, W]. Every ``period`` [s]
    it evaluates the kinematics once and sends to Meshcat the pose of the
    constraint point (p_WC, R_WC), the desired point p_d and one trace segment
    from the previous end-effector point to p_WE. A sink like a logger: it draws
    what the loggers record (the state after the updates at t, which only a publish
    event sees).

    The trace (its last point, the segments drawn) is the Context's abstract state:
    an initialisation event gives every run a new one (and clears the trace in
    Meshcat), so two Contexts run interleaved keep two traces and a cloned Context
    continues its own. The publish event extends the trace object its Context holds
    (a publish gets a const Context: the write is to that Python object, not a
    state update, and nothing else reads it).
    """

    def __init__(self, meshcat: Meshcat, arm: Arm, period: float, *, record: bool):
        super().__init__()
        self.set_name("meshcat_markers")
        self._meshcat = meshcat
        self._kinematics = Kinematics(arm)
        self._record = record
        self.theta_input = self.DeclareVectorInputPort("theta", arm.n)
        self.p_d_input = self.DeclareVectorInputPort("p_d", 3)
        self._trace_index = self.DeclareAbstractState(AbstractValue.Make(_Trace()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._new_trace)
        self.DeclareInitializationPublishEvent(self._clear_trace)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def segments(self, context) -> int:
        """Number of trace segments drawn so far in ``context``'s run."""
        return self._trace(context).segments

    def _trace(self, context) -> _Trace:
        return context.get_abstract_state(self._trace_index).get_value()

    def _new_trace(self, context, state) -> None:
        state.get_mutable_abstract_state(self._trace_index).set_value(_Trace())

    def _clear_trace(self, context) -> None:
        self._meshcat.Delete(TRACE_PATH)

    def _publish(self, context):
        t = context.get_time()
        cfg = self._kinematics.at(self.theta_input.Eval(context))
        p_d = self.p_d_input.Eval(context)
        meshcat = self._meshcat
        when = t if self._record else None
        X_WC = RigidTransform(RotationMatrix(cfg.R_WC), cfg.p_WC)
        meshcat.SetTransform(f"{CONSTRAINT_PATH}/point", X_WC, when)
        meshcat.SetTransform(f"{PATH_PATH}/desired_point", RigidTransform(p_d), when)
        trace = self._trace(context)
        p_WE = cfg.p_WE.copy()
        if trace.last_p_WE is not None:
            path = f"{TRACE_PATH}/{trace.segments:05d}"
            meshcat.SetLine(path, np.column_stack([trace.last_p_WE, p_WE]), 3.0, TRACE_RGBA)
            if self._record:
                # Hidden from the start of the replay until the arm gets there.
                meshcat.SetProperty(path, "visible", False, 0.0)
                meshcat.SetProperty(path, "visible", True, t)
            trace.segments += 1
        trace.last_p_WE = p_WE


def _rotation_z_to(normal: np.ndarray) -> RotationMatrix:
    """A rotation whose z axis is ``normal`` (any unit-free nonzero 3-vector)."""
    return RotationMatrix.MakeFromOneVector(np.asarray(normal, dtype=float), 2)


def _find_scene_graph(builder: DiagramBuilder) -> SceneGraph:
    graphs = [s for s in builder.GetSystems() if isinstance(s, SceneGraph)]
    if len(graphs) != 1:
        raise RuntimeError(f"expected one SceneGraph in the diagram, found {len(graphs)}")
    return graphs[0]


def _add_geometry_plant(builder: DiagramBuilder, arm: Arm, theta) -> SceneGraph:
    """A SceneGraph posed from theta through a geometry-only copy of the arm.

    The copy is registered with the scene graph but not added to the diagram (it
    has no state there); ``MultibodyPositionToGeometryPose`` holds it.
    """
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.set_name("geometry_plant")
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    geometry_arm = load_arm(arm.spec, plant=plant)
    to_pose = builder.AddNamedSystem(
        "theta_to_geometry_pose", MultibodyPositionToGeometryPose(plant)
    )
    builder.Connect(
        to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
    )
    n, nq = geometry_arm.n, plant.num_positions()
    if nq == n and np.array_equal(geometry_arm.q_indices, np.arange(n)):
        builder.Connect(theta, to_pose.get_input_port())
        return scene_graph
    # Other joints of the model stay at their defaults: q = S theta + q_default.
    select = np.zeros((nq, n))  # (nq, n)
    select[geometry_arm.q_indices, np.arange(n)] = 1.0
    q_default = geometry_arm.default_positions.copy()
    q_default[geometry_arm.q_indices] = 0.0
    gain = builder.AddNamedSystem("theta_to_positions", MatrixGain(select))
    adder = builder.AddNamedSystem("positions", Adder(2, nq))
    defaults = builder.AddNamedSystem("default_positions", ConstantVectorSource(q_default))
    builder.Connect(theta, gain.get_input_port())
    builder.Connect(gain.get_output_port(), adder.get_input_port(0))
    builder.Connect(defaults.get_output_port(), adder.get_input_port(1))
    builder.Connect(adder.get_output_port(), to_pose.get_input_port())
    return scene_graph


def draw_constraint(meshcat: Meshcat, constraint) -> None:
    """Where the constraint acts, under ``/constraint`` (the module docstring), with
    the moving point at p_WC0 until something moves it."""
    p = constraint.p_WC0
    kind = ConstraintKind(constraint.kind)
    if kind is ConstraintKind.PLANE:
        normal = constraint.D_W[:, 0]
        meshcat.SetObject(
            f"{CONSTRAINT_PATH}/plane", Box(PLANE_SIZE, PLANE_SIZE, 0.002), PLANE_RGBA
        )
        meshcat.SetTransform(f"{CONSTRAINT_PATH}/plane", RigidTransform(_rotation_z_to(normal), p))
    elif kind in (ConstraintKind.POINT, ConstraintKind.RCM):
        # rcm: the fixed port, which the link's line must pass through.
        meshcat.SetObject(f"{CONSTRAINT_PATH}/anchor", Sphere(ANCHOR_RADIUS), CONSTRAINT_RGBA)
        meshcat.SetTransform(f"{CONSTRAINT_PATH}/anchor", RigidTransform(p))
        for i, d in enumerate(constraint.D_W.T if kind is ConstraintKind.POINT else ()):
            u = d / np.linalg.norm(d)
            ends = np.column_stack([p - DIRECTION_HALF_LENGTH * u, p + DIRECTION_HALF_LENGTH * u])
            meshcat.SetLine(f"{CONSTRAINT_PATH}/direction_{i}", ends, 3.0, CONSTRAINT_RGBA)
    point = f"{CONSTRAINT_PATH}/point"
    meshcat.SetObject(f"{point}/marker", Sphere(CONSTRAINT_POINT_RADIUS), CONSTRAINT_POINT_RGBA)
    if kind is ConstraintKind.BODY:
        # H's linear rows in F_c: they turn with the link, drawn on the marker.
        for i, h in enumerate(constraint.H[:, :3]):
            if np.linalg.norm(h) > 0:
                u = h / np.linalg.norm(h)
                ends = np.column_stack([-DIRECTION_HALF_LENGTH * u, DIRECTION_HALF_LENGTH * u])
                meshcat.SetLine(f"{point}/direction_{i}", ends, 3.0, CONSTRAINT_RGBA)
    meshcat.SetTransform(point, RigidTransform(p))


class MeshcatView:
    """An extra that draws the run in Meshcat (see the module docstring).

    Attributes:
        meshcat: the ``Meshcat`` instance (its ``web_url()`` is the live view).
        record: whether the run is recorded as an animation.
        publish_period: the visualizer's period and the animation's frame period [s].
        trace_period: period of the markers and of the trace segments [s]; ``None``
            picks max(4 publish periods, duration / 400).
        debug: also draw what the controller sees (:mod:`.debug_view`: the tube,
            the ellipsoid of J_rp, the joints' limits, the indices' chart), each
            under its own toggle in MeshCat's control panel.
        visualizer: the ``MeshcatVisualizer`` once the diagram is wired.
        markers: the :class:`MarkerSystem` once the diagram is wired.
    """

    def __init__(
        self,
        meshcat: Meshcat | None = None,
        *,
        record: bool = False,
        publish_period: float = 1.0 / 32.0,
        trace_period: float | None = None,
        camera: bool = True,
        debug: bool = True,
    ):
        if not (math.isfinite(publish_period) and publish_period > 0):
            raise ValidationError("publish_period", publish_period, "a period > 0 [s]")
        if trace_period is not None and not (math.isfinite(trace_period) and trace_period > 0):
            raise ValidationError("trace_period", trace_period, "a period > 0 [s]")
        self.meshcat = meshcat if meshcat is not None else Meshcat()
        self.record = bool(record)
        self.publish_period = float(publish_period)
        self.trace_period = trace_period
        self.camera = camera
        self.visualizer: MeshcatVisualizer | None = None
        self.markers: MarkerSystem | None = None
        self.debug = bool(debug)
        self.drawings = None
        self._finished = False

    def clear(self) -> None:
        """Delete what this view draws and any recording (Meshcat's own scene stays)."""
        from drake_constrained.systems.debug_view import DEBUG_PATHS

        for path in ("/drake", CONSTRAINT_PATH, PATH_PATH, TRACE_PATH, *DEBUG_PATHS):
            self.meshcat.Delete(path)
        self.meshcat.DeleteRecording()

    def __call__(self, wiring) -> None:
        meshcat = self.meshcat
        self.clear()
        self._finished = False
        builder, problem = wiring.builder, wiring.problem
        if not any(isinstance(s, SceneGraph) for s in builder.GetSystems()):
            scene_graph = _add_geometry_plant(builder, problem.arm, wiring.theta)
        else:
            scene_graph = _find_scene_graph(builder)
        params = MeshcatVisualizerParams()
        params.role = Role.kIllustration
        params.prefix = ROBOT_PREFIX
        params.publish_period = self.publish_period
        params.delete_on_initialization_event = False
        self.visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
        duration = wiring.scenario.duration
        self._draw_constraint(problem.constraint)
        self._draw_path(wiring.trajectory.path, duration)
        if self.camera:
            meshcat.SetCameraPose(np.array(CAMERA_POSITION), np.array(CAMERA_TARGET))
        if self.record:
            # Frames at the visualizer's rate; the markers add theirs on the same clock.
            self.visualizer.StartRecording(set_transforms_while_recording=True)
        period = self.trace_period
        if period is None:
            period = max(4 * self.publish_period, duration / 400.0)
        # On the animation's frame grid, so every marker update lands on a frame.
        period = max(1, round(period / self.publish_period)) * self.publish_period
        markers = builder.AddSystem(MarkerSystem(meshcat, problem.arm, period, record=self.record))
        builder.Connect(wiring.theta, markers.theta_input)
        builder.Connect(wiring.trajectory.GetOutputPort("p_d"), markers.p_d_input)
        self.markers = markers
        if self.debug:
            self._add_drawings(wiring, period)

    def _add_drawings(self, wiring, period: float) -> None:
        """The tube, the ellipsoid, the joints' limits and the indices' chart
        (:mod:`.debug_view`), on the markers' clock."""
        from drake_constrained.laws.problem import ControlProblem
        from drake_constrained.systems.debug_view import DebugDrawings

        scenario = wiring.scenario
        settings = scenario.controller
        tube = settings.kind in ("sqp", "mpc") or (
            settings.kind == "qp" and settings.qp_tracking == "tube"
        )
        # Its own kinematics: the controller's cache stays the controller's.
        problem = ControlProblem.create(wiring.problem.arm, scenario.constraint, scenario.q0)
        drawings = wiring.builder.AddSystem(
            DebugDrawings(
                self.meshcat,
                problem,
                period,
                scenario.duration,
                delta=settings.delta if tube else None,
                record=self.record,
            )
        )
        wiring.builder.Connect(wiring.theta, drawings.theta_input)
        wiring.builder.Connect(wiring.trajectory.GetOutputPort("p_d"), drawings.p_d_input)
        self.drawings = drawings

    def _draw_constraint(self, constraint) -> None:
        draw_constraint(self.meshcat, constraint)

    def _draw_path(self, path, duration: float) -> None:
        samples = int(min(4000, max(200, 50 * duration)))
        t = np.linspace(0.0, duration, samples + 1)
        p_d = np.column_stack([path.evaluate(float(ti))[0] for ti in t])  # (3, samples+1)
        self.meshcat.SetLine(f"{PATH_PATH}/desired", p_d, 2.0, PATH_RGBA)
        self.meshcat.SetObject(f"{PATH_PATH}/desired_point", Sphere(MARKER_RADIUS), PATH_RGBA)
        self.meshcat.SetTransform(f"{PATH_PATH}/desired_point", RigidTransform(p_d[:, 0]))

    def finish(self) -> None:
        """After the run: stop the recording and publish it (the live page gets
        playback controls). Safe to call twice; does nothing without ``record``."""
        if self._finished or not self.record or self.visualizer is None:
            return
        self.visualizer.StopRecording()
        self.visualizer.PublishRecording()
        self._finished = True

    def static_html(self) -> str:
        """The scene (and the replay, after :meth:`finish`) as one HTML page."""
        return self.meshcat.StaticHtml()

    def save_html(self, path: str | Path) -> Path:
        """Write :meth:`static_html` to ``path``, atomically."""
        from drake_constrained.results import write_text

        return write_text(path, self.static_html())


def add_meshcat(meshcat: Meshcat | None = None, *, record: bool = False, **options) -> MeshcatView:
    """An extra for :func:`~drake_constrained.simulation.simulate` that draws the run
    in ``meshcat`` (a new ``Meshcat`` if ``None``); ``options`` go to
    :class:`MeshcatView`. Call ``finish()`` on it after the run when recording."""
    return MeshcatView(meshcat, record=record, **options)
