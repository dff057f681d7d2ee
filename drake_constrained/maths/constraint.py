"""The constraint on a point of the chain (the paper's eqs. 7-13).

The constraint point C sits on link k at p_KC (F_c has F_k's orientation). A
constraint is H V_c^B = 0 with H (m x 6) acting on F_c's body twist in the
paper's [v; omega] order, which gives the constraint Jacobian (eq. 10)

    A(theta_1..k) = H Phi_{c,k} J_k^B        (m x k)

and the constraint-consistent joint velocities theta_dot_1..k = N u_f, N an
orthonormal basis of null(A) (k x (k - m)); see ``docs/formulation.md`` for why N
and not the paper's J_k^B+ Lambda^#.

Four kinds share that A:

``plane`` (default)
    C stays on the world-fixed plane through p_WC(theta0) with normal
    n = R_WC(theta0) h, h = H's linear part (m = 1). Holonomic:
    f(theta) = n . (p_WC(theta) - p_WC(theta0)) [m].
``point``
    C is held in m <= 3 world directions D = R_WC(theta0) H_v^T (a plane for
    m = 1, a line for m = 2, a pinned point for m = 3). Holonomic, f = D^T Δp [m].
``body``
    the paper's letter: H fixed in the moving F_c, a velocity constraint that is
    in general not integrable; it has no position residual.
``rcm``
    a remote centre of motion (a rigid port, the surgery case): the fixed point
    P = p_WC(theta0) stays on the link's line through C, and C may slide along
    it. The rows h_i of H (m <= 2, in F_c) are the directions across that line;
    f_i = (R_WC h_i) . (P - p_WC) [m], holonomic, and
    A_i = (u_i x d)^T Jw_WC - u_i^T Jv_WC with u_i = R_WC h_i, d = P - p_WC,
    i.e. H(theta) = [-h_i^T, (h_i x d_C)^T] in F_c.

For the holonomic kinds A = D^T Jv_WC[:, :k] is what H(theta) Phi J_k^B gives
with H(theta) = [(R_WC^T D)^T, 0]; tests check the two agree.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.maths._linalg import skew_stack, svd
from drake_constrained.maths.kinematics import (
    Configuration,
    angular_jacobian_derivative,
    position_jacobian_derivative,
)


class ConstraintKind(str, enum.Enum):
    PLANE = "plane"
    POINT = "point"
    BODY = "body"
    RCM = "rcm"


def skew(r: np.ndarray) -> np.ndarray:
    """[r]x, so that skew(r) @ x = r x x."""
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def adjoint(R_kc: np.ndarray, r_kc: np.ndarray) -> np.ndarray:
    """Phi_{c,k} (6 x 6): maps F_k's body twist [v; omega] to F_c's (eq. 8).

    ``R_kc`` is F_c's orientation in F_k, ``r_kc`` the vector F_k -> F_c in F_k [m].
    """
    Rt = R_kc.T
    Phi = np.zeros((6, 6))
    Phi[:3, :3] = Rt
    Phi[:3, 3:] = -Rt @ skew(r_kc)
    Phi[3:, 3:] = Rt
    return Phi


def default_H(kind: ConstraintKind | str) -> np.ndarray:
    """The paper's H = [1 0 0 0 0 0] (eq. 45); all three translations for ``point``."""
    if ConstraintKind(kind) is ConstraintKind.POINT:
        return np.hstack([np.eye(3), np.zeros((3, 3))])
    if ConstraintKind(kind) is ConstraintKind.RCM:
        return np.hstack([np.eye(3)[:2], np.zeros((2, 3))])  # across F_c's z axis
    return np.array([[1.0, 0, 0, 0, 0, 0]])


@dataclass(frozen=True)
class ConstraintSpec:
    """Data that defines a constraint (a scenario's ``constraint`` section).

    Attributes:
        kind: ``plane``, ``point`` or ``body``.
        H: (m, 6) in F_c, [v; omega] order; ``None`` takes :func:`default_H`.
        gain: k_c [1/s], the drift feedback A theta_dot = -k_c f of the
            velocity-level controllers (holonomic kinds only).
    """

    kind: ConstraintKind = ConstraintKind.PLANE
    H: tuple[tuple[float, ...], ...] | None = None
    gain: float = 10.0

    def H_matrix(self) -> np.ndarray:
        return (
            default_H(self.kind)
            if self.H is None
            else np.atleast_2d(np.asarray(self.H, dtype=float))
        )


def check_H(kind: ConstraintKind, H: np.ndarray, k: int) -> None:
    """Raise :class:`ValidationError` unless H suits the kind and link k."""
    if H.ndim != 2 or H.shape[1] != 6 or H.shape[0] < 1:
        raise ValidationError("constraint.H", H.tolist(), "an m x 6 matrix, m >= 1")
    if not np.all(np.isfinite(H)):
        raise ValidationError("constraint.H", H.tolist(), "finite numbers")
    m = H.shape[0]
    if m > k:
        raise ValidationError(
            "constraint.H", H.tolist(), f"at most k = {k} rows (the joints before the constraint)"
        )
    if np.linalg.matrix_rank(H, tol=1e-9) < m:
        raise ValidationError("constraint.H", H.tolist(), "linearly independent rows")
    if kind is not ConstraintKind.BODY:
        if np.any(H[:, 3:] != 0.0):
            raise ValidationError(
                "constraint.H",
                H.tolist(),
                f"no angular part for the {kind.value} kind (columns 4-6 zero)",
            )
        if m > 3:
            raise ValidationError(
                "constraint.H", H.tolist(), f"at most 3 rows for the {kind.value} kind"
            )
    if kind is ConstraintKind.PLANE and m != 1:
        raise ValidationError(
            "constraint.H", H.tolist(), "one row for the plane kind (use point for m > 1)"
        )
    if kind is ConstraintKind.RCM and m > 2:
        raise ValidationError(
            "constraint.H",
            H.tolist(),
            "at most 2 rows for the rcm kind (directions across the "
            "link's axis, which the point may slide along)",
        )


class Constraint:
    """A constraint instantiated on an arm at the reference configuration ``cfg0``.

    Attributes:
        kind, H (m x 6), m, k.
        holonomic: whether f(theta) exists (``plane``, ``point``, ``rcm``).
        world_directions: A = D_W^T Jv_WC (``plane``, ``point``).
        D_W: (3, m) world directions of ``plane``/``point`` (unit if H's rows are).
        p_WC0: the anchor p_WC(theta0) [m].
        gain: k_c [1/s].
    """

    def __init__(self, spec: ConstraintSpec, cfg0: Configuration):
        kind = ConstraintKind(spec.kind)
        H = spec.H_matrix()
        check_H(kind, H, cfg0.k)
        self.kind = kind
        self.H = H
        self.m = H.shape[0]
        self.k = cfg0.k
        self.gain = float(spec.gain)
        self.holonomic = kind is not ConstraintKind.BODY
        self.world_directions = kind in (ConstraintKind.PLANE, ConstraintKind.POINT)
        # World directions fixed at theta0: (R_WC0 h_i) for each row's linear part.
        self.D_W = cfg0.R_WC @ H[:, :3].T
        #: D_W in C order, for the compiled kernels (one layout, one compilation).
        self.D_W_contiguous = np.ascontiguousarray(self.D_W)
        self.p_WC0 = cfg0.p_WC.copy()

    def residual(self, cfg: Configuration) -> np.ndarray:
        """f(theta) (m,) [m] for the holonomic kinds; zeros for ``body``."""
        if not self.holonomic:
            return np.zeros(self.m)
        if self.kind is ConstraintKind.RCM:
            return (cfg.R_WC @ self.H[:, :3].T).T @ (self.p_WC0 - cfg.p_WC)
        return self.D_W.T @ (cfg.p_WC - self.p_WC0)

    def H_at(self, cfg: Configuration) -> np.ndarray:
        """H at this configuration, in F_c (m x 6): constant for ``body``."""
        if not self.holonomic:
            return self.H
        if self.kind is ConstraintKind.RCM:
            h = self.H[:, :3]
            d_C = cfg.R_WC.T @ (self.p_WC0 - cfg.p_WC)
            return np.hstack([-h, np.cross(h, d_C)])
        return np.hstack([(cfg.R_WC.T @ self.D_W).T, np.zeros((self.m, 3))])

    def jacobian(self, cfg: Configuration) -> np.ndarray:
        """A (m x k): A theta_dot_1..k is H V_c^B (eq. 10)."""
        k = self.k
        if self.world_directions:
            return self.D_W.T @ cfg.Jv_WC[:, :k]
        if self.kind is ConstraintKind.RCM:
            U = cfg.R_WC @ self.H[:, :3].T  # (3, m): u_i
            d = self.p_WC0 - cfg.p_WC
            return np.cross(U, d, axis=0).T @ cfg.Jw_WC[:, :k] - U.T @ cfg.Jv_WC[:, :k]
        R_CW = cfg.R_WC.T
        return self.H[:, :3] @ R_CW @ cfg.Jv_WC[:, :k] + self.H[:, 3:] @ R_CW @ cfg.Jw_WC[:, :k]

    def jacobian_derivative(self, cfg: Configuration) -> np.ndarray:
        """dA[:, j, i] = d A[:, j] / d theta_i, shape (m, k, n)."""
        k, n, m = self.k, cfg.n, self.m
        axes = cfg.axes_W[:, :k]
        Jv = cfg.Jv_WC[:, :k]
        dJv = position_jacobian_derivative(Jv, axes).reshape(3, k * k)  # (3, k k)
        out = np.zeros((m, k, n))
        if self.world_directions:
            out[:, :, :k] = (self.D_W.T @ dJv).reshape(m, k, k)
            return out
        if self.kind is ConstraintKind.RCM:
            out[:, :, :k] = self._rcm_jacobian_derivative(cfg, dJv.reshape(3, k, k))
            return out
        # Body kind: A = H_v R^T Jv + H_w R^T Jw, and d(R^T x)/d theta_i =
        # R^T (dx/d theta_i - z_i x x) for the joints that turn F_c (i <= k).
        Jw = cfg.Jw_WC[:, :k]
        dJw = angular_jacobian_derivative(Jw, axes).reshape(3, k * k)
        # [a, j, i] = z_i x x_j for x = Jv, Jw: skew(z_i) @ x -> [i, a, j].
        Z = skew_stack(axes)
        zx_Jv = (Z @ Jv).transpose(1, 2, 0).reshape(3, k * k)
        zx_Jw = (Z @ Jw).transpose(1, 2, 0).reshape(3, k * k)
        R_CW = cfg.R_WC.T
        Hv_R = self.H[:, :3] @ R_CW
        Hw_R = self.H[:, 3:] @ R_CW
        out[:, :, :k] = (Hv_R @ (dJv - zx_Jv) + Hw_R @ (dJw - zx_Jw)).reshape(m, k, k)
        return out

    def _rcm_jacobian_derivative(self, cfg: Configuration, dJv: np.ndarray) -> np.ndarray:
        """dA[:, j, l] for ``rcm`` (m, k, k), from A_i[j] = (u_i x d).Jw_j - u_i.Jv_j
        with du_i/dtheta_l = z_l x u_i, dd/dtheta_l = -Jv_l (l <= k)."""
        k = self.k
        axes = cfg.axes_W[:, :k]
        Jv, Jw = cfg.Jv_WC[:, :k], cfg.Jw_WC[:, :k]
        dJw = angular_jacobian_derivative(Jw, axes)  # (3, k, k): [:, j, l]
        d = self.p_WC0 - cfg.p_WC
        out = np.empty((self.m, k, k))
        for i, u in enumerate((cfg.R_WC @ self.H[:, :3].T).T):
            zu = np.cross(axes, u[:, None], axis=0)  # (3, k): z_l x u
            out[i] = (
                Jw.T @ np.cross(zu, d[:, None], axis=0)  # ((z_l x u) x d).Jw_j
                - Jw.T @ np.cross(u[:, None], Jv, axis=0)  # (u x dd_l).Jw_j
                + np.einsum("a,ajl->jl", np.cross(u, d), dJw)
                - Jv.T @ zu  # (z_l x u).Jv_j
                - np.einsum("a,ajl->jl", u, dJv)
            )
        return out


def null_space_basis(A: np.ndarray) -> np.ndarray:
    """An orthonormal basis N (k x (k - m)) of null(A), A of full row rank m."""
    m = A.shape[0]
    _, _, Vt = svd(A, full_matrices=True)
    return Vt[m:].T
