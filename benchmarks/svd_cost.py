"""What one SVD and one world_indices call cost from compiled code, on case I's states.

    .venv/bin/python benchmarks/svd_cost.py [--duration 10] [--batches 30] [--calls 200]
                                            [--against FILE]

Case I is run once (sqp-daqp, alpha 0.5, as benchmarks/sqp_profile.py records it);
at every 10th step's state (J_kp is 3 x 4 there, sigma_3 / sigma_1 below svd3's
Jacobi cut: LAPACK's answer), each kernel is called ``--calls`` times from one
compiled loop (no dispatch), the best thread CPU time of ``--batches`` batches kept;
the medians over the states are printed [us a call]:

- numba's ``np.linalg.svd`` of J_kp (dgesdd with its workspace query and mallocs:
  what svd3 called there before ``_linalg.gesdd``);
- ``svd3`` of J_kp (before: rotations, then numba's svd; since i28l: LAPACK's at once,
  the same dgesdd with its workspace size kept) and of J_rp (3 x 6 on the plane);
- ``world_indices`` with both gradients.

Runs against any checkout's package (the venv's or ``PYTHONPATH``'s). ``--against
FILE`` loads another checkout's ``drake_constrained/maths/_compiled_indices.py``
beside it (as a module of its own: it imports only the chain, the same in both)
and times its svd3 and world_indices in the same process, each batch of one right
after a batch of the other, so that the machine's drift (up to 2x within minutes
here) falls on both alike; the ratio is per state, then the median.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from numba import njit


@njit(cache=True)
def _numba_svd(J, calls):
    acc = 0.0
    for _ in range(calls):
        acc += np.linalg.svd(np.ascontiguousarray(J), full_matrices=False)[1][0]
    return acc


def _kernels(svd3=None, world_indices=None):
    """name -> a compiled loop (args, calls) of each kernel: this checkout's, or
    the ``svd3`` and ``world_indices`` given."""
    if svd3 is None:
        # The package's public modules (benchmarks take no private one): the same kernels.
        from drake_constrained.maths.indices import world_indices
        from drake_constrained.maths.kinematic_step import svd3

    @njit
    def svd3_loop(J, calls):
        acc = 0.0
        for _ in range(calls):
            acc += svd3(J)[1][0]
        return acc

    @njit
    def indices_loop(Z, Jv_E, J_kp, Jv_C, D_W, grad_k, grad_r, calls):
        acc = 0.0
        for _ in range(calls):
            acc += world_indices(Z, Jv_E, J_kp, Jv_C, D_W, True, True, 1, grad_k, grad_r)[1]
        return acc

    kernels = {"np.linalg.svd (numba), J_kp": lambda s, c: _numba_svd(s["J_kp"], c)}
    kernels["svd3, J_kp"] = lambda s, c: svd3_loop(s["J_kp"], c)
    kernels["svd3, J_rp"] = lambda s, c: svd3_loop(s["J_rp"], c)
    kernels["world_indices"] = lambda s, c: indices_loop(
        s["Z"], s["Jv_E"], s["J_kp"], s["Jv_C"], s["D_W"], s["grad_k"], s["grad_r"], c
    )
    return kernels


def states(duration: float):
    """Case I's kernel arguments at every 10th step of an sqp-daqp run (the law's
    own chain and constraint, as benchmarks/sqp_profile.py records them)."""
    from sqp_profile import record

    from drake_constrained.maths.chain import chain_kinematics
    from drake_constrained.maths.kinematic_step import null_basis
    from drake_constrained.maths.robot import load_arm
    from drake_constrained.scenario import load_scenario

    arm = load_arm(load_scenario("case1").robot)
    law, steps = record(0.5, duration, arm)
    chain = law.problem.chain
    D_W = np.ascontiguousarray(law.problem.constraint.D_W)
    out = []
    for args, _ in steps[::10]:
        q = args[0]
        Z, _, Jv_E, J_kp, _, Jv_C = chain_kinematics(q, *chain)
        k = J_kp.shape[1]
        N = null_basis(np.ascontiguousarray(D_W.T @ Jv_C))
        J_rp = np.ascontiguousarray(np.hstack([Jv_E[:, :k] @ N, Jv_E[:, k:]]))
        out.append(
            {
                "Z": Z,
                "Jv_E": Jv_E,
                "J_kp": np.ascontiguousarray(J_kp),
                "Jv_C": Jv_C,
                "D_W": D_W,
                "J_rp": J_rp,
                "grad_k": np.empty(q.size),
                "grad_r": np.empty(q.size),
            }
        )
    return out


def _against(path: str) -> dict:
    """The kernels of another checkout's _compiled_indices.py (``--against``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("against_compiled_indices", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    kernels = _kernels(module.svd3, module.world_indices)
    del kernels["np.linalg.svd (numba), J_kp"]  # the same in both
    return kernels


def _best(call, state, calls: int) -> float:
    start = time.thread_time()
    call(state, calls)
    return time.thread_time() - start


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="case I's run [s] (10)")
    parser.add_argument("--batches", type=int, default=30, help="batches per state (30)")
    parser.add_argument("--calls", type=int, default=200, help="calls per batch (200)")
    parser.add_argument("--against", help="another checkout's maths/_compiled_indices.py")
    args = parser.parse_args(argv)
    kernels = _kernels()
    other = _against(args.against) if args.against else {}
    visited = states(args.duration)
    for call in [*kernels.values(), *other.values()]:
        call(visited[0], 1)  # compile (or load) first
    load = os.getloadavg()[0]
    medians, ratios = {}, {}
    for name, call in kernels.items():
        per_state, per_other, per_ratio = [], [], []
        for state in visited:
            best, best_other = np.inf, np.inf
            for _ in range(args.batches):
                best = min(best, _best(call, state, args.calls))
                if name in other:
                    best_other = min(best_other, _best(other[name], state, args.calls))
            per_state.append(best / args.calls)
            per_other.append(best_other / args.calls)
            per_ratio.append(best / best_other)
        medians[name] = 1e6 * float(np.median(per_state))
        if name in other:
            medians[name + " (against)"] = 1e6 * float(np.median(per_other))
            ratios[name] = float(np.median(per_ratio))
    J_kp = visited[0]["J_kp"]
    print(
        f"case I, {len(visited)} states (J_kp {J_kp.shape[0]} x {J_kp.shape[1]}); load "
        f"{load:.1f} -> {os.getloadavg()[0]:.1f}; best of {args.batches} x {args.calls} "
        "calls per state, medians [us a call]"
    )
    for name, value in medians.items():
        print(f"  {name:<40s} {value:8.3f}")
    for name, value in ratios.items():
        print(f"  {name:<40s} {value:8.3f}x the other checkout's (median over states)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
