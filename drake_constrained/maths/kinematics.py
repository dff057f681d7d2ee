"""Kinematics of the arm at one configuration, evaluated once and shared.

:class:`Kinematics` owns a plant context; :meth:`Kinematics.at` evaluates the
frames the paper uses (F_k, F_c, F_e) at a joint vector and returns a frozen
:class:`Configuration` that every consumer (constraint, indices, controllers)
reads. The last configuration is cached, so asking twice for the same q costs
one comparison.

Frames and order. W is the arm's base frame (welded to Drake's world). All
Jacobians here are *world-frame*: ``Jv_WX`` (3 x n) maps theta_dot to the linear
velocity of X's origin, ``Jw_WX`` (3 x n) to X's angular velocity, both expressed
in W. The paper's body Jacobians in [v; omega] order are
``body_jacobian(cfg, "E")`` etc.: [R_WX^T Jv_WX; R_WX^T Jw_WX].

Derivatives of Jacobians (used by the index gradients) are closed forms for
revolute chains, with z_i the axis of joint i in W:
    d Jv_j(p) / d theta_i = z_min(i,j) x Jv_max(i,j)(p)
    d Jw_j    / d theta_i = z_i x z_j  for i < j (j on the chain of the body), else 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable

from drake_constrained.maths._linalg import skew_stack
from drake_constrained.maths.robot import Arm


@dataclass(frozen=True, eq=False)
class Configuration:
    """The kinematics of the arm at one joint vector q (world frame W, metres).

    Attributes:
        q: joint angles [rad], shape (n,).
        k: the constraint joint (1-based).
        p_WE, R_WE: end-effector point and orientation.
        p_WK, R_WK: F_k's origin and orientation.
        p_WC, R_WC: the constraint point and F_c's orientation (R_KC = I).
        Jv_WE, Jw_WE: (3, n) end-effector Jacobians. Column i of Jw_WE is joint
            i's axis z_i in W (every joint is upstream of E).
        Jv_WK, Jv_WC, Jw_WC: (3, n); columns past k are zero.
    """

    q: np.ndarray
    k: int
    p_WE: np.ndarray
    R_WE: np.ndarray
    p_WK: np.ndarray
    R_WK: np.ndarray
    p_WC: np.ndarray
    R_WC: np.ndarray
    Jv_WE: np.ndarray
    Jw_WE: np.ndarray
    Jv_WK: np.ndarray
    Jv_WC: np.ndarray
    Jw_WC: np.ndarray

    @property
    def n(self) -> int:
        return self.q.size

    @property
    def axes_W(self) -> np.ndarray:
        """(3, n) joint axes z_i in W."""
        return self.Jw_WE

    @property
    def J_kp(self) -> np.ndarray:
        """(3, k) position Jacobian of F_k over theta_1..k (world rows)."""
        return self.Jv_WK[:, : self.k]


def _pair_indices(c: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat gathers over the (j, i) grid of a c-column Jacobian derivative, cached
    per c (the grids never change): ``pairs[a * c + b] = z_a x J_b`` is read at
    (lo, hi) = (min(i, j), max(i, j)) for positions and at (i, j), zeroed on
    i >= j, for angular velocities."""
    cached = _PAIR_CACHE.get(c)
    if cached is None:
        j, i = np.divmod(np.arange(c * c), c)  # flat index j * c + i
        position = np.minimum(i, j) * c + np.maximum(i, j)
        angular = np.where(i < j, i * c + j, c * c)  # c * c: a zero column
        cached = (position, angular)
        _PAIR_CACHE[c] = cached
    return cached


_PAIR_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _all_pair_crosses(axes: np.ndarray, J: np.ndarray) -> np.ndarray:
    """(3, c * c) with column a * c + b = z_a x J_b: one batched 3 x 3 product."""
    c = J.shape[1]
    # skew_stack(axes) @ J: [a, :, b] = z_a x J_b.
    return (skew_stack(axes) @ J).transpose(1, 0, 2).reshape(3, c * c)


def position_jacobian_derivative(Jv: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """dJ[:, j, i] = d Jv[:, j] / d theta_i for a point's (3, c) position Jacobian.

    ``axes`` holds the joint axes z (3, c) in the frame Jv is expressed in. Columns
    of Jv for joints that do not move the point must be zero.
    """
    c = Jv.shape[1]
    position, _ = _pair_indices(c)
    # dJ[:, j, i] = z_lo x Jv_hi; axis 0 carries the xyz components.
    return _all_pair_crosses(axes, Jv)[:, position].reshape(3, c, c)


def angular_jacobian_derivative(Jw: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """dJ[:, j, i] = d Jw[:, j] / d theta_i for a body's (3, c) angular Jacobian."""
    c = Jw.shape[1]
    _, angular = _pair_indices(c)
    pairs = np.zeros((3, c * c + 1))
    pairs[:, :-1] = _all_pair_crosses(axes, Jw)
    return pairs[:, angular].reshape(3, c, c)


class Kinematics:
    """Evaluates :class:`Configuration` objects on a plant context of its own.

    One instance per consumer thread; a controller keeps one and calls
    :meth:`at` once per configuration.
    """

    def __init__(self, arm: Arm):
        self.arm = arm
        self._plant = arm.plant
        self._context = arm.plant.CreateDefaultContext()
        self._frame_E = arm.end_effector_frame
        self._frame_K = arm.constraint_link_frame
        self._frame_W = arm.world_frame
        self._p_KC = np.asarray(arm.spec.constraint_offset, dtype=float)
        self._zero = np.zeros(3)
        self._v_indices = arm.v_indices
        self._select = not np.array_equal(arm.v_indices, np.arange(arm.plant.num_velocities()))
        # The plant's q is the arm's q (no other joints): skip full_positions.
        self._q_is_arm = arm.plant.num_positions() == arm.n and np.array_equal(
            arm.q_indices, np.arange(arm.n)
        )
        self._jacobian_wrt = JacobianWrtVariable.kV
        self._k = arm.k
        self._last: Configuration | None = None
        self._last_key = b""

    def _arm_columns(self, J: np.ndarray) -> np.ndarray:
        return J[:, self._v_indices] if self._select else J

    def at(self, q: np.ndarray) -> Configuration:
        """The configuration at ``q`` [rad] (cached: the same q returns the same object).

        The cache compares the bytes of q (bitwise-equal inputs give equal outputs).
        This runs several times per solver iterate, so it is written for the
        interpreter: few attribute look-ups and a :class:`Configuration` built
        without the frozen dataclass's per-field ``__setattr__``.
        """
        q = np.array(q, dtype=float)
        key = q.tobytes()
        last = self._last
        if last is not None and key == self._last_key:
            return last
        plant, ctx = self._plant, self._context
        plant.SetPositions(ctx, q if self._q_is_arm else self.arm.full_positions(q))
        W, w, zero = self._frame_W, self._jacobian_wrt, self._zero
        frame_K = self._frame_K
        X_WE = plant.CalcRelativeTransform(ctx, W, self._frame_E)
        X_WK = plant.CalcRelativeTransform(ctx, W, frame_K)
        J_E = plant.CalcJacobianSpatialVelocity(ctx, w, self._frame_E, zero, W, W)
        J_K = plant.CalcJacobianSpatialVelocity(ctx, w, frame_K, zero, W, W)
        # C is fixed on link k at p_KC: Drake's Jacobian of that point of F_k gives
        # v_C = v_K + omega_K x p_KC (one cached-kinematics call, ~1 us).
        J_C = plant.CalcJacobianSpatialVelocity(ctx, w, frame_K, self._p_KC, W, W)
        if self._select:
            J_E, J_K, J_C = (self._arm_columns(J) for J in (J_E, J_K, J_C))
        R_WK = X_WK.rotation().matrix()
        p_WK = X_WK.translation()
        cfg = object.__new__(Configuration)
        cfg.__dict__.update(
            q=q,
            k=self._k,
            p_WE=X_WE.translation(),
            R_WE=X_WE.rotation().matrix(),
            p_WK=p_WK,
            R_WK=R_WK,
            p_WC=p_WK + R_WK @ self._p_KC,
            R_WC=R_WK,
            Jv_WE=J_E[3:],
            Jw_WE=J_E[:3],
            Jv_WK=J_K[3:],
            Jv_WC=J_C[3:],
            Jw_WC=J_K[:3],
        )
        self._last = cfg
        self._last_key = key
        return cfg


def body_jacobian(cfg: Configuration, frame: str) -> np.ndarray:
    """The paper's body Jacobian J_X^B (6 x n, [v; omega], expressed in F_X).

    ``frame`` is "E" (end-effector), "K" (F_k) or "C" (constraint point F_c).
    """
    if frame == "E":
        R, Jv, Jw = cfg.R_WE, cfg.Jv_WE, cfg.Jw_WE
    elif frame == "K":
        R, Jv, Jw = cfg.R_WK, cfg.Jv_WK, cfg.Jw_WC
    elif frame == "C":
        R, Jv, Jw = cfg.R_WC, cfg.Jv_WC, cfg.Jw_WC
    else:
        raise ValueError(f"frame must be 'E', 'K' or 'C', not {frame!r}")
    return np.vstack([R.T @ Jv, R.T @ Jw])
