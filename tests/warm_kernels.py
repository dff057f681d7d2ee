"""Compile (or load) the package's numba kernels once, before the suite's workers start.

``python tests/warm_kernels.py GROUP``: two control steps of each scenario of
``GROUPS[GROUP]`` (the kinds of run the suite simulates), so that their kernels are
in numba's on-disk cache (``drake_constrained/maths/__pycache__``). tests/conftest.py
starts one process per group, in parallel, from the xdist controller of a whole-suite
run: on a fresh clone the two workers (and the CLI, sweep and dask processes the
tests start) would otherwise each compile the same kernels when they first need them,
at the same time (~50 s of CPU for the kinematic law of case1 alone on today's
machine). On a warm cache each process only loads the kernels (~5 s). Nothing here
asserts anything: a scenario that fails is left to the tests that run it.
"""

from __future__ import annotations

import sys

#: Overrides of the scenario files, grouped so that the two processes compile mostly
#: different kernels (the SQP's loop and daqp; the QP, the servo and the heading).
GROUPS: tuple[tuple[tuple[str, dict], ...], ...] = (
    (
        ("case1", {}),
        ("case1", {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}),
        ("case1", {"controller.kind": "sqp"}),
        ("case1", {"constraint.kind": "body"}),
        (
            "case1",
            {
                "constraint.kind": "point",
                "constraint.H": [[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0, 0]],
            },
        ),
        ("panda_case1", {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}),
    ),
    (
        ("case1", {"controller.kind": "qp"}),
        ("case1", {"controller.kind": "qp", "controller.reconfigure": "auto"}),
        ("case1", {"controller.kind": "sqp", "internal_loop.kind": "dynamic"}),
        ("case1", {"controller.kind": "qp", "internal_loop.kind": "dynamic"}),
        ("case1", {"internal_loop.kind": "dynamic"}),
        ("panda_surgery_rcm", {}),
        ("case2", {"controller.kind": "qp"}),
    ),
)


def main(group: int) -> int:
    from drake_constrained.scenario import load_scenario
    from drake_constrained.simulation import simulate

    for name, overrides in GROUPS[group]:
        try:
            scenario = load_scenario(name, overrides)
            simulate(scenario=scenario.with_overrides({"duration": 2 * scenario.period}))
        except Exception as error:  # the tests of that kind of run say what is wrong
            print(f"warm_kernels: {name} {overrides}: {error!r}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1])))
