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

from drake_constrained.maths._compiled_indices import world_indices
from drake_constrained.maths._linalg import singular_values, skew_stack, svd
from drake_constrained.maths.constraint import Constraint, null_space_basis
from drake_constrained.maths.kinematics import Configuration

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
    A, N, J_rp = _constrained_parts(cfg, constraint)
    k, n, m = cfg.k, cfg.n, constraint.m
    S = np.zeros((n, n - m))
    S[:k, : k - m] = N
    S[k:, k - m :] = _identity(n - k)
    return ConstrainedJacobian(A=A, N=N, S=S, J_rp=J_rp)


def _constrained_parts(
    cfg: Configuration, constraint: Constraint
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, N, J_rp) of :func:`constrained_jacobian` without S (which
    :func:`evaluate_indices` does not read)."""
    A = constraint.jacobian(cfg)
    N = null_space_basis(A)
    k = cfg.k
    Jv_WE = cfg.Jv_WE
    # J_rp = Jv_WE S without the product by the identity block.
    J_rp = np.empty((3, Jv_WE.shape[1] - constraint.m))
    J_rp[:, : k - constraint.m] = Jv_WE[:, :k] @ N
    J_rp[:, k - constraint.m :] = Jv_WE[:, k:]
    return A, N, J_rp


def _identity(size: int) -> np.ndarray:
    identity = _IDENTITIES.get(size)
    if identity is None:
        identity = _IDENTITIES[size] = np.eye(size)
        identity.flags.writeable = False
    return identity


_IDENTITIES: dict[int, np.ndarray] = {}


def manipulability(J: np.ndarray) -> float:
    """Product of the singular values of J (= sqrt(det(J J^T)) for a wide J)."""
    w = 1.0
    for value in singular_values(J).tolist():  # floats: r <= 3, no numpy call
        w *= value
    return w


def _cofactors(values: list[float]) -> np.ndarray:
    """prod_{j != i} sigma_j for each i, without dividing (exact at a zero).

    Plain floats: r <= 3 here, where numpy's per-call cost dominates."""
    r = len(values)
    if r == 3:  # the usual case (3-row Jacobians): the same products, unrolled
        s0, s1, s2 = values
        return np.array([s2 * s1, s0 * s2, s0 * s1])
    before = [1.0] * r
    after = [1.0] * r
    for i in range(1, r):
        before[i] = before[i - 1] * values[i - 1]
        after[r - 1 - i] = after[r - i] * values[r - i]
    return np.array([b * a for b, a in zip(before, after, strict=True)])


def _singular_value_weights(J: np.ndarray):
    """(sigma, cofactors, M) with M[i] = u_i v_i^T (r, rows, cols): d sigma_i is
    the contraction of M[i] with dJ. sigma is a list of floats (descending)."""
    U, sigma, Vt = svd(J)
    M = U.T[:, :, None] * Vt[:, None, :]
    values = sigma.tolist()
    return values, _cofactors(values), M


def _combine(
    sigma: list[float], cofactor: np.ndarray, dsigma: np.ndarray, kink_branch: int
) -> tuple[float, np.ndarray]:
    """w = prod sigma and its (sub)gradient from d sigma_i / d theta (r, n)."""
    w = 1.0
    for value in sigma:
        w *= value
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


def manipulability_gradient(
    J: np.ndarray, dJ: np.ndarray, kink_branch: int = 1
) -> tuple[float, np.ndarray]:
    """w = prod sigma(J) and dw/dtheta, given dJ[:, j, i] = dJ[:, j] / d theta_i.

    See the module docstring for ``kink_branch`` (+1, -1 or 0).
    """
    sigma, cofactor, M = _singular_value_weights(J)
    r = len(sigma)
    # d sigma_i / d theta = u_i^T dJ v_i, for every theta at once: (r, n).
    dsigma = M.reshape(r, -1) @ dJ.reshape(-1, dJ.shape[-1])
    return _combine(sigma, cofactor, dsigma, kink_branch)


def w_k(cfg: Configuration) -> float:
    return manipulability(cfg.J_kp)


def w_r(cfg: Configuration, constraint: Constraint) -> float:
    return manipulability(constrained_jacobian(cfg, constraint).J_rp)


#: What :func:`evaluate_indices` can be asked for (its ``which``).
INDEX_NAMES = ("w_k", "w_r")


def evaluate_indices(
    cfg: Configuration,
    constraint: Constraint,
    *,
    kink_branch: int = 1,
    jacobian: ConstrainedJacobian | None = None,
    which: tuple[str, ...] = INDEX_NAMES,
    compiled: bool = False,
) -> Indices:
    """Both indices and their gradients at ``cfg`` (numpy, every constraint kind).

    Pass ``jacobian`` when the caller already has :func:`constrained_jacobian`.
    ``which`` names the gradients wanted (default both); an index left out still
    has its value, and its gradient is returned as zeros (a caller that weighs it
    by 0, e.g. the SQP at alpha = 0 or 1, skips its cost). ``compiled``: the same
    by the compiled kernel where it applies (:func:`_indices_compiled`).

    Implementation: dw = sum_i c_i u_i^T dJ v_i is a contraction of dJ with
    M_i = u_i v_i^T, so the (3, n - m, n) dJ_rp and the (k, k - m, n) dN are never
    formed. With J_rp = [J_E1 N | J_E2] and dN_l = -A^+ dA_l N,

        u^T dJ_rp,l v = <M1 N^T | M2, dJv_E[:, :, l]> - <A^+T J_E1^T M1 N^T, dA_l>

    (M1, M2: M's first k - m and last n - k columns; <,> the Frobenius product).
    Every Jacobian derivative needed (of Jv_WE, J_kp and, for the holonomic
    kinds, Jv_WC whose dA = D^T dJv_WC) comes from one batched product
    [z_a]x [Jv_WE | J_kp | Jv_WC,1..k] and one gather (:func:`_derivative_gather`);
    for w_r the two contractions are one product with stacked weights.
    """
    want_k, want_r = _wanted(which)
    if compiled and jacobian is None and constraint.world_directions:
        return _indices_compiled(cfg, constraint, kink_branch, want_k, want_r)
    n, k, m = cfg.n, cfg.k, constraint.m
    if jacobian is not None:
        A, N, J_rp = jacobian.A, jacobian.N, jacobian.J_rp
    else:
        A, N, J_rp = _constrained_parts(cfg, constraint)
    J_kp = cfg.J_kp
    if not (want_k or want_r):
        zeros = np.zeros(n)
        return Indices(
            w_k=manipulability(J_kp),
            w_r=manipulability(J_rp),
            grad_w_k=zeros,
            grad_w_r=zeros.copy(),
        )
    # The fast path for A = D_W^T Jv_WC (plane, point); others use dA directly.
    holonomic = constraint.world_directions
    # All pair crosses z_a x J_b in one product; a zero column feeds the zero entries.
    columns = np.zeros((3, n + 2 * k + 1))  # [Jv_WE | J_kp | Jv_WC[:, :k] | 0]
    columns[:, :n] = cfg.Jv_WE
    columns[:, n : n + k] = J_kp
    columns[:, n + k : n + 2 * k] = cfg.Jv_WC[:, :k]
    pairs = (skew_stack(cfg.axes_W) @ columns).reshape(-1)  # [a, x, b] flat
    rows_r, gather = _derivative_gather(n, k, holonomic)
    derivatives = pairs[gather]
    # (3 * (n + k), n): rows x (n + k) + j: dJv_E[x, j, :] (j < n), then dJv_C[x, j - n, :].
    D_r = derivatives[: rows_r * n].reshape(rows_r, n)
    D_k = derivatives[rows_r * n :].reshape(3 * k, k)  # rows x k + j: dJ_kp[x, j, :]

    if want_k:
        sigma, cofactor, M = _singular_value_weights(J_kp)
        r = len(sigma)
        dsigma = np.zeros((r, n))
        dsigma[:, :k] = M.reshape(r, 3 * k) @ D_k
        wk, grad_wk = _combine(sigma, cofactor, dsigma, kink_branch)
    else:
        wk, grad_wk = manipulability(J_kp), np.zeros(n)

    if not want_r:
        return Indices(w_k=wk, w_r=manipulability(J_rp), grad_w_k=grad_wk, grad_w_r=np.zeros(n))
    sigma, cofactor, M = _singular_value_weights(J_rp)  # M: (r, 3, n - m)
    r = len(sigma)
    width = rows_r // 3  # n + k (holonomic) or n
    weights = np.empty((r, 3, width))
    weights[:, :, :k] = M[:, :, : k - m] @ N.T
    weights[:, :, k:n] = M[:, :, k - m :]
    B = (_pinv_transpose(A) @ cfg.Jv_WE[:, :k].T) @ weights[:, :, :k]  # (r, m, k)
    if holonomic:
        # <B, dA_l> = <D_W B, dJv_C[:, :, l]>: the C rows of D_r carry dJv_C.
        weights[:, :, n:] = -(constraint.D_W @ B)
        dsigma = weights.reshape(r, rows_r) @ D_r
    else:
        dA = constraint.jacobian_derivative(cfg)  # (m, k, n)
        dsigma = weights.reshape(r, rows_r) @ D_r - B.reshape(r, m * k) @ dA.reshape(m * k, n)
    wr, grad_wr = _combine(sigma, cofactor, dsigma, kink_branch)
    return Indices(w_k=wk, w_r=wr, grad_w_k=grad_wk, grad_w_r=grad_wr)


def _indices_compiled(
    cfg: Configuration, constraint: Constraint, kink_branch: int, want_k: bool, want_r: bool
) -> Indices:
    """:func:`evaluate_indices` by the compiled kernel
    :func:`~drake_constrained.maths._compiled_indices.world_indices` for the
    world-direction kinds (``plane``, ``point``; its ``compiled=True``, which
    other kinds, or a ``jacobian`` given, leave on numpy): ~12 us instead of
    ~45-70, the same values to 1e-12 (tests).

    Not the default of the SNOPT and OSQP controllers: their per-step problems
    are so nearly degenerate that round-off differences of 1e-13 in a gradient
    move a 40 s run's W_k by up to ~1e-3 (measured on ``reproduce --quick``,
    ``benchmarks/README.md``), so they keep the numpy path and the numbers they
    have always given; the fast solvers (``sqp-daqp``, ``qp_solver=daqp``) use this.
    """
    n, k = cfg.n, cfg.k
    grad_k, grad_r = np.empty(n), np.empty(n)
    wk, wr = world_indices(
        _contiguous(cfg.Jw_WE),
        _contiguous(cfg.Jv_WE),
        _contiguous(cfg.Jv_WK[:, :k]),
        _contiguous(cfg.Jv_WC[:, :k]),
        constraint.D_W_contiguous,
        want_k,
        want_r,
        int(kink_branch),
        grad_k,
        grad_r,
    )
    return Indices(w_k=wk, w_r=wr, grad_w_k=grad_k, grad_w_r=grad_r)


def _contiguous(array: np.ndarray) -> np.ndarray:
    # One memory layout for the kernel (numba compiles one specialisation per layout).
    return np.ascontiguousarray(array)


def _wanted(which: tuple[str, ...]) -> tuple[bool, bool]:
    for name in which:
        if name not in INDEX_NAMES:
            raise ValueError(f"which must name indices of {INDEX_NAMES}, not {name!r}")
    return "w_k" in which, "w_r" in which


def _derivative_gather(n: int, k: int, holonomic: bool) -> tuple[int, np.ndarray]:
    """(rows of D_r, flat indices into the (n, 3, n + 2k + 1) pair crosses) that give
    D_r (rows, n) then D_k (3k, k) in one gather, cached per (n, k, holonomic).

    With P[a, :, b] = z_a x column b of [Jv_WE | J_kp | Jv_WC,1..k | 0],
    d J[:, j] / d theta_l = z_min(j,l) x J_max(j,l) (kinematics module docstring),
    and zero for the constraint point's l >= k.
    """
    key = (n, k, holonomic)
    cached = _GATHER_CACHE.get(key)
    if cached is not None:
        return cached
    stride = n + 2 * k + 1
    zero = n + 2 * k  # the zero column

    def flat(a, x, b):
        return (a * 3 + x) * stride + b

    width = n + k if holonomic else n
    r_rows = []
    for x in range(3):
        for j in range(width):
            row = []
            for l in range(n):  # noqa: E741
                lo, hi = min(j, l), max(j, l)
                if j < n:
                    row.append(flat(lo, x, hi))
                elif l < k:
                    jc = j - n
                    row.append(flat(min(jc, l), x, n + k + max(jc, l)))
                else:
                    row.append(flat(0, x, zero))
            r_rows.append(row)
    k_rows = [
        [flat(min(j, l), x, n + max(j, l)) for l in range(k)]  # noqa: E741
        for x in range(3)
        for j in range(k)
    ]
    gather = np.array([i for row in r_rows + k_rows for i in row], dtype=np.intp)
    cached = (3 * width, gather)
    _GATHER_CACHE[key] = cached
    return cached


_GATHER_CACHE: dict[tuple[int, int, bool], tuple[int, np.ndarray]] = {}


def _pinv_transpose(A: np.ndarray) -> np.ndarray:
    """(A^+)^T = (A A^T)^-1 A for A of full row rank (m x k): a solve, not an SVD."""
    if A.shape[0] == 1:
        return A / (A @ A.T)
    try:
        return np.linalg.solve(A @ A.T, A)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(A).T
