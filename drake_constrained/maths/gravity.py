"""Gravity's generalised forces on the arm's joints and their derivative in q, compiled.

Drake's ``CalcGravityGeneralizedForces`` is one pybind call (~5-10 us from Python);
its derivative by differences is n + 1 of them, and on an AutoDiffXd plant one call
costs more than those (~230 us on Baxter's arm). On a serial chain of revolute joints
both follow in closed form from the chain's frames (:mod:`.chain`'s constants): with
z_i joint i's axis and o_i a point on it (F_i's origin) in W, m_j and s_j = sum over
the bodies rigidly moved by M_j (joint j's child frame, up to the next arm joint) of
m_b p_WBcm [kg, kg m], and the subtree's M_i = sum_{j >= i} m_j, S_i = sum_{j >= i} s_j,

    tau_g,i = g . (z_i x r_i),   r_i = S_i - M_i o_i          (g: the gravity vector),

since joint i's column of a point c's Jacobian is z_i x (c - o_i). Joint j turns
about z_j through o_j; what it moves rigidly turns with it (a free vector w turns
by z_j x w), so

    d tau_g,i / dq_j = g . (z_j x (z_i x r_i))    for j <= i (z_i and r_i both move),
                     = g . (z_i x (z_j x r_j))    for j > i  (S_i moves by z_j x r_j).

Agrees with Drake's to round-off (tests: the value against
``CalcGravityGeneralizedForces``, the derivative against central differences of it).
Units: N m, N m/rad; the arm's joints in chain order (plant velocities ``v_indices``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from pydrake.multibody.tree import BodyIndex

from drake_constrained.maths.chain import axis_rotation, chain_data, compose
from drake_constrained.maths.robot import Arm


class GravityData(NamedTuple):
    """The chain's constants for :func:`chain_gravity` (W, metres, kilograms), in
    the order of its arguments after q (so ``chain_gravity(q, *data)``).

    Attributes:
        R_pre, p_pre, axes: :class:`~drake_constrained.maths.chain.ChainData`'s.
        masses: (n,) m_j, the mass rigidly moved by M_j [kg].
        moments: (n, 3) that mass's first moment about M_j's origin, in M_j [kg m].
        gravity: (3,) the plant's gravity vector in W [m/s^2].
    """

    R_pre: np.ndarray
    p_pre: np.ndarray
    axes: np.ndarray
    masses: np.ndarray
    moments: np.ndarray
    gravity: np.ndarray


def lumped_bodies(arm: Arm, context) -> list[tuple[int, object, object]]:
    """(j, X_MB, body) for every body an arm joint moves: j the last arm joint that
    moves it (0-based; a body no arm joint moves is the base's, which nothing
    turns), X_MB its body frame's pose in M_j (joint j's child frame) at the
    plant's positions in ``context``."""
    plant = arm.plant
    moved = [set(plant.GetBodiesKinematicallyAffectedBy([joint.index()])) for joint in arm.joints]
    bodies = []
    for index in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(index))
        owners = [i for i, moves in enumerate(moved) if body.index() in moves]
        if owners:
            j = max(owners)
            frame = arm.joints[j].frame_on_child()
            bodies.append((j, plant.CalcRelativeTransform(context, frame, body.body_frame()), body))
    return bodies


def gravity_data(arm: Arm) -> GravityData:
    """The masses and first moments per arm joint, read from the plant at its
    defaults (:func:`lumped_bodies`)."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(np.zeros(arm.n)))
    chain = chain_data(arm)
    masses = np.zeros(arm.n)
    moments = np.zeros((arm.n, 3))
    for j, X_MB, body in lumped_bodies(arm, context):
        mass = body.default_mass()
        masses[j] += mass
        moments[j] += mass * (X_MB @ np.asarray(body.default_com()))
    return GravityData(
        R_pre=chain.R_pre,
        p_pre=chain.p_pre,
        axes=chain.axes,
        masses=masses,
        moments=moments,
        gravity=np.asarray(plant.gravity_field().gravity_vector(), dtype=float),
    )


@njit(cache=True)
def _cross_into(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def _g_cross(g, a, b):
    """g . (a x b)."""
    return (
        g[0] * (a[1] * b[2] - a[2] * b[1])
        + g[1] * (a[2] * b[0] - a[0] * b[2])
        + g[2] * (a[0] * b[1] - a[1] * b[0])
    )


@njit(cache=True)
def chain_gravity(q, R_pre, p_pre, axes, masses, moments, gravity):
    """(tau_g (n,) [N m], d tau_g / dq (n, n) [N m/rad]) at q [rad] (module docstring)."""
    n = q.size
    Z = np.empty((n, 3))
    O = np.empty((n, 3))
    s = np.empty((n, 3))
    R = np.eye(3)
    p = np.zeros(3)
    origin = np.zeros(3)
    for i in range(n):
        R, p = compose(R, p, R_pre[i], p_pre[i])
        R, _ = compose(R, p, axis_rotation(axes[i], q[i]), origin)
        for x in range(3):
            # R_WM_i a_i = R_WF_i a_i: the axis is fixed by its own rotation.
            Z[i, x] = R[x, 0] * axes[i, 0] + R[x, 1] * axes[i, 1] + R[x, 2] * axes[i, 2]
            O[i, x] = p[x]
            s[i, x] = masses[i] * p[x] + (
                R[x, 0] * moments[i, 0] + R[x, 1] * moments[i, 1] + R[x, 2] * moments[i, 2]
            )
    r = np.empty((n, 3))
    w = np.empty((n, 3))
    v = np.empty((n, 3))
    S = np.zeros(3)
    mass = 0.0
    for i in range(n - 1, -1, -1):
        mass += masses[i]
        for x in range(3):
            S[x] += s[i, x]
            r[i, x] = S[x] - mass * O[i, x]
    tau = np.empty(n)
    dtau = np.empty((n, n))
    for i in range(n):
        _cross_into(Z[i], r[i], w[i])
        tau[i] = gravity[0] * w[i, 0] + gravity[1] * w[i, 1] + gravity[2] * w[i, 2]
    for j in range(n):
        _cross_into(Z[j], r[j], v[j])
    for i in range(n):
        for j in range(n):
            if j <= i:
                dtau[i, j] = _g_cross(gravity, Z[j], w[i])
            else:
                dtau[i, j] = _g_cross(gravity, Z[i], v[j])
    return tau, dtau


class CompiledGravity:
    """:func:`chain_gravity` bound to one arm's :class:`GravityData`."""

    def __init__(self, arm: Arm):
        self.data = gravity_data(arm)

    def at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tau_g [N m], d tau_g / dq [N m/rad]) at the arm's q [rad]."""
        return chain_gravity(np.ascontiguousarray(q, dtype=float), *self.data)
