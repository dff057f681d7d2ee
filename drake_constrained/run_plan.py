"""The plan of a run before it starts: how many control steps, how much memory
its logs will take, and whether the machine has that much.

A simulation keeps every control step's logs in memory until the end (Drake's
``VectorLog`` s, then the arrays of
:class:`~drake_constrained.simulation.SimulationResult`), so a duration typed
1000 times too long asks for 1000 times the memory. :func:`plan_run` estimates
it from the scenario alone; :func:`check_plan` refuses, in one line naming the
figures, a run that cannot fit, before any work.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

from drake_constrained.errors import ValidationError
from drake_constrained.scenario_data import Scenario

#: Peak memory per logged number [bytes]: 8 per float64 times 3, for Drake's logs
#: (whose capacity grows ahead of their content) and the result's copies made
#: from them at the end. Measured (kinematic control, case I, 40 000 and 160 000
#: steps): the result's arrays hold 224 B per step (28 numbers), the process's
#: peak resident memory grew by 510 and 460 B per step; the estimate (30 numbers,
#: 720 B) keeps ~1.5x of room.
BYTES_PER_NUMBER = 24

#: Runs of more steps than this get their plan printed before they start.
LONG_RUN_STEPS = 1_000_000


class RunPlan(NamedTuple):
    """What a run will ask of the machine.

    Attributes:
        steps: control steps of one run, round(t_f / T).
        bytes_per_run: estimated peak memory of one run's logs [bytes].
        runs_at_once: runs held in memory at the same time (a sweep's local workers).
        available_bytes: memory available to this process now [bytes], or None
            where unknown.
    """

    steps: int
    bytes_per_run: int
    runs_at_once: int
    available_bytes: int | None

    @property
    def total_bytes(self) -> int:
        return self.bytes_per_run * self.runs_at_once

    def describe(self) -> str:
        at_once = f" x {self.runs_at_once} runs at once" if self.runs_at_once > 1 else ""
        available = (
            f", {_gb(self.available_bytes)} available" if self.available_bytes is not None else ""
        )
        return (
            f"{self.steps:,} control steps per run, logs ~{_gb(self.bytes_per_run)}"
            f"{at_once}{available}"
        )


def _gb(value: float) -> str:
    return f"{value / 1e9:.3g} GB"


def numbers_per_step(scenario: Scenario) -> int:
    """The numbers logged per control step: t, theta, p_d, p_e, w_k, w_r, f,
    theta_dot_d, status and the velocity residuals (the result's arrays), plus
    the solve time."""
    n = scenario.robot.n
    m = len(scenario.constraint.H) if scenario.constraint.H is not None else 3
    return 1 + n + 3 + 3 + 1 + 1 + m + n + 3 + 2 + 1


def available_memory() -> int | None:
    """Bytes this process can still use: the system's MemAvailable, capped by the
    cgroup's limit (a container's) when there is one; None where unknown."""
    found = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    for limit, usage in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        try:
            cap = Path(limit).read_text().strip()
            if cap != "max" and int(cap) < 1 << 60:
                found.append(max(0, int(cap) - int(Path(usage).read_text())))
                break
        except (OSError, ValueError):
            continue
    if not found:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError, AttributeError):
            return None
    return min(found)


def plan_run(scenario: Scenario, runs_at_once: int = 1) -> RunPlan:
    """The plan of running ``scenario`` (``runs_at_once`` copies at a time)."""
    steps = scenario.steps
    return RunPlan(
        steps,
        (steps + 1) * numbers_per_step(scenario) * BYTES_PER_NUMBER,
        max(1, int(runs_at_once)),
        available_memory(),
    )


def check_plan(
    plan: RunPlan, *, field: str = "duration", value=None, flag: str = "--no-memory-check"
) -> None:
    """ValidationError naming ``field`` when the plan's logs exceed the available
    memory (``flag`` is how the user goes on anyway)."""
    if plan.available_bytes is None or plan.total_bytes <= plan.available_bytes:
        return
    raise ValidationError(
        field,
        value,
        f"a run whose logs fit in memory: "
        f"{plan.describe()}; shorten the run, or pass {flag} to "
        "start it anyway",
    )
