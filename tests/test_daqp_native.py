"""daqp's C interface from numba (maths/daqp_native.py) against daqp.solve."""

from __future__ import annotations

import daqp
import numpy as np
import pytest

from drake_constrained.maths import daqp_native

pytestmark = pytest.mark.skipif(
    not daqp_native.AVAILABLE, reason="daqp is not the release whose layout it writes"
)


def programs(seed: int, count: int):
    """Random dense QPs of the SQP's shape: 7 variables in a box, 4 rows, the last
    an equality; positive definite H (a regulariser, half with a BFGS-like term);
    a third infeasible (the equality outside the box's reach)."""
    rng = np.random.default_rng(seed)
    n, rows = 7, 4
    for trial in range(count):
        H = 2e-4 * np.eye(n)
        if trial % 2:
            M = rng.normal(size=(n, n))
            H = H + 1e-3 * (M @ M.T)
        f = rng.normal(size=n)
        A = 0.01 * rng.normal(size=(rows, n))
        inside = rng.uniform(-0.4, 0.4, size=n)
        c = A @ inside
        if trial % 3 == 2:
            c[-1] += 1.0  # |A x| <= 0.035 in the box
        upper = np.concatenate([np.full(n, 0.5), c + rng.uniform(0, 0.01, rows)])
        lower = np.concatenate([np.full(n, -0.5), c - rng.uniform(0, 0.01, rows)])
        lower[-1] = upper[-1] = c[-1]
        sense = np.zeros(n + rows, dtype=np.int32)
        sense[-1] = 5
        start = None if trial % 4 == 0 else rng.uniform(-0.5, 0.5, size=n)
        yield H, f, A, upper, lower, sense, start


def test_the_c_call_gives_daqp_solve_bit_for_bit():
    buffers = daqp_native.DaqpBuffers(7, 11, 1e-12)
    codes = set()
    for H, f, A, upper, lower, sense, start in programs(0, 120):
        sense_py, sense_c = sense.copy(), sense.copy()
        x, _, code, info = daqp.solve(
            H, f, A, upper, lower, sense_py, primal_tol=1e-12, primal_start=start
        )
        x_c, code_c, lam_c = daqp_native.solve(
            H, f, A, upper, lower, sense_c, buffers, primal_start=start
        )
        codes.add(code)
        assert code_c == code
        # The senses daqp leaves behind matter: the SQP reads its active set there.
        assert sense_c.tobytes() == sense_py.tobytes()
        if code > 0:
            assert x_c.tobytes() == x.tobytes()
            assert lam_c.tobytes() == info["lam"].tobytes()
    assert 1 in codes and -1 in codes  # both solved and infeasible programs ran


def test_settings_are_daqp_solves_defaults():
    """The struct's values are daqp.solve's keyword defaults (read from the
    compiled function; its keywords in the order of daqp 0.11.0's daqp.pyx)."""
    keywords = (
        "primal_tol",
        "dual_tol",
        "zero_tol",
        "pivot_tol",
        "progress_tol",
        "cycle_tol",
        "iter_limit",
        "fval_bound",
        "eps_prox",
        "eta_prox",
        "rho_soft",
        "w_soft",
        "rel_subopt",
        "abs_subopt",
        "sing_tol",
        "refactor_tol",
        "time_limit",
        "primal_start",
        "dual_start",
        "eq_reduction",
        "presolve",
    )
    # The first four defaults are blower, sense, break_points and is_avi's.
    defaults = dict(zip(keywords, daqp.solve.__defaults__[4:], strict=True))
    assert len(daqp_native._SETTINGS) == 19
    for name, _, value in daqp_native._SETTINGS:
        assert value == defaults[name], name
    # primal_tol is the caller's; the rest is read back from the struct's bytes.
    words = daqp_native.settings(1e-12)
    assert words.view(np.float64)[0] == 1e-12
    assert words.view(np.int32)[10:12].tolist() == [10, 10000]
    assert words.view(np.int32)[32:34].tolist() == [0, 1]
