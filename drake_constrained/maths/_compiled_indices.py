"""Compiled (numba) kernel of :func:`~drake_constrained.maths.indices.evaluate_indices`
for the world-direction constraints (``plane``, ``point``: A = D_W^T Jv_WC).

The numpy implementation spends ~45 us per call on ~40 small array operations of
~1 us each (the profile is in ``benchmarks/README.md``); the arithmetic itself is
~5k flops. Here the same formulas run as loops: the two SVDs (LAPACK's dgesdd,
as numpy's), the contractions u_i^T dJ v_i without forming dJ, and the kink
branch. Agreement with the numpy path is to round-off (tests: 1e-12 relative).

Also, on the compiled chain (:mod:`~drake_constrained.maths.chain`), what the
monitor logs (:func:`world_metrics`) and the summary's A(theta) theta_dot over a
run (:func:`world_velocity_residuals`).

Jacobian derivatives (``kinematics`` module docstring):
    d J[:, j] / d theta_l = z_min(j,l) x J[:, max(j,l)]
for the position Jacobian J of a point moved by the columns given (zero past them).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths._linalg import JACOBI_MIN_RATIO as JACOBI_MIN_RATIO
from drake_constrained.maths._linalg import gesdd_into, gesdd_scratch_size, set_identity, svd3_into
from drake_constrained.maths._linalg import svd3 as svd3  # for kinematic_step
from drake_constrained.maths.chain import chain_kinematics

#: Mirrors :data:`drake_constrained.maths.indices.KINK_TOLERANCE` (checked by a test).
KINK_TOLERANCE = 1e-9


@njit(cache=True)
def contract(Z, J, cols, W, out):
    """out[i, l] += sum_{x, j < cols} W[i, x, j] (z_min(j,l) x J[:, max(j,l)])[x].

    Z (3, >= cols) axes, J (3, >= cols), W (r, 3, cols), out (r, n): l < cols only
    (the derivative is zero for joints past ``cols``). The pair cross z_a x J_b
    (a <= b) serves both (j, l) = (a, b) and (b, a)."""
    r = W.shape[0]
    for a in range(cols):
        za0, za1, za2 = Z[0, a], Z[1, a], Z[2, a]
        for b in range(a, cols):
            jb0, jb1, jb2 = J[0, b], J[1, b], J[2, b]
            c0 = za1 * jb2 - za2 * jb1
            c1 = za2 * jb0 - za0 * jb2
            c2 = za0 * jb1 - za1 * jb0
            for i in range(r):
                out[i, b] += W[i, 0, a] * c0 + W[i, 1, a] * c1 + W[i, 2, a] * c2
                if a != b:
                    out[i, a] += W[i, 0, b] * c0 + W[i, 1, b] * c1 + W[i, 2, b] * c2


@njit(cache=True)
def constraint_hessians(Z, Jv_C, D_W, out):
    """F_r = d^2 f_r / d theta^2 (k, k) [m/rad^2] into out (m, k, k) for the
    world-direction rows f = D_W^T (p_WC - p_WC0): F_r[j, l] = D_W[:, r] .
    (z_min(j,l) x Jv_C[:, max(j,l)]), the derivative of A = D_W^T Jv_C, by
    :func:`contract` with weights that pick column j for row (r, j). Symmetric
    exactly (one pair cross serves (j, l) and (l, j)). Z (3, >= k), Jv_C (3, k)."""
    m, k = out.shape[0], out.shape[1]
    W = np.zeros((m * k, 3, k))
    for r in range(m):
        for j in range(k):
            for x in range(3):
                W[r * k + j, x, j] = D_W[x, r]
    flat = np.zeros((m * k, k))
    contract(Z, Jv_C, k, W, flat)
    for r in range(m):
        for j in range(k):
            for l in range(k):  # noqa: E741
                out[r, j, l] = flat[r * k + j, l]


@njit(cache=True)
def combine(sigma, dsigma, kink_branch, grad):
    """w = prod sigma and its (sub)gradient into ``grad`` (n,), from dsigma (r, n);
    the kink rule of :func:`~drake_constrained.maths.indices._combine`."""
    r = sigma.size
    n = grad.size
    w = 1.0
    for i in range(r):
        w *= sigma[i]
    for l in range(n):  # noqa: E741
        grad[l] = 0.0
    kink = sigma[r - 1] <= KINK_TOLERANCE * max(sigma[0], 1e-300)
    last = r - 1 if kink else r
    for i in range(last):
        cofactor = _cofactor(sigma, i)
        for l in range(n):  # noqa: E741
            grad[l] += cofactor * dsigma[i, l]
    if kink and kink_branch != 0:
        # One-sided term cofactor_last * dsigma[r - 1], recomputed where used (the
        # same products): no array.
        cofactor = _cofactor(sigma, r - 1)
        lead = 0.0
        for l in range(n):  # noqa: E741  (first largest |.|, as np.argmax)
            if abs(cofactor * dsigma[r - 1, l]) > abs(lead):
                lead = cofactor * dsigma[r - 1, l]
        flip = lead != 0.0 and np.sign(lead) != np.sign(kink_branch)
        for l in range(n):  # noqa: E741
            one_sided = cofactor * dsigma[r - 1, l]
            grad[l] += -one_sided if flip else one_sided
    return w


@njit(cache=True, inline="always")
def _cofactor(sigma, i):
    """prod_{j != i} sigma_j, in increasing j from 1.0."""
    c = 1.0
    for j in range(sigma.size):
        if j != i:
            c *= sigma[j]
    return c


@njit(cache=True)
def _gram_solve(A):
    """(A A^T)^-1 A for A (m, k) of full row rank, by Cholesky of the m x m Gram
    matrix (m <= 3 here; np.linalg.solve costs ~5 s to compile in numba)."""
    m, k = A.shape
    G = _mm(A, A.T)
    L = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = G[i, j]
            for p in range(j):
                acc -= L[i, p] * L[j, p]
            L[i, j] = np.sqrt(acc) if i == j else acc / L[j, j]
    X = A.copy()
    for col in range(k):
        for i in range(m):  # L y = a
            acc = X[i, col]
            for p in range(i):
                acc -= L[i, p] * X[p, col]
            X[i, col] = acc / L[i, i]
        for i in range(m - 1, -1, -1):  # L^T x = y
            acc = X[i, col]
            for p in range(i + 1, m):
                acc -= L[p, i] * X[p, col]
            X[i, col] = acc / L[i, i]
    return X


@njit(cache=True)
def _copy(X, out):
    """out = X, (rows, cols), by elements (a slice assignment compiles its
    shape check: seconds, see _sorted_svd)."""
    for i in range(X.shape[0]):
        for j in range(X.shape[1]):
            out[i, j] = X[i, j]


@njit(cache=True)
def null_basis(A):
    """An orthonormal basis (k, k - m) of null(A), A (m, k) of full row rank:
    :func:`null_basis_into` on new arrays."""
    m, k = A.shape
    N = np.empty((k, k - m))
    null_basis_into(A, np.empty((k, k)), np.empty((k, m)), np.empty(k), N)
    return N


@njit(cache=True)
def null_basis_into(A, Q, X, v, N):
    """N (k, k - m), an orthonormal basis of null(A), A (m, k) of full row rank:
    the last k - m columns of Q in A^T = Q R (Householder). Q (k, k), X (k, m),
    v (k,) are scratch. w_r does not depend on which basis (a test checks)."""
    m, k = A.shape
    set_identity(Q)
    _copy(A.T, X)  # A^T, reduced in place
    for col in range(m):
        norm = 0.0
        for i in range(col, k):
            norm += X[i, col] * X[i, col]
        norm = np.sqrt(norm)
        for i in range(k):
            v[i] = X[i, col] if i >= col else 0.0
        v[col] += norm if X[col, col] >= 0.0 else -norm
        vv = 0.0
        for i in range(col, k):
            vv += v[i] * v[i]
        if vv == 0.0:
            continue
        # X <- H X and Q <- Q H with H = I - 2 v v^T / v^T v.
        for j in range(m):
            d = 0.0
            for i in range(col, k):
                d += v[i] * X[i, j]
            d *= 2.0 / vv
            for i in range(col, k):
                X[i, j] -= d * v[i]
        for row in range(k):
            d = 0.0
            for i in range(col, k):
                d += Q[row, i] * v[i]
            d *= 2.0 / vv
            for i in range(col, k):
                Q[row, i] -= d * v[i]
    _copy(Q[:, m:], N)


@njit(cache=True)
def _mm(X, Y):
    """X @ Y as loops: BLAS's per-call cost dominates at these sizes (3 x 7)."""
    out = np.empty((X.shape[0], Y.shape[1]))
    _mm_into(X, Y, out)
    return out


@njit(cache=True)
def _mm_into(X, Y, out):
    """out = X @ Y: for each entry, 0.0 plus the products in increasing p."""
    rows, inner, cols = X.shape[0], X.shape[1], Y.shape[1]
    for i in range(rows):
        for j in range(cols):
            out[i, j] = 0.0
    for i in range(rows):
        for p in range(inner):
            x = X[i, p]
            for j in range(cols):
                out[i, j] += x * Y[p, j]
    return out


@njit(cache=True)
def _weights_into(U, Vt, M):
    """M[i] = u_i v_i^T into M (r, rows, cols)."""
    r, rows, cols = M.shape
    for i in range(r):
        for x in range(rows):
            for j in range(cols):
                M[i, x, j] = U[x, i] * Vt[i, j]


@njit(cache=True, inline="always")
def _part(buffer, start, rows, cols):
    """The (rows, cols) view of buffer[start:] (C order), and where it ends."""
    end = start + rows * cols
    return buffer[start:end].reshape((rows, cols)), end


@njit(cache=True, inline="always")
def _part3(buffer, start, r, rows, cols):
    """The (r, rows, cols) view of buffer[start:] (C order), and where it ends."""
    end = start + r * rows * cols
    return buffer[start:end].reshape((r, rows, cols)), end


@njit(cache=True)
def _zero(X):
    """X (rows, cols) = 0, as np.zeros."""
    for i in range(X.shape[0]):
        for j in range(X.shape[1]):
            X[i, j] = 0.0


@njit(cache=True)
def _svd_parts(J, buffer, o, lapack):
    """(U (3, r), sigma (r,), Vt (r, c), end) of J (3, c), r = min(3, c), as views
    of buffer[o:]: :func:`svd3_into` (c >= 3) or LAPACK's (its scratch ``lapack``)."""
    c = J.shape[1]
    r = min(3, c)
    U, o = _part(buffer, o, 3, r)
    s, o = _part(buffer, o, 1, r)
    Vt, o = _part(buffer, o, r, c)
    if c >= 3:
        R, o = _part(buffer, o, 3, c)
        U_rotation, o = _part(buffer, o, 3, 3)
        svd3_into(J, R, U_rotation, U, s[0], Vt, lapack)
    else:
        gesdd_into(J, U, s[0], Vt, lapack)
    return U, s[0], Vt, o


@njit(cache=True)
def _reduced_weights(M, N, A, J_E1, D_W, n, buffer, o):
    """(W_E (r, 3, n), W_C (r, 3, k), end): the weights on Jv_E and Jv_C of
    d sigma_i(J_rp), from M[i] = u_i v_i^T (r, 3, n - m), N (k, k - m), A (m, k),
    J_E1 = Jv_E[:, :k]; views of buffer[o:]."""
    r = M.shape[0]
    m, k = A.shape
    W_E, o = _part3(buffer, o, r, 3, n)
    W_C, o = _part3(buffer, o, r, 3, k)
    # (A^+)^T = (A A^T)^-1 A.
    pinv_T, o = _part(buffer, o, m, k)
    if m == 1:
        gram = 0.0  # (A A^T)[0, 0], summed as _mm_into sums it
        for p in range(k):
            gram += A[0, p] * A[0, p]
        for j in range(k):
            pinv_T[0, j] = A[0, j] / gram
    else:
        _copy(_gram_solve(A), pinv_T)  # (m, k)
    P, o = _part(buffer, o, m, 3)
    _mm_into(pinv_T, J_E1.T, P)  # (m, 3)
    M_N, o = _part(buffer, o, 3, k)
    PM, o = _part(buffer, o, m, k)
    D_B, o = _part(buffer, o, 3, k)
    for i in range(r):
        _mm_into(M[i, :, : k - m], N.T, M_N)  # (3, k)
        for x in range(3):
            for j in range(k):
                W_E[i, x, j] = M_N[x, j]
            for j in range(n - k):
                W_E[i, x, k + j] = M[i, x, k - m + j]
        _mm_into(P, M_N, PM)  # P M_N = P W_E[i, :, :k], (m, k)
        _mm_into(D_W, PM, D_B)  # (3, k)
        for x in range(3):
            for j in range(k):
                W_C[i, x, j] = -D_B[x, j]
    return W_E, W_C, o


@njit(cache=True)
def world_indices(Z, Jv_E, J_kp, Jv_C, D_W, want_k, want_r, kink_branch, grad_k, grad_r):
    """(w_k, w_r) [m^3]; their gradients [m^3/rad] into grad_k, grad_r (n,).

    Z, Jv_E (3, n); J_kp, Jv_C (3, k) (columns 1..k); D_W (3, m). A gradient not
    wanted is left zero. See :func:`~drake_constrained.maths.indices.evaluate_indices`
    for the formulas (dN = -A^+ dA N, dA = D^T dJv_C). Every intermediate is a
    view of one scratch array (one allocation a call, where there were ~40); the
    same sums in the same order."""
    n = Z.shape[1]
    k = J_kp.shape[1]
    m = D_W.shape[1]
    c = n - m  # J_rp's columns
    grad_k[:] = 0.0
    grad_r[:] = 0.0
    # Every part's size, bounded with r <= 3: both SVDs, w_k's dsigma and M, A, Q,
    # X, v, N, J_rp, J_EN, w_r's M, W_E, W_C, pinv_T, P, M_N, PM, D_B, dsigma.
    size = 42 + 6 * k + 6 * c + (3 * n + 9 * k) + (2 * m * k + 2 * k * k + k + 3 * c + 3 * k)
    size += 9 * c + 9 * n + 9 * k + 2 * m * k + 3 * m + 6 * k + 3 * n
    size = (size + 7) // 8 * 8  # LAPACK's part as aligned as an array
    buffer = np.empty(size + gesdd_scratch_size(3, max(k, c)))
    lapack = buffer[size:]  # both SVDs' (one after the other)
    # w_k
    U, s, Vt, o = _svd_parts(J_kp, buffer, 0, lapack)
    if want_k:
        dsigma, o = _part(buffer, o, s.size, n)
        M, o = _part3(buffer, o, s.size, 3, k)
        _zero(dsigma)
        _weights_into(U, Vt, M)
        contract(Z, J_kp, k, M, dsigma)
        wk = combine(s, dsigma, kink_branch, grad_k)
    else:
        wk = 1.0
        for value in s:
            wk *= value
    # w_r: J_rp = [Jv_E[:, :k] N | Jv_E[:, k:]], N an orthonormal basis of null(A).
    A, o = _part(buffer, o, m, k)
    _mm_into(D_W.T, Jv_C, A)  # (m, k)
    Q, o = _part(buffer, o, k, k)
    X, o = _part(buffer, o, k, m)
    v, o = _part(buffer, o, 1, k)
    N, o = _part(buffer, o, k, k - m)
    null_basis_into(A, Q, X, v[0], N)
    J_E1 = Jv_E[:, :k]
    J_rp, o = _part(buffer, o, 3, c)
    J_EN, o = _part(buffer, o, 3, k - m)
    _mm_into(J_E1, N, J_EN)
    for x in range(3):
        for j in range(k - m):
            J_rp[x, j] = J_EN[x, j]
        for j in range(n - k):
            J_rp[x, k - m + j] = Jv_E[x, k + j]
    U, s, Vt, o = _svd_parts(J_rp, buffer, o, lapack)
    if not want_r:
        wr = 1.0
        for value in s:
            wr *= value
        return wk, wr
    M, o = _part3(buffer, o, s.size, 3, c)
    _weights_into(U, Vt, M)
    W_E, W_C, o = _reduced_weights(M, N, A, J_E1, D_W, n, buffer, o)
    dsigma, o = _part(buffer, o, s.size, n)
    _zero(dsigma)
    contract(Z, Jv_E, n, W_E, dsigma)
    contract(Z, Jv_C, k, W_C, dsigma)
    wr = combine(s, dsigma, kink_branch, grad_r)
    return wk, wr


@njit(cache=True)
def world_metrics(q, R_pre, p_pre, axes, k, p_KC, D_W, p_WC0, no_gradient, kink_branch, out):
    """The monitor's metrics at q [rad] into ``out`` (5 + m): [p_WE (3) [m], w_k,
    w_r [m^3], f = D_W^T (p_WC - p_WC0) (m) [m]], all in W, from the compiled chain
    (:func:`~drake_constrained.maths.chain.chain_kinematics`) and
    :func:`world_indices` (``no_gradient``: False, ``kink_branch``: any; values
    only). Those two are arguments, not constants in here, so that world_indices
    is compiled once for all its callers: a literal argument is another signature,
    ~16 s of compilation."""
    Z, p_E, Jv_E, J_kp, p_C, Jv_C = chain_kinematics(q, R_pre, p_pre, axes, k, p_KC)
    n = q.size
    unused = np.empty(n)
    wk, wr = world_indices(
        Z, Jv_E, J_kp, Jv_C, D_W, no_gradient, no_gradient, kink_branch, unused, unused
    )
    for x in range(3):
        out[x] = p_E[x]
    out[3] = wk
    out[4] = wr
    for r in range(D_W.shape[1]):
        f = 0.0
        for x in range(3):
            f += D_W[x, r] * (p_C[x] - p_WC0[x])
        out[5 + r] = f


@njit(cache=True)
def world_run_series(
    theta,
    theta_dot,
    start,
    residual_start,
    R_pre,
    p_pre,
    axes,
    k,
    p_KC,
    D_W,
    p_WC0,
    no_gradient,
    kink_branch,
    metrics,
    residual,
):
    """A run's metrics and velocity residuals from its logs, the chain evaluated
    once a sample: ``metrics[s]`` (5 + m) as :func:`world_metrics` at ``theta[s]``
    (S, n) [rad] for ``start`` <= s < S, and ``residual[s]`` (m) = A(theta_s)
    theta_dot_s[:k] [m/s] with A = D_W^T Jv_WC (W) for ``residual_start`` <= s <
    len(theta_dot) (``theta_dot`` (<= S, n) [rad/s]). The same numbers as
    :func:`world_metrics` per sample (the same kernels, the same order)."""
    n = theta.shape[1]
    m = D_W.shape[1]
    unused = np.empty(n)
    for s in range(min(start, residual_start), theta.shape[0]):
        Z, p_E, Jv_E, J_kp, p_C, Jv_C = chain_kinematics(theta[s], R_pre, p_pre, axes, k, p_KC)
        if residual_start <= s < theta_dot.shape[0]:
            for r in range(m):
                acc = 0.0
                for i in range(k):
                    a = 0.0
                    for x in range(3):
                        a += D_W[x, r] * Jv_C[x, i]
                    acc += a * theta_dot[s, i]
                residual[s, r] = acc
        if s < start:
            continue
        wk, wr = world_indices(
            Z, Jv_E, J_kp, Jv_C, D_W, no_gradient, no_gradient, kink_branch, unused, unused
        )
        for x in range(3):
            metrics[s, x] = p_E[x]
        metrics[s, 3] = wk
        metrics[s, 4] = wr
        for r in range(m):
            f = 0.0
            for x in range(3):
                f += D_W[x, r] * (p_C[x] - p_WC0[x])
            metrics[s, 5 + r] = f
