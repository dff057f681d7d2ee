"""The two manipulability indices (eqs. 17-21) and their gradients.

    w_k = sqrt(det(J_kp J_kp^T)),  J_kp (3 x k): F_k's position Jacobian
    w_r = sqrt(det(J_rp J_rp^T)),  J_rp = [J_e1p N | J_e2p]  (3 x (n - m))

Each is computed as the product of the singular values, which is exact to
round-off even at a singularity (sqrt(det) carries ~1e-10 of noise there, as much
as the true value nearby). Both are invariant to the frame the rows are in, so
world-frame rows are used; w_r is invariant to the orthonormal basis N.
Units: m^3 when J has three rows of linear velocity per joint rate.

Gradients are exact: d sigma_i = u_i^T dJ v_i, so
    dw = sum_i (prod_{j != i} sigma_j) u_i^T dJ v_i,
with dJ from the closed-form Jacobian derivatives in :mod:`.kinematics` and, for
w_r, dN = -A^+ dA N (a smooth basis motion; w_r does not care which).

At a kink (the smallest singular value is zero, e.g. theta3 = pi/2 for w_k on
Baxter) the index is not differentiable. ``kink_branch`` picks the subgradient:
+1 / -1 orient the one-sided gradient so that its largest component is positive /
negative, 0 returns the minimum-norm subgradient (the other singular values'
terms only). The choice is deterministic and is reported by the simulations.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from drake_constrained.constraint import Constraint, null_space_basis
from drake_constrained.kinematics import Configuration, position_jacobian_derivative

#: A singular value at or below this fraction of the largest counts as zero (a kink).
KINK_TOLERANCE = 1e-9


class ConstrainedJacobian(NamedTuple):
    """The constrained Jacobian of eq. 17 and what it is built from (world rows).

    Attributes:
        A: (m, k) constraint Jacobian.
        N: (k, k - m) orthonormal basis of null(A).
        S: (n, n - m) blockdiag(N, I): z = [u_f; theta_dot_k+1..n] -> theta_dot.
        J_rp: (3, n - m) = Jv_WE S, rows in W [m/s per unit of z].
    """

    A: np.ndarray
    N: np.ndarray
    S: np.ndarray
    J_rp: np.ndarray


class Indices(NamedTuple):
    """w_k, w_r [m^3] and their gradients with respect to theta [m^3/rad], shape (n,)."""

    w_k: float
    w_r: float
    grad_w_k: np.ndarray
    grad_w_r: np.ndarray


def constrained_jacobian(cfg: Configuration, constraint: Constraint) -> ConstrainedJacobian:
    A = constraint.jacobian(cfg)
    N = null_space_basis(A)
    k, n = cfg.k, cfg.n
    S = np.zeros((n, n - constraint.m))
    S[:k, : k - constraint.m] = N
    S[k:, k - constraint.m:] = np.eye(n - k)
    return ConstrainedJacobian(A=A, N=N, S=S, J_rp=cfg.Jv_WE @ S)


def manipulability(J: np.ndarray) -> float:
    """Product of the singular values of J (= sqrt(det(J J^T)) for a wide J)."""
    return float(np.prod(np.linalg.svd(J, compute_uv=False)))


def manipulability_gradient(J: np.ndarray, dJ: np.ndarray, kink_branch: int = 1
                            ) -> tuple[float, np.ndarray]:
    """w = prod sigma(J) and dw/dtheta, given dJ[:, j, i] = dJ[:, j] / d theta_i.

    See the module docstring for ``kink_branch`` (+1, -1 or 0).
    """
    U, sigma, Vt = np.linalg.svd(J, full_matrices=False)
    r = sigma.size
    # d sigma_i / d theta = u_i^T dJ v_i, for every theta at once: (r, n).
    dsigma = np.einsum("ai,ajl,ij->il", U, dJ, Vt)
    cofactor = np.array([np.prod(np.delete(sigma, i)) for i in range(r)])
    w = float(np.prod(sigma))
    if sigma[-1] <= KINK_TOLERANCE * max(sigma[0], 1e-300):
        one_sided = cofactor[-1] * dsigma[-1]
        if kink_branch == 0:
            one_sided = np.zeros_like(one_sided)
        else:
            lead = one_sided[np.argmax(np.abs(one_sided))]
            if lead != 0.0 and np.sign(lead) != np.sign(kink_branch):
                one_sided = -one_sided
        grad = cofactor[:-1] @ dsigma[:-1] + one_sided
    else:
        grad = cofactor @ dsigma
    return w, grad


def w_k(cfg: Configuration) -> float:
    return manipulability(cfg.J_kp)


def w_r(cfg: Configuration, constraint: Constraint) -> float:
    return manipulability(constrained_jacobian(cfg, constraint).J_rp)


def evaluate_indices(cfg: Configuration, constraint: Constraint, *,
                     kink_branch: int = 1,
                     jacobian: ConstrainedJacobian | None = None) -> Indices:
    """Both indices and their gradients at ``cfg``.

    Pass ``jacobian`` when the caller already has :func:`constrained_jacobian`.
    """
    n, k, m = cfg.n, cfg.k, constraint.m
    axes = cfg.axes_W
    # w_k: J_kp depends on theta_1..k only.
    dJ_kp = np.zeros((3, k, n))
    dJ_kp[:, :, :k] = position_jacobian_derivative(cfg.J_kp, axes[:, :k])
    wk, grad_wk = manipulability_gradient(cfg.J_kp, dJ_kp, kink_branch)

    cj = jacobian if jacobian is not None else constrained_jacobian(cfg, constraint)
    dJv_E = position_jacobian_derivative(cfg.Jv_WE, axes)  # (3, n, n)
    dA = constraint.jacobian_derivative(cfg)  # (m, k, n)
    dN = _null_basis_derivative(np.linalg.pinv(cj.A), dA, cj.N)  # (k, k - m, n)
    dJ_rp = np.empty((3, n - m, n))
    dJ_rp[:, : k - m, :] = (np.einsum("ajl,jc->acl", dJv_E[:, :k, :], cj.N)
                            + np.einsum("aj,jcl->acl", cfg.Jv_WE[:, :k], dN))
    dJ_rp[:, k - m:, :] = dJv_E[:, k:, :]
    wr, grad_wr = manipulability_gradient(cj.J_rp, dJ_rp, kink_branch)
    return Indices(w_k=wk, w_r=wr, grad_w_k=grad_wk, grad_w_r=grad_wr)


def _null_basis_derivative(A_pinv: np.ndarray, dA: np.ndarray, N: np.ndarray) -> np.ndarray:
    """dN[:, c, i] = -(A^+ dA_i N)[:, c], with dA_i = dA[:, :, i]; shape (k, k - m, n)."""
    return -np.einsum("ja,abl,bc->jcl", A_pinv, dA, N)
