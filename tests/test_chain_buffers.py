"""The chain's kinematics on swapped buffers (maths/chain.py) against the kernel it
replaced (compose's allocations per joint), bit for bit; Drake's numbers to
round-off are tests/test_kinematics.py's."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from drake_constrained.maths.chain import axis_rotation, chain_data, chain_kinematics, compose
from drake_constrained.maths.robot import load_arm
from drake_constrained.scenario import load_scenario


@njit(cache=True)
def _allocating_chain(q, R_pre, p_pre, axes, k, p_KC):
    """chain_kinematics before i27o, verbatim: compose and axis_rotation per joint."""
    n = q.size
    Z = np.empty((3, n))
    O = np.empty((3, n))
    R = np.eye(3)
    p = np.zeros(3)
    R_K = np.eye(3)
    p_K = np.zeros(3)
    for i in range(n):
        R, p = compose(R, p, R_pre[i], p_pre[i])
        for x in range(3):
            Z[x, i] = R[x, 0] * axes[i, 0] + R[x, 1] * axes[i, 1] + R[x, 2] * axes[i, 2]
            O[x, i] = p[x]
        R, _ = compose(R, p, axis_rotation(axes[i], q[i]), np.zeros(3))
        if i == k - 1:
            R_K = R.copy()
            p_K = p.copy()
    _, p_E = compose(R, p, R_pre[n], p_pre[n])
    p_C = p_K.copy()
    for x in range(3):
        p_C[x] += R_K[x, 0] * p_KC[0] + R_K[x, 1] * p_KC[1] + R_K[x, 2] * p_KC[2]
    Jv_E = np.empty((3, n))
    J_kp = np.empty((3, k))
    Jv_C = np.empty((3, k))
    for i in range(n):
        for J, point, cols in ((Jv_E, p_E, n), (J_kp, p_K, k), (Jv_C, p_C, k)):
            if i < cols:
                d0, d1, d2 = point[0] - O[0, i], point[1] - O[1, i], point[2] - O[2, i]
                J[0, i] = Z[1, i] * d2 - Z[2, i] * d1
                J[1, i] = Z[2, i] * d0 - Z[0, i] * d2
                J[2, i] = Z[0, i] * d1 - Z[1, i] * d0
    return Z, p_E, Jv_E, J_kp, p_C, Jv_C


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_the_buffered_chain_is_the_allocating_one_bit_for_bit(case):
    arm = load_arm(load_scenario(case).robot)
    data = chain_data(arm)
    rng = np.random.default_rng(7)
    span = arm.q_upper - arm.q_lower
    for _ in range(300):
        q = rng.uniform(arm.q_lower - 0.2 * span, arm.q_upper + 0.2 * span)
        for k in sorted({1, data.k, arm.n}):
            args = (data.R_pre, data.p_pre, data.axes, k, data.p_KC)
            for new, old in zip(
                chain_kinematics(q, *args), _allocating_chain(q, *args), strict=True
            ):
                assert new.tobytes() == old.tobytes()
