"""One scenario's run saved as an HTML replay with a recording Meshcat view: the run
simulated with the view (:func:`save_replay`), or a run already done shown from its
own logs (:func:`save_logged_replay`).

Above :mod:`~drake_constrained.simulation` (it runs one) and
:mod:`~drake_constrained.systems.visualization` (the view it records), so the
systems never import the simulation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource as LoggedTrajectory
from pydrake.trajectories import PiecewisePolynomial

from drake_constrained.errors import ValidationError
from drake_constrained.maths.robot import Arm, load_arm
from drake_constrained.simulation import Wiring, make_path, simulate
from drake_constrained.systems.controllers import ControlProblem
from drake_constrained.systems.trajectory import TrajectorySource
from drake_constrained.systems.visualization import add_meshcat


def save_replay(
    scenario, path: str | Path, *, arm: Arm | None = None, meshcat: Meshcat | None = None, **options
):
    """Simulate ``scenario`` with a recording Meshcat view and save the replay.

    Writes one self-contained HTML file at ``path`` (it plays the motion in a
    browser with no server) and returns the
    :class:`~drake_constrained.simulation.SimulationResult` of the run; ``options``
    go to :class:`~drake_constrained.systems.visualization.MeshcatView` (e.g.
    ``debug=False``: the arm and the path only).
    """
    view = add_meshcat(meshcat, record=True, **options)
    result = simulate(scenario=scenario, arm=arm, extras=[view])
    view.finish()
    view.save_html(path)
    return result


def save_logged_replay(
    scenario,
    t: np.ndarray,
    theta: np.ndarray,
    path: str | Path,
    *,
    arm: Arm | None = None,
    meshcat: Meshcat | None = None,
    **options,
) -> Path:
    """The replay of a run of ``scenario`` on the ideal loop from its own logs, saved
    at ``path`` as :func:`save_replay` does, without simulating the run again.

    ``t`` (N+1,) [s] and ``theta`` (N+1, n) [rad]: the run's samples at t_n = n T
    (:class:`~drake_constrained.simulation.SimulationResult`'s, the run's end
    included). The same view is driven by theta(t) instead of the closed loop: on
    the ideal loop the command is constant over each period and explicit Euler
    at T exact (:func:`~drake_constrained.simulation.simulate`), so theta is linear
    between samples and its first-order hold is the run's theta at every event
    time of the view (the visualizer's frames, the markers', the debug drawings'),
    p_d(t) from the same trajectory source. What it shows is the run itself; a
    simulated replay is another simulation, whose view's events split the
    integration steps (rounding-level changes, up to ~4e-6 rad after 40 s).
    """
    if scenario.internal_loop.kind != "ideal":
        raise ValidationError(
            "internal_loop.kind", scenario.internal_loop.kind, "ideal (a logged replay)"
        )
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    if t.ndim != 1 or t.size < 2 or theta.shape[0] != t.size:
        raise ValidationError("t, theta", (t.shape, theta.shape), "(N+1,) and (N+1, n), N >= 1")
    arm = arm if arm is not None else load_arm(scenario.robot)
    problem = ControlProblem.create(arm, scenario.constraint, scenario.q0)
    builder = DiagramBuilder()
    trajectory = builder.AddSystem(TrajectorySource(make_path(scenario, problem), scenario.period))
    logged = builder.AddNamedSystem(
        "logged_theta", LoggedTrajectory(PiecewisePolynomial.FirstOrderHold(t, theta.T))
    )
    wiring = Wiring(builder, scenario, problem, logged.get_output_port(), trajectory, None, None)
    view = add_meshcat(meshcat, record=True, **options)
    view(wiring)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    # simulate's end: N T, the same float as its AdvanceTo (a run stopped early: its
    # last sample).
    steps = t.size - 1
    simulator.AdvanceTo(steps * scenario.period if steps == scenario.steps else float(t[-1]))
    view.finish()
    return view.save_html(path)
