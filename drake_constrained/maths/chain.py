"""The arm as a serial chain of revolute joints, evaluated in compiled code.

:class:`Kinematics` asks Drake for two poses and three Jacobians per joint vector
(five pybind calls, ~15 us). A per-step solver evaluates the same few numbers
several times per step, so :class:`CompiledChain` reads the chain's constant
transforms from Drake once and evaluates

    X_WF_1 = X_W,F1,    X_WM_i = X_WF_i Rot(a_i, q_i),    X_WF_i+1 = X_WM_i X_Mi,Fi+1

(F_i / M_i: joint i's frames on its parent / child; a_i its axis in F_i; the
constant X_Mi,Fi+1 covers welds and any non-arm joint at its default position)
in a numba kernel. World-frame Jacobian columns of a point p moved by joint i are
z_i x (p - o_i), z_i = R_WF_i a_i and o_i F_i's origin (on the axis). Results agree
with Drake's to round-off (tests: 1e-13).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from drake_constrained.maths.robot import Arm


class ChainData(NamedTuple):
    """The constants of the chain (world frame W, metres), in the order of
    :func:`chain_kinematics`' arguments after q (so ``chain_kinematics(q, *data)``).

    Attributes:
        R_pre, p_pre: (n + 1, 3, 3), (n + 1, 3): X_W,F1, X_M1,F2, ..., X_Mn,E.
        axes: (n, 3) joint axes a_i in F_i (unit).
        k: the constraint joint (1-based); p_KC (3,) the constraint point in F_k = M_k.
    """

    R_pre: np.ndarray
    p_pre: np.ndarray
    axes: np.ndarray
    k: int
    p_KC: np.ndarray


def chain_data(arm: Arm) -> ChainData:
    """The chain's constant transforms, read from the plant at its defaults."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm.full_positions(np.zeros(arm.n)))
    frames = [arm.world_frame]
    for joint in arm.joints:
        frames += [joint.frame_on_parent(), joint.frame_on_child()]
    frames.append(arm.end_effector_frame)
    R_pre = np.empty((arm.n + 1, 3, 3))
    p_pre = np.empty((arm.n + 1, 3))
    for i in range(arm.n + 1):
        X = plant.CalcRelativeTransform(context, frames[2 * i], frames[2 * i + 1])
        R_pre[i] = X.rotation().matrix()
        p_pre[i] = X.translation()
    axes = np.array([joint.revolute_axis() for joint in arm.joints], dtype=float)
    return ChainData(
        R_pre=R_pre,
        p_pre=p_pre,
        axes=axes,
        k=int(arm.k),
        p_KC=np.asarray(arm.spec.constraint_offset, dtype=float),
    )


@njit(cache=True)
def axis_rotation(a, angle):
    """Rot(a, angle) for a unit axis, in Eigen's AngleAxis::toRotationMatrix order
    (the one Drake's RevoluteJoint uses), so the products round alike."""
    R = np.empty((3, 3))
    axis_rotation_into(a, angle, R)
    return R


@njit(cache=True)
def axis_rotation_into(a, angle, R):
    """:func:`axis_rotation` into R (3, 3)."""
    s = np.sin(angle)
    c = np.cos(angle)
    sx, sy, sz = s * a[0], s * a[1], s * a[2]
    cx, cy, cz = (1.0 - c) * a[0], (1.0 - c) * a[1], (1.0 - c) * a[2]
    t = cx * a[1]
    R[0, 1] = t - sz
    R[1, 0] = t + sz
    t = cx * a[2]
    R[0, 2] = t + sy
    R[2, 0] = t - sy
    t = cy * a[2]
    R[1, 2] = t - sx
    R[2, 1] = t + sx
    R[0, 0] = cx * a[0] + c
    R[1, 1] = cy * a[1] + c
    R[2, 2] = cz * a[2] + c


@njit(cache=True)
def compose(R, p, R_b, p_b):
    """X_a X_b for X = (R, p): (R R_b, p + R p_b)."""
    R_out = np.zeros((3, 3))
    p_out = p.copy()
    for i in range(3):
        for j in range(3):
            p_out[i] += R[i, j] * p_b[j]
            for m in range(3):
                R_out[i, j] += R[i, m] * R_b[m, j]
    return R_out, p_out


@njit(cache=True)
def _rotate_into(R, R_b, out):
    """out = R R_b, each entry summed as :func:`compose` sums it (from 0.0, m = 0,
    1, 2), without its allocations."""
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += R[i, m] * R_b[m, j]
            out[i, j] = acc


@njit(cache=True)
def _translate_into(R, p, p_b, out):
    """out = p + R p_b, summed as :func:`compose` sums it (from p, j = 0, 1, 2)."""
    for i in range(3):
        acc = p[i]
        for j in range(3):
            acc += R[i, j] * p_b[j]
        out[i] = acc


@njit(cache=True)
def _cross_column(z, p, o, J, column):
    d0, d1, d2 = p[0] - o[0], p[1] - o[1], p[2] - o[2]
    J[0, column] = z[1] * d2 - z[2] * d1
    J[1, column] = z[2] * d0 - z[0] * d2
    J[2, column] = z[0] * d1 - z[1] * d0


@njit(cache=True)
def chain_kinematics(q, R_pre, p_pre, axes, k, p_KC):
    """(Z, p_WE, Jv_WE, J_kp, p_WC, Jv_WC) at q [rad], all in W [m]:
    Z (3, n) joint axes, Jv_WE (3, n), J_kp and Jv_WC (3, k) over theta_1..k.

    :func:`compose`'s sums in its order, on a few buffers swapped from joint to
    joint (its allocations, ~6 a joint, were half of this kernel's time)."""
    n = q.size
    Z = np.empty((3, n))
    O = np.empty((3, n))
    frames = np.empty((4, 3, 3))  # X_W of the current frame, the next, Rot(a_i, q_i), R_K
    points = np.zeros((3, 3))  # p of the current frame, the next, p_K
    R, R_next, turn, R_K = frames[0], frames[1], frames[2], frames[3]
    p, p_next, p_K = points[0], points[1], points[2]
    for i in range(3):
        for j in range(3):
            R[i, j] = 1.0 if i == j else 0.0
            R_K[i, j] = R[i, j]
    for i in range(n):
        _rotate_into(R, R_pre[i], R_next)
        _translate_into(R, p, p_pre[i], p_next)
        R, R_next = R_next, R
        p, p_next = p_next, p
        for x in range(3):
            Z[x, i] = R[x, 0] * axes[i, 0] + R[x, 1] * axes[i, 1] + R[x, 2] * axes[i, 2]
            O[x, i] = p[x]
        axis_rotation_into(axes[i], q[i], turn)
        _rotate_into(R, turn, R_next)
        R, R_next = R_next, R
        if i == k - 1:
            for x in range(3):
                p_K[x] = p[x]
                for y in range(3):
                    R_K[x, y] = R[x, y]
    p_E = np.empty(3)
    _translate_into(R, p, p_pre[n], p_E)
    p_C = np.empty(3)
    for x in range(3):
        p_C[x] = p_K[x] + (R_K[x, 0] * p_KC[0] + R_K[x, 1] * p_KC[1] + R_K[x, 2] * p_KC[2])
    Jv_E = np.empty((3, n))
    J_kp = np.empty((3, k))
    Jv_C = np.empty((3, k))
    for i in range(n):
        _cross_column(Z[:, i], p_E, O[:, i], Jv_E, i)
        if i < k:
            _cross_column(Z[:, i], p_K, O[:, i], J_kp, i)
            _cross_column(Z[:, i], p_C, O[:, i], Jv_C, i)
    return Z, p_E, Jv_E, J_kp, p_C, Jv_C


class CompiledChain:
    """:func:`chain_kinematics` bound to one arm's :class:`ChainData`."""

    def __init__(self, arm: Arm):
        self.data = chain_data(arm)

    def at(self, q: np.ndarray):
        """(Z, p_WE, Jv_WE, J_kp, p_WC, Jv_WC) at q [rad]; see :func:`chain_kinematics`."""
        return chain_kinematics(np.ascontiguousarray(q, dtype=float), *self.data)
