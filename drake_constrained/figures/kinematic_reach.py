"""Figures of :mod:`drake_constrained.studies.kinematic_reach`, from its summary.

``plot_gains``: W_r, W_k, tracking and constraint against K_r (log axis), one
line per null-space law and internal loop, diverged runs left out of the W panels
and crossed in the others, the SQP's alpha = 0 W_r and alpha = 1 W_k and the
K_r = 0 run as horizontal lines. ``plot_fronts``: the
(W_k, W_r) plane with the SQP fronts per tube width and kinematic control.
Matplotlib's object API on the Agg canvas (no pyplot).
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from drake_constrained.results import save_figure

_STYLE = {
    ("ideal", "gradient"): ("tab:blue", "-", "o"),
    ("ideal", "bounded"): ("tab:green", "-", "s"),
    ("dynamic", "gradient"): ("tab:red", "--", "o"),
    ("dynamic", "bounded"): ("tab:olive", "--", "s"),
}
_DELTA_COLOURS = ("tab:purple", "tab:orange", "tab:red")


def plot_gains(summary: dict, path: Path | str) -> Path:
    fig = Figure(figsize=(11, 8), dpi=120)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex=True)
    panels = [
        ("W_r", "W_r [m^3 s]", False),
        ("W_k", "W_k [m^3 s]", True),
        ("tracking_error_max_m", "tracking error max [m]", True),
        ("constraint_violation_max", "constraint violation max [m]", True),
    ]
    rows = [r for r in summary["gains"] if r["K_r"] > 0]
    for ax, (key, label, log) in zip(axes.flat, panels, strict=True):
        for (loop, law), (colour, line, marker) in _STYLE.items():
            chosen = sorted(
                (r for r in rows if r["loop"] == loop and r["law"] == law and r[key] is not None),
                key=lambda r: r["K_r"],
            )
            kept = [r for r in chosen if r["verdict"] != "diverged"]
            ax.plot(
                [r["K_r"] for r in kept],
                [r[key] for r in kept],
                line,
                color=colour,
                marker=marker,
                ms=4,
                label=f"{law}, {loop} loop",
            )
            gone = [r for r in chosen if r["verdict"] == "diverged"]
            if gone and key not in ("W_r", "W_k"):
                ax.plot([r["K_r"] for r in gone], [r[key] for r in gone], "x", color=colour, ms=8)
        ax.set_xscale("log")
        if log:
            ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    ends = summary["sqp_ends"]
    # Each end of the SQP's front, as a line on the index it maximises.
    end_lines = (("0", "W_r", axes[0, 0]), ("1", "W_k", axes[0, 1]))
    for (delta, end), colour in zip(ends.items(), _DELTA_COLOURS, strict=False):
        for alpha, index, ax in end_lines:
            point = end.get(f"alpha={alpha}")
            if point and point[index] is not None:
                label = f"SQP alpha = {alpha}, delta = {delta} m"
                ax.axhline(point[index], color=colour, ls=":", label=label)
    zero = next(
        (
            r
            for r in summary["gains"]
            if r["K_r"] == 0 and r["loop"] == "ideal" and r["W_r"] is not None
        ),
        None,
    )
    if zero is not None:
        axes[0, 0].axhline(zero["W_r"], color="k", lw=0.8, label="K_r = 0")
        axes[0, 1].axhline(zero["W_k"], color="k", lw=0.8, label="K_r = 0")
    axes[1, 0].axhline(1e-3, color="k", lw=0.8, ls=":")
    axes[1, 1].axhline(1e-6, color="k", lw=0.8, ls=":")
    for ax in axes[1]:
        ax.set_xlabel("K_r [rad/s per m^3/rad]")
    axes[0, 0].legend(fontsize=7)
    axes[0, 1].legend(fontsize=7)
    fig.suptitle(
        "Kinematic control on case I against K_r (x: diverged; dotted: the "
        "requirements, 1 mm and 1e-6 m)"
    )
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_points(ax, rows, fmt: str, **style) -> None:
    """The rows' (W_k, W_r) [m^3 s] as one line (matplotlib's ``fmt`` and style)."""
    rows = list(rows)
    ax.plot([r["W_k"] for r in rows], [r["W_r"] for r in rows], fmt, **style)


def _by_alpha(rows) -> list[dict]:
    """The rows with a W_k, in order of alpha (a front's points along it)."""
    return sorted((r for r in rows if r["W_k"] is not None), key=lambda r: r["alpha"])


def plot_fronts(summary: dict, path: Path | str) -> Path:
    fig = Figure(figsize=(8, 6), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    sqp = summary["fronts"]["sqp"]
    deltas = sorted({r["delta"] for r in sqp})
    for delta, colour in zip(deltas, _DELTA_COLOURS, strict=False):
        chosen = _by_alpha(r for r in sqp if r["delta"] == delta)
        _plot_points(ax, chosen, "-o", ms=4, color=colour, label=f"SQP, delta = {delta:g} m")
    _plot_points(
        ax,
        _by_alpha(summary["fronts"]["kinematic"]),
        "--s",
        ms=5,
        color="tab:green",
        mfc="none",
        label=f"kinematic, bounded, (K_k, K_r) = {summary['front_gain']:g} (alpha, 1 - alpha)",
    )
    sweep = [
        r
        for r in summary["gains"]
        if r["loop"] == "ideal" and r["W_k"] is not None and r["verdict"] != "diverged"
    ]
    for law, marker in (("gradient", "^"), ("bounded", "v")):
        chosen = [r for r in sweep if r["law"] == law]
        label = f"kinematic K_r sweep, {law} (not diverged)"
        _plot_points(ax, chosen, marker, ms=5, color="tab:gray", label=label)
    ax.set_xlabel("W_k [m^3 s]")
    ax.set_ylabel("W_r [m^3 s]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Case I: the SQP at three tube widths and kinematic control")
    fig.tight_layout()
    return save_figure(fig, path)
