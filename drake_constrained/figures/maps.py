"""Figures 5 and 6 of the paper from :class:`~drake_constrained.maths.index_maps.IndexMap` grids.

Matplotlib through its object API on the Agg canvas (no pyplot, no display, no
global backend switch), so it is safe in worker processes and tests.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from drake_constrained.maths.index_maps import IndexMap

_DPI = 150


def _theta_label(joint: int) -> str:
    return rf"$\theta_{joint}$ [rad]"


def _reference_note(index_map: IndexMap, held: list[int]) -> str:
    names = ", ".join(rf"$\theta_{j}$" for j in held)
    return f"{names} at the paper's " + r"$\theta(0)$"


def plot_w_k_surface(index_map: IndexMap, path: Path | str) -> Path:
    """Figure 5: 3D surface of w_k x 10^3 over (theta2, theta3); writes a PNG."""
    X, Y = np.meshgrid(index_map.x, index_map.y, indexing="ij")
    Z = index_map.values * 1e3  # [10^-3 m^3]
    fig = Figure(figsize=(7.5, 5.5), dpi=_DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    surface = ax.plot_surface(
        X,
        Y,
        Z,
        cmap="jet",
        vmin=0.0,
        vmax=Z.max(),
        rstride=1,
        cstride=1,
        linewidth=0,
        antialiased=True,
    )
    ax.set_xlabel(_theta_label(index_map.x_joint))
    ax.set_ylabel(_theta_label(index_map.y_joint))
    ax.set_zlabel(r"$w_k \times 10^3$ [m$^3$]")
    ax.view_init(elev=25, azim=-35)  # theta3 across: every zero in view
    held = [
        j
        for j in range(1, index_map.q_ref.size + 1)
        if j not in (index_map.x_joint, index_map.y_joint)
    ]
    ax.set_title(
        r"Manipulability $w_k$ ($k = 4$, position Jacobian of $F_4$), "
        r"$\times 10^3$"
        + "\n"
        + _reference_note(index_map, held)
        + f"; peak {Z.max():.3f}"
        + r" $\times 10^{-3}$ m$^3$",
        fontsize=10,
    )
    colorbar = fig.colorbar(surface, ax=ax, shrink=0.6, pad=0.1)
    colorbar.set_label(r"$w_k \times 10^3$ [m$^3$]")
    return _save(fig, path)


def plot_w_r_map(index_map: IndexMap, path: Path | str) -> Path:
    """Figure 6: colour map of w_r over (theta5, theta6); writes a PNG.

    Dark blue is low (near a singular configuration), dark red high (jet).
    """
    fig = Figure(figsize=(7.0, 5.5), dpi=_DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    mesh = ax.pcolormesh(index_map.x, index_map.y, index_map.values.T, cmap="jet", shading="auto")
    ax.set_xlabel(_theta_label(index_map.x_joint))
    ax.set_ylabel(_theta_label(index_map.y_joint))
    held = [
        j
        for j in range(1, index_map.q_ref.size + 1)
        if j not in (index_map.x_joint, index_map.y_joint)
    ]
    ax.set_title(
        r"Manipulability $w_r$ with the plane constraint between $F_4$ and $F_5$"
        + "\n"
        + _reference_note(index_map, held)
        + r" ($w_r$ does not depend on $\theta_7$)",
        fontsize=10,
    )
    colorbar = fig.colorbar(mesh, ax=ax)
    colorbar.set_label(r"$w_r$ [m$^3$]")
    return _save(fig, path)


def _save(fig: Figure, path: Path | str) -> Path:
    path = Path(path)
    fig.tight_layout()
    from drake_constrained.results import save_figure

    return save_figure(fig, path, dpi=_DPI)  # atomic; an OS error is one OutputError
