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

from drake_constrained.maths._linalg import gesdd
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
    cofactor = np.empty(r)
    for i in range(r):
        c = 1.0
        for j in range(r):
            if j != i:
                c *= sigma[j]
        cofactor[i] = c
    for l in range(n):  # noqa: E741
        grad[l] = 0.0
    kink = sigma[r - 1] <= KINK_TOLERANCE * max(sigma[0], 1e-300)
    last = r - 1 if kink else r
    for i in range(last):
        for l in range(n):  # noqa: E741
            grad[l] += cofactor[i] * dsigma[i, l]
    if kink and kink_branch != 0:
        one_sided = cofactor[r - 1] * dsigma[r - 1]
        lead = 0.0
        for l in range(n):  # noqa: E741  (first largest |.|, as np.argmax)
            if abs(one_sided[l]) > abs(lead):
                lead = one_sided[l]
        flip = lead != 0.0 and np.sign(lead) != np.sign(kink_branch)
        for l in range(n):  # noqa: E741
            grad[l] += -one_sided[l] if flip else one_sided[l]
    return w


#: Below this ratio of the smallest to the largest singular value, :func:`svd3`
#: defers to LAPACK (numpy's routine), so that at and near a kink the values and the
#: kink branch are exactly those of the numpy path.
JACOBI_MIN_RATIO = 0.05


@njit(cache=True)
def _row_ratio(R):
    """Smallest over largest row norm of R (3, c)."""
    smallest, largest = np.inf, 0.0
    for i in range(3):
        acc = 0.0
        for j in range(R.shape[1]):
            acc += R[i, j] * R[i, j]
        smallest, largest = min(smallest, acc), max(largest, acc)
    return np.sqrt(smallest / largest) if largest > 0.0 else 0.0


@njit(cache=True)
def _descending3(values):
    """The indices that sort three values in descending order (np.argsort(-values)
    up to ties; a sorting network: numba's argsort alone costs ~3 s to compile)."""
    a, b, c = 0, 1, 2
    if values[a] < values[b]:
        a, b = b, a
    if values[b] < values[c]:
        b, c = c, b
    if values[a] < values[b]:
        a, b = b, a
    order = np.empty(3, dtype=np.int64)
    order[0], order[1], order[2] = a, b, c
    return order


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


#: Below this bound on sigma_3 / sigma_1, svd3 goes to LAPACK without rotating:
#: every path of the rotations would end there (their ratio is the true one to
#: round-off, ~1e-15, against JACOBI_MIN_RATIO = 0.05), so the answer is the same,
#: bit for bit. Case I's J_kp: bound <= 0.003 at every state (ratio <= 0.0012).
SURELY_DEFICIENT = 0.02


@njit(cache=True)
def _surely_deficient(J):
    """Whether sigma_3 / sigma_1 of J (3, c) is surely below SURELY_DEFICIENT.

    With G = J J^T (eigenvalues l1 >= l2 >= l3, l = sigma^2; e2 the sum of its
    principal 2 x 2 minors, l1 l2 + l1 l3 + l2 l3 <= 3 l1 l2): l1 >= tr G / 3 and
    l3 = det G / (l1 l2) <= 3 det G / e2, so (sigma_3 / sigma_1)^2 = l3 / l1 <=
    9 det G / (e2 tr G). Round-off: where the ratio is >= 0.05, l2 >= 0.0025 l1,
    so e2 >= 0.0025 (tr G / 3)^2 and det's error (~1e-15 tr^3) moves the bound by
    < 1e-10: no false answer. False (the rotations' path) where unsure."""
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    for j in range(J.shape[1]):
        a, b, c = J[0, j], J[1, j], J[2, j]
        g00 += a * a
        g01 += a * b
        g02 += a * c
        g11 += b * b
        g12 += b * c
        g22 += c * c
    trace = g00 + g11 + g22
    if not 1e-90 < trace < 1e90:  # J ~ 0, huge, or not finite: the rotations' path
        return False  # (else tr^3 and det neither overflow nor wrongly underflow)
    minors = (g00 * g11 - g01 * g01) + (g00 * g22 - g02 * g02) + (g11 * g22 - g12 * g12)
    det = g00 * (g11 * g22 - g12 * g12) - g01 * (g01 * g22 - g12 * g02)
    det += g02 * (g01 * g12 - g11 * g02)
    return 9.0 * max(det, 0.0) < SURELY_DEFICIENT**2 * minors * trace


@njit(cache=True)
def svd3(J):
    """(U (3, 3), sigma (3,), Vt (3, c)) of J (3, c), c >= 3, sigma descending.

    One-sided Jacobi on J's rows (rotations from the left until the rows are
    orthogonal: J = U R, sigma_i = |R_i|, Vt_i = R_i / sigma_i). A 3 x c matrix
    takes ~2 sweeps of 3 rotations, ~1 us; LAPACK's dgesdd ~4 us (3 x 4, this
    machine: benchmarks/svd_cost.py) for the same answer to round-off. Near rank
    deficiency it returns LAPACK's (:data:`JACOBI_MIN_RATIO`), at once where that
    is sure (:func:`_surely_deficient`)."""
    if _surely_deficient(J):  # case I's J_kp, at every state: no rotations
        return gesdd(J)
    c = J.shape[1]
    R = J.copy()
    U = np.eye(3)
    converged = False
    for sweep in range(8):  # quadratic convergence: 3-4 sweeps at most in practice
        rotated = False
        for p in range(2):
            for q in range(p + 1, 3):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for j in range(c):
                    alpha += R[p, j] * R[p, j]
                    beta += R[q, j] * R[q, j]
                    gamma += R[p, j] * R[q, j]
                if abs(gamma) <= 1e-15 * np.sqrt(alpha * beta) or gamma == 0.0:
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = np.sign(zeta) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                if zeta == 0.0:
                    t = 1.0
                cs = 1.0 / np.sqrt(1.0 + t * t)
                sn = cs * t
                for j in range(c):
                    rp, rq = R[p, j], R[q, j]
                    R[p, j] = cs * rp - sn * rq
                    R[q, j] = sn * rp + cs * rq
                for x in range(3):
                    up, uq = U[x, p], U[x, q]
                    U[x, p] = cs * up - sn * uq
                    U[x, q] = sn * up + cs * uq
        if not rotated:
            converged = True
            break
        if sweep == 0 and _row_ratio(R) <= 0.5 * JACOBI_MIN_RATIO:
            break  # clearly near rank deficiency: LAPACK's answer, without more sweeps
    if not converged:
        return gesdd(J)
    return _sorted_svd(J, R, U)


# Inlined into svd3 (numba IR): a call there costs ~10 % of its time.
@njit(cache=True, inline="always")
def _sorted_svd(J, R, U):
    """svd3's answer from its converged rotation J = U R (rows of R orthogonal):
    sigma the row norms, descending; LAPACK's when sigma_3 / sigma_1 is too small
    (:data:`JACOBI_MIN_RATIO`)."""
    c = J.shape[1]
    norms = np.empty(3)
    for i in range(3):
        acc = 0.0
        for j in range(c):
            acc += R[i, j] * R[i, j]
        norms[i] = np.sqrt(acc)
    order = _descending3(norms)
    sigma = np.empty(3)
    for i in range(3):
        sigma[i] = norms[order[i]]
    if sigma[2] <= JACOBI_MIN_RATIO * sigma[0]:
        return gesdd(J)
    U_sorted = np.empty((3, 3))
    Vt = np.empty((3, c))
    # Element loops, not slice assignments, here and below: numba compiles each
    # array-to-array slice assignment with its shape-check error path (~7 s of a
    # fresh process's compilation, benchmarks/README.md).
    for i in range(3):
        o = order[i]
        for x in range(3):
            U_sorted[x, i] = U[x, o]
        for j in range(c):
            Vt[i, j] = R[o, j] / sigma[i]
    return U_sorted, sigma, Vt


@njit(cache=True)
def null_basis(A):
    """An orthonormal basis (k, k - m) of null(A), A (m, k) of full row rank:
    the last k - m columns of Q in A^T = Q R (Householder). w_r does not depend on
    which basis (a test checks)."""
    m, k = A.shape
    Q = np.eye(k)
    X = A.T.copy()  # (k, m), reduced in place
    v = np.empty(k)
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
    return np.ascontiguousarray(Q[:, m:])


@njit(cache=True)
def _mm(X, Y):
    """X @ Y as loops: BLAS's per-call cost dominates at these sizes (3 x 7)."""
    rows, inner, cols = X.shape[0], X.shape[1], Y.shape[1]
    out = np.zeros((rows, cols))
    for i in range(rows):
        for p in range(inner):
            x = X[i, p]
            for j in range(cols):
                out[i, j] += x * Y[p, j]
    return out


@njit(cache=True)
def _weights(U, Vt, r):
    """M[i] = u_i v_i^T, shape (r, rows, cols)."""
    rows, cols = U.shape[0], Vt.shape[1]
    M = np.empty((r, rows, cols))
    for i in range(r):
        for x in range(rows):
            for j in range(cols):
                M[i, x, j] = U[x, i] * Vt[i, j]
    return M


@njit(cache=True)
def world_indices(Z, Jv_E, J_kp, Jv_C, D_W, want_k, want_r, kink_branch, grad_k, grad_r):
    """(w_k, w_r) [m^3]; their gradients [m^3/rad] into grad_k, grad_r (n,).

    Z, Jv_E (3, n); J_kp, Jv_C (3, k) (columns 1..k); D_W (3, m). A gradient not
    wanted is left zero. See :func:`~drake_constrained.maths.indices.evaluate_indices`
    for the formulas (dN = -A^+ dA N, dA = D^T dJv_C)."""
    n = Z.shape[1]
    k = J_kp.shape[1]
    m = D_W.shape[1]
    grad_k[:] = 0.0
    grad_r[:] = 0.0
    # w_k
    U, s, Vt = svd3(J_kp) if k >= 3 else gesdd(J_kp)
    if want_k:
        r = s.size
        dsigma = np.zeros((r, n))
        contract(Z, J_kp, k, _weights(U, Vt, r), dsigma)
        wk = combine(s, dsigma, kink_branch, grad_k)
    else:
        wk = 1.0
        for value in s:
            wk *= value
    # w_r: J_rp = [Jv_E[:, :k] N | Jv_E[:, k:]], N an orthonormal basis of null(A).
    A = _mm(D_W.T, Jv_C)  # (m, k)
    N = null_basis(A)  # (k, k - m)
    J_E1 = Jv_E[:, :k]
    J_rp = np.empty((3, n - m))
    J_EN = _mm(J_E1, N)
    for x in range(3):
        for j in range(k - m):
            J_rp[x, j] = J_EN[x, j]
        for j in range(n - k):
            J_rp[x, k - m + j] = Jv_E[x, k + j]
    U, s, Vt = svd3(J_rp) if n - m >= 3 else gesdd(J_rp)
    if not want_r:
        wr = 1.0
        for value in s:
            wr *= value
        return wk, wr
    r = s.size
    M = _weights(U, Vt, r)
    W_E = np.empty((r, 3, n))
    W_C = np.empty((r, 3, k))
    # (A^+)^T = (A A^T)^-1 A.
    if m == 1:
        pinv_T = A / _mm(A, A.T)[0, 0]
    else:
        pinv_T = _gram_solve(A)  # (m, k)
    P = _mm(pinv_T, J_E1.T)  # (m, 3)
    for i in range(r):
        M_N = _mm(M[i, :, : k - m], N.T)  # (3, k)
        for x in range(3):
            for j in range(k):
                W_E[i, x, j] = M_N[x, j]
            for j in range(n - k):
                W_E[i, x, k + j] = M[i, x, k - m + j]
        D_B = _mm(D_W, _mm(P, M_N))  # (3, k); P M_N = P W_E[i, :, :k], (m, k)
        for x in range(3):
            for j in range(k):
                W_C[i, x, j] = -D_B[x, j]
    dsigma = np.zeros((r, n))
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
