"""The kinematic law's step (eqs. 22-32 and the ``bounded`` law) compiled, for the
``plane`` and ``point`` kinds (A = D_W^T Jv_WC, f = D_W^T (p_WC - p_WC0)).

:func:`kinematic_step` is :func:`~drake_constrained.laws.kinematic.command` in one
numba call on the compiled chain (:mod:`~drake_constrained.maths.chain`): the
kinematics, f and A, N and J_rp = Jv_WE S (S = blockdiag(N, I)), the gradients of
the indices whose gain is nonzero (:func:`~._compiled_indices.world_indices`),
J_rp^+ and the drift correction; for ``bounded`` also the probe, the rate limit
and the position correction, behind the ideal loop or a servo that compensates
C(q, v) v (the ``dynamic`` loop's Drake servo, whose velocity error is its lag
alone). The numpy law stays the reference; kinds and servos that this does not
cover stay there (``laws/kinematic.py``).

Where it differs from the numpy path, at round-off: the kinematics are the
chain's (Drake's to ~1e-13), N is a Householder basis of null(A)
(:func:`~._compiled_indices.null_basis`, numpy's is the SVD's; the command does not
depend on which orthonormal basis: J_rp^+ and S (I - J_rp^+ J_rp) S^T are the same
for S Q, Q orthogonal), J_rp^+ comes from :func:`~._compiled_indices.svd3` with
numpy's pinv cutoff, and the least-norm solutions (LAPACK's dgelsd in numpy) from a
Householder QR of the (full row rank) matrix's transpose.

Units: theta [rad], positions [m] and directions in W, commands [rad/s], T [s].
"""

from __future__ import annotations

import numpy as np
from numba import njit

from drake_constrained.maths._compiled_indices import null_basis, svd3, world_indices
from drake_constrained.maths.chain import chain_kinematics


@njit(cache=True)
def min_norm_solve(M, r):
    """The least-norm x with M x = r for M (p, n) of full row rank (p <= n), by a
    Householder QR of M^T = Q R: x = Q [R^-T r; 0]. ``np.linalg.lstsq(M, r)[0]``
    there (which is dgelsd's SVD), to round-off times M's condition number."""
    p, n = M.shape
    X = M.T.copy()  # (n, p), reduced to R in place
    V = np.zeros((p, n))  # the reflectors' vectors
    scale = np.zeros(p)  # 2 / v^T v (0: no reflection)
    for col in range(p):
        norm = 0.0
        for i in range(col, n):
            norm += X[i, col] * X[i, col]
        norm = np.sqrt(norm)
        for i in range(col, n):
            V[col, i] = X[i, col]
        V[col, col] += norm if X[col, col] >= 0.0 else -norm
        vv = 0.0
        for i in range(col, n):
            vv += V[col, i] * V[col, i]
        if vv == 0.0:
            continue
        scale[col] = 2.0 / vv
        for j in range(col, p):
            d = 0.0
            for i in range(col, n):
                d += V[col, i] * X[i, j]
            d *= scale[col]
            for i in range(col, n):
                X[i, j] -= d * V[col, i]
    # R^T y = r (R = X[:p, :p], upper triangular), then x = H_0 ... H_p-1 [y; 0].
    x = np.zeros(n)
    for i in range(p):
        acc = r[i]
        for j in range(i):
            acc -= X[j, i] * x[j]
        x[i] = acc / X[i, i]
    for col in range(p - 1, -1, -1):
        d = 0.0
        for i in range(col, n):
            d += V[col, i] * x[i]
        d *= scale[col]
        for i in range(col, n):
            x[i] -= d * V[col, i]
    return x


@njit(cache=True)
def pseudo_inverse(J):
    """J^+ (c, 3) of J (3, c), c >= 3: V diag(1 / sigma) U^T from
    :func:`~._compiled_indices.svd3`, with ``np.linalg.pinv``'s cutoff (a singular
    value at or below 1e-15 of the largest counts as zero)."""
    U, s, Vt = svd3(J)
    c = J.shape[1]
    out = np.zeros((c, 3))
    cutoff = 1e-15 * s[0]
    for i in range(s.size):
        if s[i] > cutoff:
            inverse = 1.0 / s[i]
            for j in range(c):
                w = Vt[i, j] * inverse
                for x in range(3):
                    out[j, x] += w * U[x, i]
    return out


@njit(cache=True)
def _matvec(M, v):
    out = np.zeros(M.shape[0])
    for i in range(M.shape[0]):
        acc = 0.0
        for j in range(M.shape[1]):
            acc += M[i, j] * v[j]
        out[i] = acc
    return out


@njit(cache=True)
def _expand(N, z, n):
    """S z (n,) for S = blockdiag(N, I_{n-k}), N (k, k - m)."""
    k, d = N.shape
    out = np.empty(n)
    for i in range(k):
        acc = 0.0
        for j in range(d):
            acc += N[i, j] * z[j]
        out[i] = acc
    for i in range(k, n):
        out[i] = z[d + i - k]
    return out


@njit(cache=True)
def _reduce(N, g):
    """S^T g (n - m,) for S = blockdiag(N, I_{n-k})."""
    k, d = N.shape
    n = g.size
    out = np.empty(d + n - k)
    for j in range(d):
        acc = 0.0
        for i in range(k):
            acc += N[i, j] * g[i]
        out[j] = acc
    for i in range(k, n):
        out[d + i - k] = g[i]
    return out


@njit(cache=True)
def _null_part(J, J_pinv, z):
    """(I - J^+ J) z: the part of z that moves neither the task nor the constraint."""
    projected = _matvec(J_pinv, _matvec(J, z))
    out = np.empty(z.size)
    for i in range(z.size):
        out[i] = z[i] - projected[i]
    return out


@njit(cache=True)
def _world_rows(p_C, Jv_C, D_W, p_WC0):
    """(f (m,) [m], A (m, k)) of the world-direction constraint."""
    m = D_W.shape[1]
    k = Jv_C.shape[1]
    f = np.empty(m)
    A = np.zeros((m, k))
    for r in range(m):
        acc = 0.0
        for x in range(3):
            acc += D_W[x, r] * (p_C[x] - p_WC0[x])
            for j in range(k):
                A[r, j] += D_W[x, r] * Jv_C[x, j]
        f[r] = acc
    return f, A


@njit(cache=True)
def _reduced_jacobian(Jv_E, N):
    """J_rp = Jv_WE S = [Jv_WE[:, :k] N | Jv_WE[:, k:]] (3, n - m)."""
    n = Jv_E.shape[1]
    k, d = N.shape
    J = np.zeros((3, d + n - k))
    for x in range(3):
        for j in range(d):
            for i in range(k):
                J[x, j] += Jv_E[x, i] * N[i, j]
        for j in range(k, n):
            J[x, d + j - k] = Jv_E[x, j]
    return J


@njit(cache=True)
def _ascent_gradient(Z, Jv_E, J_kp, Jv_C, D_W, K_k, K_r, kink_branch):
    """K_k grad w_k + K_r grad w_r [rad/s per rad] (n,), only the gradients of the
    nonzero gains evaluated."""
    n = Z.shape[1]
    grad_k = np.empty(n)
    grad_r = np.empty(n)
    world_indices(Z, Jv_E, J_kp, Jv_C, D_W, K_k != 0.0, K_r != 0.0, kink_branch, grad_k, grad_r)
    out = np.empty(n)
    for i in range(n):
        out[i] = K_k * grad_k[i] + K_r * grad_r[i]
    return out


@njit(cache=True)
def _share_within(a, b, lower, upper):
    """The largest sigma in [0, 1] with lower <= a + sigma b <= upper (laws/
    kinematic.py ``_share_within``: 0 when a alone leaves the box where b moves
    further out)."""
    room = np.inf
    found = False
    nan = False
    for i in range(a.size):
        if b[i] > 0.0:
            value = (upper[i] - a[i]) / b[i]
        elif b[i] < 0.0:
            value = (lower[i] - a[i]) / b[i]
        else:
            continue
        found = True
        if value != value:
            nan = True  # np.min's choice: NaN wins
        elif value < room:
            room = value
    if not found:
        return 1.0
    if nan:
        return np.nan
    return min(max(room, 0.0), 1.0)


@njit(cache=True)
def kinematic_step(
    theta,
    p_d,
    p_d_dot,
    K_p,
    K_k,
    K_r,
    kink_branch,
    bounded,
    T,
    speed_limit,
    q_lower,
    q_upper,
    a_max,
    previous,
    servo_lag,
    lag_rotation,
    gain_c,
    R_pre,
    p_pre,
    axes,
    k,
    p_KC,
    D_W,
    p_WC0,
):
    """theta_dot_d [rad/s] of the kinematic law at theta [rad] (n,) for p_d [m],
    p_d_dot [m/s] (W): ``laws/kinematic.command`` for the world-direction kinds.

    K_p (3,) [1/s], K_k, K_r the null-space gains (read per call), ``bounded`` the
    bounded law (else the paper's gradient step) with the period T, ``speed_limit``,
    the joint limits q_lower, q_upper [rad], ``a_max`` [rad/s^2] (inf: no rate
    limit) and ``previous`` (the command held over the last step, empty: none);
    ``servo_lag``: feed forward the lag of a servo that compensates C(q, v) v,
    ``lag_rotation`` = 1 / K_v - dt [s]; ``gain_c`` k_c [1/s]; then the chain's
    constants (:class:`~drake_constrained.maths.chain.ChainData`), D_W (3, m) and
    p_WC0 [m]."""
    n = theta.size
    Z, p_E, Jv_E, J_kp, p_C, Jv_C = chain_kinematics(theta, R_pre, p_pre, axes, k, p_KC)
    f, A = _world_rows(p_C, Jv_C, D_W, p_WC0)
    N = null_basis(A)
    J = _reduced_jacobian(Jv_E, N)
    J_pinv = pseudo_inverse(J)
    # theta_c = [-k_c A^+ f; 0], z_p = J^+ (u_p - Jv_WE theta_c).
    theta_c = np.zeros(n)
    drift = min_norm_solve(A, f)
    for i in range(k):
        theta_c[i] = -gain_c * drift[i]
    moved = _matvec(Jv_E, theta_c)
    rhs = np.empty(3)
    for x in range(3):
        rhs[x] = K_p[x] * (p_d[x] - p_E[x]) + p_d_dot[x] - moved[x]
    z_p = _matvec(J_pinv, rhs)
    ascent = K_k != 0.0 or K_r != 0.0
    if not bounded:
        if ascent:
            mu = _reduce(N, _ascent_gradient(Z, Jv_E, J_kp, Jv_C, D_W, K_k, K_r, kink_branch))
            z_n = _null_part(J, J_pinv, mu)
            for j in range(z_p.size):
                z_p[j] += z_n[j]
        command = _expand(N, z_p, n)
        for i in range(n):
            command[i] += theta_c[i]
        return command
    command = _expand(N, z_p, n)
    for i in range(n):
        command[i] += theta_c[i]  # a = theta_c + S z_p
    if ascent:
        command = _bounded_motion(
            theta, command, Z, Jv_E, J_kp, Jv_C, N, J, J_pinv, K_k, K_r, kink_branch,
            T, speed_limit, q_lower, q_upper, a_max, previous,
            R_pre, p_pre, axes, k, p_KC, D_W,
        )  # fmt: skip
    correction = _position_correction(
        theta, command, p_E, Jv_E, f, A, T, servo_lag, lag_rotation,
        R_pre, p_pre, axes, k, p_KC, D_W, p_WC0,
    )  # fmt: skip
    peak = 0.0
    for i in range(n):
        command[i] += correction[i]
        peak = max(peak, abs(command[i]) / speed_limit[i])
    if peak > 1.0:
        for i in range(n):
            command[i] /= peak
    return command


@njit(cache=True)
def _bounded_motion(
    theta, a, Z, Jv_E, J_kp, Jv_C, N, J, J_pinv, K_k, K_r, kink_branch,
    T, speed_limit, q_lower, q_upper, a_max, previous,
    R_pre, p_pre, axes, k, p_KC, D_W,
):  # fmt: skip
    """a + m [rad/s]: the bounded law's null-space motion m = sigma b (rate-limited
    around ``previous`` when a_max is finite and ``previous`` is given) added to
    the tracking command a (laws/kinematic.py ``bounded_command``)."""
    n = theta.size
    mu = _reduce(N, _ascent_gradient(Z, Jv_E, J_kp, Jv_C, D_W, K_k, K_r, kink_branch))
    z_n = _null_part(J, J_pinv, mu)
    b = _expand(N, z_n, n)
    slope_0 = 0.0  # = mu^T P mu = b . grad V(theta) >= 0
    for j in range(mu.size):
        slope_0 += mu[j] * z_n[j]
    lower = np.empty(n)
    upper = np.empty(n)
    for i in range(n):  # laws/problem.py step_box (np.maximum, np.minimum)
        below, above = (q_lower[i] - theta[i]) / T, (q_upper[i] - theta[i]) / T
        lower[i] = below if (below > -speed_limit[i] or below != below) else -speed_limit[i]
        upper[i] = above if (above < speed_limit[i] or above != above) else speed_limit[i]
    sigma = _share_within(a, b, lower, upper)
    to_maximum = np.inf
    if sigma > 0.0 and slope_0 > 0.0:
        probe = np.empty(n)
        for i in range(n):
            probe[i] = theta[i] + sigma * T * b[i]
        Z1, _, Jv_E1, J_kp1, _, Jv_C1 = chain_kinematics(probe, R_pre, p_pre, axes, k, p_KC)
        gradient = _ascent_gradient(Z1, Jv_E1, J_kp1, Jv_C1, D_W, K_k, K_r, kink_branch)
        slope_1 = 0.0
        for i in range(n):
            slope_1 += b[i] * gradient[i]
        if slope_1 < slope_0:
            to_maximum = sigma * (slope_0 / (slope_0 - slope_1))
        if slope_1 < 0.0:
            sigma = to_maximum
    rate_limited = previous.size > 0 and np.isfinite(a_max)
    if rate_limited and np.isfinite(to_maximum):
        reach = 0.0
        for i in range(n):
            reach = max(reach, abs(b[i]))
        sigma = min(sigma, np.sqrt(2.0 * a_max * T * to_maximum / reach))
    motion = np.empty(n)
    for i in range(n):
        motion[i] = sigma * b[i]
    if rate_limited:
        before = _expand(N, _null_part(J, J_pinv, _reduce(N, previous)), n)
        _rate_limit(motion, before, a_max * T)
    out = np.empty(n)
    for i in range(n):
        out[i] = a[i] + motion[i]
    return out


@njit(cache=True)
def _rate_limit(motion, before, change):
    """motion [rad/s] moved from ``before`` by at most ``change`` = a_max T per
    joint, along the segment between the two, in place (laws/kinematic.py
    ``_rate_limited``)."""
    peak = 0.0
    for i in range(motion.size):
        peak = max(peak, abs(motion[i] - before[i]))
    peak /= change
    if peak > 1.0:
        for i in range(motion.size):
            motion[i] = before[i] + (motion[i] - before[i]) / peak


@njit(cache=True)
def _position_correction(
    theta, command, p_E, Jv_E, f, A, T, servo_lag, lag_rotation,
    R_pre, p_pre, axes, k, p_KC, D_W, p_WC0,
):  # fmt: skip
    """c [rad/s] of the bounded law: the least-norm solution of [A 0; Jv_WE](theta+)
    c T = r at theta+ = theta + T command, r what the first-order step intended
    minus what theta+ gives for f and p_e, plus the servo's lag along A and Jv_WE
    when ``servo_lag`` (laws/kinematic.py ``_position_correction``)."""
    n = theta.size
    m = f.size
    after = np.empty(n)
    for i in range(n):
        after[i] = theta[i] + T * command[i]
    _, p_E1, Jv_E1, _, p_C1, Jv_C1 = chain_kinematics(after, R_pre, p_pre, axes, k, p_KC)
    f1, A1 = _world_rows(p_C1, Jv_C1, D_W, p_WC0)
    M = np.zeros((m + 3, n))
    r = np.empty(m + 3)
    moved_f = _matvec(A, command[:k])
    for i in range(m):
        for j in range(k):
            M[i, j] = A1[i, j]
        r[i] = (f[i] + T * moved_f[i]) - f1[i]
    moved_p = _matvec(Jv_E, command)
    for x in range(3):
        for j in range(n):
            M[m + x, j] = Jv_E1[x, j]
        r[m + x] = (p_E[x] + T * moved_p[x]) - p_E1[x]
    if servo_lag:
        # The lag behind the turning command: -(dA/dt) theta_dot_d over the step.
        for i in range(m):
            acc = 0.0
            for j in range(k):
                acc += (A1[i, j] - A[i, j]) * command[j]
            r[i] -= lag_rotation * acc
        for x in range(3):
            acc = 0.0
            for j in range(n):
                acc += (Jv_E1[x, j] - Jv_E[x, j]) * command[j]
            r[m + x] -= lag_rotation * acc
    for i in range(m + 3):
        r[i] /= T
    return min_norm_solve(M, r)
