"""docs/tutorial.ipynb runs from top to bottom (nbclient, a fresh kernel), so it
never goes stale; what its cells print is checked against the runs themselves."""

from __future__ import annotations

import re
from pathlib import Path

NOTEBOOK = Path(__file__).resolve().parents[1] / "docs" / "tutorial.ipynb"


def _text(cell) -> str:
    return "".join(
        out.get("text", "") for out in cell.get("outputs", []) if out.get("output_type") == "stream"
    )


def test_the_tutorial_notebook_runs(tmp_path):
    import nbformat
    from nbclient import NotebookClient

    notebook = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(
        notebook,
        timeout=300,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    ).execute()
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert all(not any(o.get("output_type") == "error" for o in c.get("outputs", [])) for c in code)
    printed = "\n".join(_text(c) for c in code)
    assert "closed_loop_kinematic" in printed
    assert re.search(r"W_r = 0\.\d+ m\^3 s", printed)
    assert "stopped: None" in printed
    # The plot cell drew a figure; the MeshCat cell wrote its replay where it ran.
    assert any(
        o.get("output_type") == "display_data" and "image/png" in o.get("data", {})
        for c in code
        for o in c.get("outputs", [])
    )
    assert (tmp_path / "tutorial_replay.html").stat().st_size > 100_000
    # The sweep ran three alphas; the user's controller tracked but let the plane drift.
    assert len(re.findall(r"alpha = \d\.\d: W_k", printed)) == 3
    drift = float(re.search(r"yours: .* plane drift ([\d.]+) mm", printed).group(1))
    assert drift > 0.01
