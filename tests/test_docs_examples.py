"""The example of docs/controllers_in_diagrams.md runs as documented.

The Python block under "Our controller in your diagram" is executed as it stands
(a user's DiagramBuilder and MultibodyPlant, one of our controllers, Drake's own
Simulator); what it prints is then checked against the plant's own state.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

DOC = Path(__file__).resolve().parent.parent / "docs" / "controllers_in_diagrams.md"


def section_code(heading: str) -> str:
    text = DOC.read_text()
    section = text[text.index(f"## {heading}") :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_our_controller_runs_in_a_users_diagram(capsys):
    namespace: dict = {}
    exec(compile(section_code("Our controller in your diagram"), str(DOC), "exec"), namespace)
    printed = capsys.readouterr().out
    assert "tracking error max" in printed
    plant, context = namespace["plant"], namespace["simulator"].get_context()
    problem, path = namespace["problem"], namespace["path"]
    # Independently of the loggers: the plant's own final state against p_d(2 s).
    q = plant.GetPositions(plant.GetMyContextFromRoot(context))
    assert context.get_time() == 2.0
    cfg = problem.kinematics.at(q)
    assert np.linalg.norm(cfg.p_WE - path.evaluate(2.0)[0]) < 3e-3
    assert np.linalg.norm(q - namespace["q0"]) > 0.05  # it did move
    assert namespace["error"] < 3e-3
    assert namespace["drift"] < 2e-4
    # The controller ran every step in the user's diagram, and timed each.
    assert len(namespace["controller"].solve_times) == 200
