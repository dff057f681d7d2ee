"""Where sqp-daqp's step goes: the law's step split into its parts, per state.

    .venv/bin/python benchmarks/sqp_profile.py [--duration 40] [--alphas 0.5,0] [--repeats 5]

Case I's ideal loop is run once per alpha with ``sqp-daqp``; every call of the law's
``step`` is recorded with its inputs (and the solve's, made from them as the law
makes them). Each state is then replayed ``--repeats`` times and the
best thread CPU time kept per state (as ``step_tail.py``), for:

- ``law.step``: the whole law (the box, the tube, the solve, the result);
- ``solve``: :func:`~drake_constrained.maths.step_sqp.solve` (the Python wrapper's
  tuples, the compiled loop's dispatch, the copies of its results);
- ``loop``: the compiled loop called from Python with the arguments ready (numba's
  dispatch: type checks and unboxing of its arguments) and ``loop in numba``: the
  same loop called 5 times from compiled code (one dispatch for the 5);
- the loop with every evaluation done twice, and with every QP done twice: their
  excess over ``loop in numba`` is the evaluations' and the QPs' cost in the loop;
  the rest of ``loop in numba`` is the loop's own algebra (bounds, BFGS, merit);
- one evaluation (``program_terms``) at the step's start, and its parts: the
  chain's kinematics, both indices with their gradients (``world_indices``).

Prints medians [us] per step and the distribution of QPs and evaluations per step.
Runs against any checkout's package (the venv's): the same script times a before
and an after. The replayed loop's answers are checked against the run's, bit for bit.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time

import numpy as np


def best(call, repeats: int) -> float:
    """Best thread CPU time [s] of ``call()`` over ``repeats``."""
    out = np.inf
    for _ in range(repeats):
        start = time.thread_time()
        call()
        out = min(out, time.thread_time() - start)
    return out


def record(alpha: float, duration: float, arm):
    """Run case I with sqp-daqp; return the law and its recorded steps: (the step's
    arguments, its command)."""
    from drake_constrained.laws import sqp as sqp_law
    from drake_constrained.scenario import load_scenario
    from drake_constrained.simulation import simulate

    scenario = load_scenario(
        "case1",
        {
            "controller.kind": "sqp",
            "controller.solver": "sqp-daqp",
            "controller.alpha": alpha,
            "duration": duration,
        },
    )
    steps, laws = [], []
    original_step = sqp_law.SqpLaw.step

    def step(self, *args, **kwargs):
        if not laws:
            laws.append(self)
        frozen = [np.copy(a) if isinstance(a, np.ndarray) else a for a in args]
        if args[1] is args[0]:
            frozen[1] = frozen[0]  # theta_0 is theta (the ideal loop), as the law checks
        result = original_step(self, *args, **kwargs)
        steps.append((frozen, result.theta_dot.copy()))
        return result

    sqp_law.SqpLaw.step = step
    try:
        simulate(scenario=scenario, arm=arm)
    finally:
        sqp_law.SqpLaw.step = original_step
    return laws[0], steps


def solve_arguments(law, args):
    """(theta, x0, lower, upper, row_lower, row_upper, rho) and solve's keywords of
    the ideal loop's step ``args`` (law.step's: theta, theta_0, T, p_d, p_d_dot,
    p_d_next, previous, state), as the law makes them."""
    theta, p_d_next, previous, state = args[0], args[5], args[6], args[7]
    lower, upper = law.step_bounds(theta)
    m = law._workspace.rows - 3
    row_lower = np.concatenate([p_d_next - law.delta, np.zeros(m)])
    row_upper = np.concatenate([p_d_next + law.delta, np.zeros(m)])
    n = theta.size
    keywords = {
        "curvature": state.reshape(n, n).copy(),
        "workspace": law._workspace,
        "compiled": True,
    }
    return (theta, previous, lower, upper, row_lower, row_upper, law.regularization), keywords


def loops():
    """The compiled loop, its variants (each evaluation or QP twice) and a numba
    caller of each (no dispatch)."""
    from numba import njit

    from drake_constrained.maths import sqp_loop, step_sqp
    from drake_constrained.maths.step_terms import program_terms

    # (names before this branch: a leading underscore; the same functions)
    quadprog = getattr(step_sqp, "quadprog_native", None) or vars(step_sqp)["_quadprog_native"]

    @njit
    def evaluate_twice(x, grad, rows, jacobian, evaluation):
        program_terms(x, grad, rows, jacobian, evaluation)
        return program_terms(x, grad, rows, jacobian, evaluation)

    @njit
    def quadprog_twice(H, f, A, upper, lower, sense, primal_start, warm, qp_buffers):
        quadprog(H, f, A, upper, lower, sense, primal_start, warm, qp_buffers)
        return quadprog(H, f, A, upper, lower, sense, primal_start, warm, qp_buffers)

    plain = getattr(step_sqp, "compiled_sqp_loop", None) or vars(step_sqp)["_compiled_loop"]
    variants = {
        "loop in numba": plain,
        "evaluations twice": njit(sqp_loop.loop_with(evaluate_twice, quadprog)),
        "QPs twice": njit(sqp_loop.loop_with(program_terms, quadprog_twice)),
    }
    callers = {}
    for name, loop in variants.items():

        def make(loop=loop):
            @njit
            def caller(args, repeats):
                out = loop(*args)
                for _ in range(repeats - 1):
                    out = loop(*args)
                return out

            return caller

        callers[name] = make()
    return plain, callers


def loop_arguments(law, solve_args, keywords):
    """The compiled loop's arguments for one recorded solve (as solve makes them)."""
    from drake_constrained.maths import step_sqp

    theta, x0, lower, upper, row_lower, row_upper, rho = solve_args
    fast = law._fast
    fast.theta = theta
    w = law._workspace
    curvature = keywords.get("curvature")
    start = w.no_curvature if curvature is None else curvature.copy()
    options = step_sqp.DEFAULT_OPTIONS
    return (
        fast.evaluation,
        w.daqp.arguments,
        x0,
        lower,
        upper,
        row_lower,
        row_upper,
        float(rho),
        start,
        *options[:-1],
        *w.loop_arguments,
        w.daqp.x,
        w.daqp.lam,
    )


def part_times(times, law, solve_args, repeats: int) -> None:
    """One evaluation (program_terms) at the step's start, its chain kinematics and
    its indices (world_indices), each best of ``repeats``, into ``times``."""
    from drake_constrained.maths.chain import chain_kinematics
    from drake_constrained.maths.indices import world_indices
    from drake_constrained.maths.step_terms import program_terms

    fast, w = law._fast, law._workspace
    n = w.n
    x0 = np.clip(solve_args[1], solve_args[2], solve_args[3])
    grad, rows, jacobian = np.empty(n), np.empty(w.rows), np.empty((w.rows, n))
    evaluation = fast.evaluation
    times["evaluation"].append(
        best(lambda: program_terms(x0, grad, rows, jacobian, evaluation), repeats)
    )
    chain, D_W = law.problem.chain, law.problem.constraint.D_W
    q = solve_args[0] + law.period * x0
    times["chain kinematics"].append(best(lambda: chain_kinematics(q, *chain), repeats))
    Z, _, Jv_E, J_kp, _, Jv_C = chain_kinematics(q, *chain)
    gk, gr = np.empty(n), np.empty(n)
    want = (fast.weight_k != 0.0, fast.weight_r != 0.0, fast.kink_branch)
    times["world_indices"].append(
        best(lambda: world_indices(Z, Jv_E, J_kp, Jv_C, D_W, *want, gk, gr), repeats)
    )


def profile(alpha: float, duration: float, repeats: int, arm) -> dict:
    from drake_constrained.maths import step_sqp

    law, steps = record(alpha, duration, arm)
    plain, callers = loops()
    fast, w = law._fast, law._workspace
    times = collections.defaultdict(list)
    qps, evaluations = [], []
    same = True
    inner = 5  # the loop's calls per timing from numba
    for args, command in steps:
        solve_args, keywords = solve_arguments(law, args)

        def law_step(args=args):
            copied = list(args)
            copied[7] = copied[7].copy()  # the BFGS matrix, updated in place
            law.step(*copied)

        times["law.step"].append(best(law_step, repeats))

        def call_solve(solve_args=solve_args, keywords=keywords):
            fast.theta = solve_args[0]
            kw = dict(keywords, curvature=keywords["curvature"].copy())
            return step_sqp.solve(fast, *solve_args[1:], **kw)

        times["solve"].append(best(call_solve, repeats))
        arguments = loop_arguments(law, solve_args, keywords)
        out = plain(*arguments)
        qps.append(out[1])
        evaluations.append(out[2])
        same = same and w.answer.tobytes() == command.tobytes()
        times["loop"].append(best(lambda a=arguments: plain(*a), repeats))
        for name, caller in callers.items():
            seconds = best(lambda a=arguments, c=caller: c(a, inner), repeats)
            times[name].append(seconds / inner)
        # One evaluation at the step's start, and its parts.
        part_times(times, law, solve_args, repeats)
    return {
        "times": {k: np.asarray(v) for k, v in times.items()},
        "qps": np.asarray(qps),
        "evaluations": np.asarray(evaluations),
        "same": same,
    }


def main(argv=None) -> int:
    from drake_constrained.maths.robot import load_arm
    from drake_constrained.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0, help="t_f [s] (40)")
    parser.add_argument("--alphas", default="0.5,0", help="alphas, comma-separated")
    parser.add_argument("--repeats", type=int, default=5, help="replays per state (5)")
    args = parser.parse_args(argv)
    arm = load_arm(load_scenario("case1").robot)
    # Warm every kernel first (a short run, one replay).
    profile(0.5, 0.05, 1, arm)
    for alpha in (float(a) for a in args.alphas.split(",")):
        out = profile(alpha, args.duration, args.repeats, arm)
        t = {k: 1e6 * float(np.median(v)) for k, v in out["times"].items()}
        qps, evs = out["qps"], out["evaluations"]
        print(
            f"case I, alpha {alpha:g}, {args.duration:g} s, {qps.size} steps; load "
            f"{os.getloadavg()[0]:.1f}; best of {args.repeats} per state, medians [us]"
        )
        print(
            f"  QPs per step: mean {qps.mean():.3f}, "
            + ", ".join(f"{k}: {v}" for k, v in sorted(collections.Counter(qps).items()))
        )
        print(
            f"  evaluations per step: mean {evs.mean():.3f}, "
            + ", ".join(f"{k}: {v}" for k, v in sorted(collections.Counter(evs).items()))
        )
        for name, value in t.items():
            print(f"  {name:<20s} {value:8.2f}")
        inner = t["loop in numba"]
        evals = t["evaluations twice"] - inner
        qp = t["QPs twice"] - inner
        print(
            f"  split of 'loop in numba': evaluations {evals:.2f}, QPs {qp:.2f}, "
            f"the loop's algebra {inner - evals - qp:.2f}; dispatch {t['loop'] - inner:.2f}, "
            f"solve's Python {t['solve'] - t['loop']:.2f}, the law around it "
            f"{t['law.step'] - t['solve']:.2f}"
        )
        print(f"  replayed answers the run's, bit for bit: {out['same']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
