"""What the controller sees, drawn in MeshCat: the tube, the ellipsoid, the limits, the indices.

:class:`DebugDrawings` keeps four top-level MeshCat paths, so each has its own
visibility checkbox in MeshCat's control panel (the scene tree of the live page and
of the HTML replay); all in Drake's world frame W (the arm's base frame F_0):

``/tube``
    the tracking tube of the SQP and the QP: a translucent box of half-width delta
    per axis around the desired point p_d(t) (absent for controllers without one).
``/ellipsoid``
    the end-effector manipulability ellipsoid of J_rp (the Jacobian that w_r
    measures, 3 x (n - m)): centred at p_WE, its axes J_rp's left singular vectors,
    its radii the singular values times :data:`ELLIPSOID_SCALE` (a squashed
    ellipsoid shows the singularity coming). ``/ellipsoid/axes`` carries the pose,
    ``/ellipsoid/axes/shape`` the radii as its ``scale``.
``/joint_limits``
    a sphere on each joint's axis (the joint's child-frame origin), coloured by how
    near the joint is to a limit (:func:`~drake_constrained.maths.inspection.limit_proximity`):
    green in the middle of its range, grey half-way, magenta at a limit. Each joint
    ``joint_i`` has one sphere per colour level ``level_L`` (L = 0 .. LEVELS - 1),
    only the current one visible (a replay animates visibility, which every viewer
    plays).
``/indices``
    w_k(t) and w_r(t) as two growing polylines on a chart beside the arm (time to
    the right over the run's duration, height w_k / s_k and w_r / (2 s_r) of
    :data:`CHART_HEIGHT`, s_k the largest w_k over sampled configurations and s_r
    = w_r(theta(0)): :func:`~drake_constrained.laws.problem.index_scales`),
    one segment per drawing period, under ``/indices/w_k`` and ``/indices/w_r``.

Everything is computed from theta by the same kinematics and indices the
controllers use; nothing feeds back into the loop.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from drake_constrained.laws.problem import ControlProblem, index_scales
from drake_constrained.maths.indices import constrained_jacobian, evaluate_indices
from drake_constrained.maths.inspection import ellipsoid_axes, limit_proximity

TUBE_PATH = "/tube"
ELLIPSOID_PATH = "/ellipsoid"
LIMITS_PATH = "/joint_limits"
INDICES_PATH = "/indices"
#: The four toggles, in the order the control panel lists them.
DEBUG_PATHS = (TUBE_PATH, ELLIPSOID_PATH, LIMITS_PATH, INDICES_PATH)

#: Ellipsoid radius per singular value of J_rp [m per (m/s per unit of z)]: 0.15 m
#: for a direction the end effector moves at 1 m/s per unit joint speed.
ELLIPSOID_SCALE = 0.15
#: Smallest drawn radius [m] (a zero scale is no shape to three.js).
MIN_RADIUS = 1e-4
#: Colour levels of the joint spheres and their radius [m].
LEVELS = 5
JOINT_RADIUS = 0.05
#: The chart of the indices: width over the whole run, height [m], and where its
#: origin sits relative to p_WE(theta(0)) [m, W]; its time axis is along
#: CHART_RIGHT (the default camera's right), its values along +z.
CHART_WIDTH = 0.5
CHART_HEIGHT = 0.25
CHART_OFFSET = (-0.25, -0.25, 0.15)
CHART_RIGHT = (math.sqrt(0.5), math.sqrt(0.5), 0.0)

# None of them red (the browser tests find the arm by its red links).
TUBE_RGBA = Rgba(0.2, 0.75, 0.3, 0.25)
ELLIPSOID_RGBA = Rgba(0.95, 0.85, 0.2, 0.4)
W_K_RGBA = Rgba(0.85, 0.75, 0.1, 1.0)
W_R_RGBA = Rgba(0.1, 0.7, 0.9, 1.0)
AXES_RGBA = Rgba(0.3, 0.3, 0.3, 1.0)
FAR_RGB = np.array([0.1, 0.8, 0.1])
NEAR_RGB = np.array([0.9, 0.1, 0.9])


def level_of(proximity: np.ndarray) -> np.ndarray:
    """Colour level 0 .. LEVELS - 1 of each joint's proximity in [0, 1]."""
    return np.minimum((np.asarray(proximity) * LEVELS).astype(int), LEVELS - 1)


def level_rgba(level: int) -> Rgba:
    """Level 0 green .. LEVELS - 1 magenta (red = blue throughout: never red)."""
    s = level / (LEVELS - 1)
    r, g, b = (1 - s) * FAR_RGB + s * NEAR_RGB
    return Rgba(r, g, b, 0.6)


class JointFrames:
    """World positions of each arm joint's child-frame origin (on its axis) [m]."""

    def __init__(self, arm):
        self._arm = arm
        self._plant = arm.plant
        self._context = arm.plant.CreateDefaultContext()
        self._frames = [
            arm.plant.GetJointByName(name).frame_on_child() for name in arm.spec.joint_names
        ]

    def at(self, theta: np.ndarray) -> np.ndarray:
        """(n, 3) joint origins in W at theta [rad]."""
        q = self._plant.GetPositions(self._context)
        q[self._arm.q_indices] = theta
        self._plant.SetPositions(self._context, q)
        return np.array([f.CalcPoseInWorld(self._context).translation() for f in self._frames])


class _Drawn:
    """What one run has drawn: each joint's colour level, the chart's last point,
    the chart's segments."""

    def __init__(self):
        self.levels: np.ndarray | None = None
        self.last_point: tuple | None = None
        self.segments = 0


class DebugDrawings(LeafSystem):
    """Draws the module docstring's items from ``theta`` (n) [rad] and ``p_d`` (3)
    [m, W] every ``period`` [s] (a sink: Meshcat's scene is outside the Context).

    ``delta`` is the tube's half-width [m] (``None``: no tube); ``duration`` [s]
    sets the chart's time axis. With ``record`` every change is keyed at the
    sample's time in the Meshcat recording, as the markers are.

    What a run has drawn (the joints' levels, the chart) is the Context's abstract
    state, a new one per run from an initialisation event (which also sets the
    static objects up again), as for the markers; :meth:`draw` called outside a
    simulation (``inspect --meshcat``) keeps its own.
    """

    def __init__(
        self,
        meshcat: Meshcat,
        problem: ControlProblem,
        period: float,
        duration: float,
        *,
        delta: float | None,
        record: bool,
    ):
        super().__init__()
        self.set_name("meshcat_debug")
        self._meshcat = meshcat
        self._problem = problem
        self._record = record
        self._delta = delta
        self._duration = float(duration)
        self._joints = JointFrames(problem.arm)
        self._own = _Drawn()  # draw() outside a simulation
        scales = index_scales(problem)
        self._scales = (
            scales.w_k if scales.w_k > 0 else 1.0,
            scales.w_r if scales.w_r > 0 else 1.0,
        )
        p0 = problem.kinematics.at(problem.q0).p_WE
        self._chart_origin = p0 + np.asarray(CHART_OFFSET)
        self.theta_input = self.DeclareVectorInputPort("theta", problem.arm.n)
        self.p_d_input = self.DeclareVectorInputPort("p_d", 3)
        self._drawn_index = self.DeclareAbstractState(AbstractValue.Make(_Drawn()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._new_run)
        self.DeclareInitializationPublishEvent(lambda context: self.setup())
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)
        self.setup()

    def segments(self, context=None) -> int:
        """Chart segments drawn so far (per index) in ``context``'s run (None: by
        :meth:`draw` outside a simulation)."""
        return self._drawn(context).segments

    def _drawn(self, context) -> _Drawn:
        if context is None:
            return self._own
        return context.get_abstract_state(self._drawn_index).get_value()

    def _new_run(self, context, state) -> None:
        state.get_mutable_abstract_state(self._drawn_index).set_value(_Drawn())

    def setup(self) -> None:
        """(Re)create the static objects; the moving ones are posed by :meth:`draw`."""
        meshcat = self._meshcat
        for path in DEBUG_PATHS:
            meshcat.Delete(path)
        if self._delta is not None:
            side = 2.0 * self._delta
            meshcat.SetObject(f"{TUBE_PATH}/box", Box(side, side, side), TUBE_RGBA)
        meshcat.SetObject(f"{ELLIPSOID_PATH}/axes/shape", Sphere(1.0), ELLIPSOID_RGBA)
        for i in range(self._problem.arm.n):
            for level in range(LEVELS):
                path = f"{LIMITS_PATH}/joint_{i}/level_{level}"
                meshcat.SetObject(path, Sphere(JOINT_RADIUS), level_rgba(level))
                meshcat.SetProperty(path, "visible", False)
        o = self._chart_origin
        right = np.asarray(CHART_RIGHT) * CHART_WIDTH
        up = np.array([0.0, 0.0, CHART_HEIGHT])
        meshcat.SetLine(
            f"{INDICES_PATH}/axes", np.column_stack([o + up, o, o + right]), 1.0, AXES_RGBA
        )
        self._own = _Drawn()

    def chart_point(self, t: float, w_k: float, w_r: float) -> tuple[np.ndarray, np.ndarray]:
        """Where (t, w_k) and (t, w_r) sit on the chart [m, W]."""
        across = np.asarray(CHART_RIGHT) * CHART_WIDTH * t / self._duration
        base = self._chart_origin + across
        k = base + [0.0, 0.0, CHART_HEIGHT * w_k / self._scales[0]]
        r = base + [0.0, 0.0, 0.5 * CHART_HEIGHT * w_r / self._scales[1]]
        return k, r

    def _publish(self, context):
        # The run's drawn state is the object its Context holds (a publish gets a
        # const Context: the write is to that object, which nothing else reads).
        self.draw(
            context.get_time(),
            self.theta_input.Eval(context),
            self.p_d_input.Eval(context),
            self._drawn(context),
        )

    def draw(
        self, t: float, theta: np.ndarray, p_d: np.ndarray | None, drawn: _Drawn | None = None
    ) -> dict:
        """Pose everything at theta [rad] (and p_d [m], ``None``: no tube, no chart
        point); returns what was drawn (p_WE, R and radii of the ellipsoid, the
        joint levels, w_k, w_r) for the terminal and the tests. ``drawn``: what
        this run drew before (None: the drawings' own, outside a simulation)."""
        drawn = self._own if drawn is None else drawn
        meshcat = self._meshcat
        problem = self._problem
        when = t if self._record else None
        theta = np.asarray(theta, dtype=float)
        cfg = problem.kinematics.at(theta)
        cj = constrained_jacobian(cfg, problem.constraint)
        ind = evaluate_indices(cfg, problem.constraint, jacobian=cj, which=())
        if self._delta is not None and p_d is not None:
            meshcat.SetTransform(f"{TUBE_PATH}/box", RigidTransform(np.asarray(p_d)), when)
        R, radii = ellipsoid_axes(cj.J_rp)
        meshcat.SetTransform(
            f"{ELLIPSOID_PATH}/axes", RigidTransform(RotationMatrix(R), cfg.p_WE), when
        )
        scale = np.maximum(ELLIPSOID_SCALE * radii, MIN_RADIUS)
        meshcat.SetProperty(f"{ELLIPSOID_PATH}/axes/shape", "scale", scale.tolist(), when)
        arm = problem.arm
        levels = level_of(limit_proximity(theta, arm.q_lower, arm.q_upper))
        for i, p in enumerate(self._joints.at(theta)):
            meshcat.SetTransform(f"{LIMITS_PATH}/joint_{i}", RigidTransform(p), when)
            old = None if drawn.levels is None else drawn.levels[i]
            if old != levels[i]:
                if old is not None:
                    meshcat.SetProperty(
                        f"{LIMITS_PATH}/joint_{i}/level_{old}", "visible", False, when
                    )
                elif self._record:
                    for level in range(LEVELS):  # hidden at the start of the replay
                        meshcat.SetProperty(
                            f"{LIMITS_PATH}/joint_{i}/level_{level}", "visible", False, 0.0
                        )
                meshcat.SetProperty(
                    f"{LIMITS_PATH}/joint_{i}/level_{levels[i]}", "visible", True, when
                )
        drawn.levels = levels
        if p_d is not None:
            self._extend_chart(t, ind.w_k, ind.w_r, drawn)
        return {
            "p_WE": cfg.p_WE.copy(),
            "R": R,
            "radii": radii,
            "levels": levels,
            "w_k": float(ind.w_k),
            "w_r": float(ind.w_r),
        }

    def _extend_chart(self, t: float, w_k: float, w_r: float, drawn: _Drawn) -> None:
        point = self.chart_point(t, w_k, w_r)
        if drawn.last_point is not None:
            for name, rgba, a, b in (
                ("w_k", W_K_RGBA, drawn.last_point[0], point[0]),
                ("w_r", W_R_RGBA, drawn.last_point[1], point[1]),
            ):
                path = f"{INDICES_PATH}/{name}/{drawn.segments:05d}"
                self._meshcat.SetLine(path, np.column_stack([a, b]), 2.0, rgba)
                if self._record:
                    self._meshcat.SetProperty(path, "visible", False, 0.0)
                    self._meshcat.SetProperty(path, "visible", True, t)
            drawn.segments += 1
        drawn.last_point = point
