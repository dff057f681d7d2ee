"""The paper's Figures 7 and 9: the desired path p_d, with the origin at p(0).

Adds the actual end-effector path p_e of one run when given. Arrays in the base
frame W [m]; drawn in mm relative to p(0) = p_d(0). Matplotlib's object API on the
Agg canvas (no pyplot).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from drake_constrained.results import save_figure


def plot_desired_path(
    p_d: np.ndarray,
    path: Path | str,
    *,
    p_e: np.ndarray | None = None,
    actual_label: str = "actual p_e",
    title: str = "",
) -> Path:
    """3D plot of ``p_d`` (N, 3) [m] and optionally ``p_e`` (M, 3) [m]; writes ``path``."""
    p0 = np.asarray(p_d[0])
    desired = 1e3 * (np.asarray(p_d) - p0)  # [mm]
    fig = Figure(figsize=(7.0, 5.8), dpi=150)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    ax.plot(desired[:, 0], desired[:, 1], desired[:, 2], "b-", lw=1.6, label=r"desired $p_d$")
    ax.scatter([0.0], [0.0], [0.0], color="k", s=20, label=r"$p(0)$")
    if p_e is not None:
        actual = 1e3 * (np.asarray(p_e) - p0)
        ax.plot(actual[:, 0], actual[:, 1], actual[:, 2], "r--", lw=0.9, label=actual_label)
    ax.set_xlabel(r"$x - x(0)$ [mm]")
    ax.set_ylabel(r"$y - y(0)$ [mm]")
    ax.set_zlabel(r"$z - z(0)$ [mm]")
    ax.legend(loc="upper left", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=150)
