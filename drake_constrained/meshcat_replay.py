"""One scenario simulated with a recording Meshcat view and saved as an HTML replay.

Above :mod:`~drake_constrained.simulation` (it runs one) and
:mod:`~drake_constrained.systems.visualization` (the view it records), so the
systems never import the simulation.
"""

from __future__ import annotations

from pathlib import Path

from pydrake.geometry import Meshcat

from drake_constrained.maths.robot import Arm
from drake_constrained.simulation import simulate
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
