"""The wall-clock time of each control step, and what a controller reports of its
steps: measurements of one run, kept out of the Context and off the controller
system.

Not simulation state: in the Context it would make the states of two identical
runs differ, and a cloned Context would carry another run's measurement. A
:class:`StepTimes` belongs to whoever runs the diagram:
:func:`~drake_constrained.simulation.simulate` makes one per run and lends it to
the controller for that run (:meth:`ControllerSystem.timed_into
<drake_constrained.systems.controllers.base.ControllerSystem.timed_into>`), so a
controller simulated many times keeps nothing of its past runs. Outside
``simulate`` (a user's own ``Simulator``) the controller times into a recorder
of its own, ``controller.solve_times``.
"""

from __future__ import annotations

import numpy as np


class StepTimes:
    """Wall-clock seconds [s] of each ``compute()``, in the order the steps ran
    (with one Context per diagram, entry i is step i), and ``reports``: what the
    controller said of its steps, in the order it said it (``controller.reconfigure``'s
    searches and revisits)."""

    __slots__ = ("seconds", "reports")

    def __init__(self):
        self.seconds: list[float] = []
        self.reports: list[dict] = []

    def __len__(self) -> int:
        return len(self.seconds)

    def last(self, steps: int) -> np.ndarray:
        """The last ``steps`` times [s]; NaN for all of them when fewer were timed."""
        if len(self.seconds) < steps:
            return np.full(steps, np.nan)
        return np.asarray(self.seconds[len(self.seconds) - steps :], dtype=float)
