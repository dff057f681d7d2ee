"""Shared fixtures: the Baxter right arm, its kinematics and the paper's theta(0)."""

from __future__ import annotations

import numpy as np
import pytest

from drake_constrained.laws.problem import ControlProblem
from drake_constrained.maths.constraint import ConstraintSpec
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import PAPER_THETA0, Arm, load_arm
from fault_injection import fault_env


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
