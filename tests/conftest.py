"""Shared fixtures: the Baxter right arm, its kinematics and the paper's theta(0)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drake_constrained.laws.problem import ControlProblem
from drake_constrained.maths.constraint import ConstraintSpec
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import PAPER_THETA0, Arm, load_arm
from fault_injection import fault_env

WARM_KERNELS = Path(__file__).with_name("warm_kernels.py")
#: [s] at most for the warm-up's processes (~200 s cold at load 5 on today's machine).
WARM_TIMEOUT = 900.0


def pytest_configure(config: pytest.Config) -> None:
    """In the xdist controller of a whole-suite run (``pytest -n 2``, no paths
    given), compile the package's numba kernels into the on-disk cache first, one
    process per group of tests/warm_kernels.py, in parallel, before the workers
    start: else on a fresh clone both workers and the processes the tests start
    compile the same kernels at the same time (tests/warm_kernels.py). A run of a
    few files, or without xdist, compiles what it needs as before."""
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    if config.option.collectonly:
        return
    if config.args_source != pytest.Config.ArgsSource.TESTPATHS:
        return
    from warm_kernels import GROUPS

    start = time.monotonic()
    processes = [
        subprocess.Popen([sys.executable, str(WARM_KERNELS), str(group)], stdout=subprocess.DEVNULL)
        for group in range(len(GROUPS))
    ]
    for process in processes:
        try:
            process.wait(timeout=WARM_TIMEOUT)
        except subprocess.TimeoutExpired:  # the tests compile what is missing
            process.kill()
            process.wait()
    # Before pytest's own clock starts: its "passed in ..." leaves this out.
    print(f"tests/warm_kernels.py: {time.monotonic() - start:.0f} s", file=sys.stderr)


@pytest.fixture(scope="session")
def arm() -> Arm:
    """The Baxter right arm (loaded once per session; do not mutate)."""
    return load_arm()


@pytest.fixture(scope="session")
def kin(arm: Arm) -> Kinematics:
    """A Kinematics on ``arm`` (stateless apart from its one-entry cache)."""
    return Kinematics(arm)


@pytest.fixture
def q0() -> np.ndarray:
    """The paper's theta(0) [rad], a fresh copy per test."""
    return np.array(PAPER_THETA0, dtype=float)


@pytest.fixture(scope="module")
def problem(arm: Arm) -> ControlProblem:
    """The paper's problem: Baxter, the default plane constraint anchored at theta(0)."""
    return ControlProblem.create(arm, ConstraintSpec(), PAPER_THETA0)


@pytest.fixture
def inject_faults(monkeypatch):
    """``inject_faults(fault, gate=..., count=...)``: the fault hook's variables
    (tests/fault_injection.py) set for every worker process this test starts."""

    def inject(fault: str | None = None, *, gate=None, count=None) -> None:
        for name, value in fault_env(fault, gate=gate, count=count).items():
            monkeypatch.setenv(name, value)

    return inject
