"""The paper's Figures 8 and 10 from the content of ``pareto.json``.

SQP alpha runs: non-dominated red, dominated blue, with the alpha of the front
points written beside them (those not crowding a label already drawn);
kinematic control (Table 2) green; the QP alpha runs (orange triangles, filled on
their own front), the diffik baselines (purple and brown), users' controllers
(swept: down triangles, filled on their own front; run once: crosses) and the
horizon optimum (black stars, only when it covers the whole task) when present;
a black x over every degraded run (the fallback replaced some of its steps).
Matplotlib's object API on the Agg canvas (no pyplot).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from drake_constrained.results import save_figure

_BASELINE_STYLE = {
    "diffik": {"color": "purple", "marker": "D", "label": "diffik"},
    "diffik-constrained": {"color": "saddlebrown", "marker": "P", "label": "diffik-constrained"},
}


def _xy(entries, keep=lambda e: True):
    chosen = [e for e in entries if e["W_k"] is not None and keep(e)]
    return [e["W_k"] for e in chosen], [e["W_r"] for e in chosen], chosen


#: Labels closer than this (as a fraction of the axes' data span) are dropped.
LABEL_SPACING = 0.05


def _labelled(front: list[dict], span: tuple[float, float]) -> list[dict]:
    """The front points that get an alpha label: the extremes of alpha first, then
    from high alpha down, each one far enough from those already labelled."""
    ordered = sorted(front, key=lambda e: e["alpha"], reverse=True)
    if len(ordered) > 2:
        ordered = [ordered[0], ordered[-1], *ordered[1:-1]]
    chosen: list[dict] = []
    for entry in ordered:
        if all(
            abs(entry["W_k"] - c["W_k"]) / span[0] > LABEL_SPACING
            or abs(entry["W_r"] - c["W_r"]) / span[1] > LABEL_SPACING
            for c in chosen
        ):
            chosen.append(entry)
    return chosen


def _spans(summary: dict) -> tuple[float, float]:
    entries = [
        e
        for key in ("runs", "qp", "kinematic", "baselines")
        for e in summary.get(key, [])
        if e["W_k"] is not None
    ]
    entries += [
        e
        for swept in summary.get("swept", {}).values()
        for e in swept["runs"]
        if e["W_k"] is not None
    ]
    if not entries:
        return (1.0, 1.0)
    spans = []
    for name in ("W_k", "W_r"):
        values = [e[name] for e in entries]
        spans.append(max(values) - min(values) or abs(max(values)) or 1.0)
    return (spans[0], spans[1])


def plot_front(summary: dict, path: Path | str, title: str = "") -> Path:
    """Draw (W_k, W_r) of every run in ``summary`` (``pareto.json``) to ``path``."""
    fig = Figure(figsize=(8.0, 6.0), dpi=150)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    runs = summary.get("runs", [])
    x, y, _ = _xy(runs, lambda e: not e["non_dominated"])
    if x:
        # Drawn over the front: near-ties would hide them under the red points.
        ax.scatter(x, y, s=12, color="tab:blue", label=f"SQP dominated ({len(x)})", zorder=6)
    x, y, front = _xy(runs, lambda e: e["non_dominated"])
    if x:
        ax.scatter(x, y, s=26, color="red", label=f"SQP non-dominated ({len(x)})", zorder=4)
        for entry in _labelled(front, _spans(summary)):
            ax.annotate(
                f"{entry['alpha']:g}",
                (entry["W_k"], entry["W_r"]),
                textcoords="offset points",
                xytext=(4, 3),
                fontsize=7,
                color="darkred",
                zorder=5,
            )
    _draw_swept(ax, summary)
    x, y, kinematic = _xy(summary.get("kinematic", []))
    if x:
        ax.scatter(
            x, y, s=40, marker="s", color="green", label="kinematic control (Table 2)", zorder=4
        )
        for entry in kinematic:
            ax.annotate(
                f"{entry['experiment']}",
                (entry["W_k"], entry["W_r"]),
                textcoords="offset points",
                xytext=(5, -9),
                fontsize=7,
                color="darkgreen",
            )
    x, y, optima = _xy(summary.get("optimal", []), lambda e: e.get("same_task"))
    if x:
        ax.scatter(
            x,
            y,
            s=70,
            marker="*",
            color="black",
            zorder=7,
            label=f"horizon optimum, global search ({len(x)} alphas)",
        )
        _bound_lines(ax, optima)
    for entry in summary.get("baselines", []):
        if entry["W_k"] is None:
            continue
        style = _BASELINE_STYLE.get(
            entry["method"], {"color": "gray", "marker": "x", "label": entry["method"]}
        )
        ax.scatter([entry["W_k"]], [entry["W_r"]], s=50, zorder=4, **style)
    every = [e for key in ("runs", "qp", "kinematic", "baselines") for e in summary.get(key, [])]
    every += [e for swept in summary.get("swept", {}).values() for e in swept["runs"]]
    degraded = [e for e in every if e.get("degraded") and e["W_k"] is not None]
    if degraded:
        left_out = ", left out of the front" if summary.get("exclude_degraded") else ""
        ax.scatter(
            [e["W_k"] for e in degraded],
            [e["W_r"] for e in degraded],
            s=70,
            marker="x",
            color="black",
            linewidths=1.2,
            zorder=7,
            label=f"degraded: fallback at some steps ({len(degraded)}{left_out})",
        )
    ax.set_xlabel(r"$W_k$ [m$^3$ s]")
    ax.set_ylabel(r"$W_r$ [m$^3$ s]")
    ax.ticklabel_format(axis="both", style="sci", scilimits=(-3, 3), useMathText=True)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    counts = (
        f"{summary.get('n_non_dominated', 0)} non-dominated, "
        f"{summary.get('n_dominated', 0)} dominated of {len(runs)} alpha runs"
    )
    if degraded:
        counts += f"; {len(degraded)} degraded (x)" + (
            ", excluded" if summary.get("exclude_degraded") else ""
        )
    ax.set_title((title + "\n" if title else "") + counts, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=150)


def _draw_swept(ax, summary: dict) -> None:
    """The QP's alpha runs and every other swept method's, dominated ones hollow."""
    qp = summary.get("qp", [])
    x, y, _ = _xy(qp, lambda e: not e["non_dominated"])
    if x:
        ax.scatter(
            x,
            y,
            s=22,
            marker="^",
            facecolors="none",
            edgecolors="darkorange",
            label=f"QP dominated ({len(x)})",
            zorder=2,
        )
    x, y, _ = _xy(qp, lambda e: e["non_dominated"])
    if x:
        ax.scatter(
            x,
            y,
            s=26,
            marker="^",
            color="darkorange",
            label=f"QP non-dominated ({len(x)})",
            zorder=3,
        )
    for i, (method, swept) in enumerate(summary.get("swept", {}).items()):
        color = f"C{(i + 4) % 10}"
        for on_front in (False, True):
            x, y, _ = _xy(swept["runs"], lambda e, f=on_front: e["non_dominated"] == f)
            if x:
                ax.scatter(
                    x,
                    y,
                    s=24,
                    marker="v",
                    zorder=3,
                    edgecolors=color,
                    facecolors=color if on_front else "none",
                    label=f"{method} {'non-' if on_front else ''}dominated ({len(x)})",
                )


def _bound_lines(ax, optima: list[dict]) -> None:
    """Per alpha, the upper bound as the line a_k W_k + a_r W_r = J_bound (a_k, a_r the
    run's weights: alpha, 1 - alpha for the paper's problem): no feasible trajectory
    lies beyond it (the achievable set is below every line)."""
    bounded = [e for e in optima if e.get("upper_bound")]
    if not bounded:
        return
    ax.autoscale_view()
    x_lo, x_hi = ax.get_xlim()
    y_lo, y_hi = ax.get_ylim()
    x_hi = max(x_hi, max(e["W_k"] for e in bounded) * 1.05)
    y_hi = max(y_hi, max(e["W_r"] for e in bounded) * 1.05)
    W_k = np.linspace(x_lo, x_hi, 200)
    for i, e in enumerate(bounded):
        a_k, a_r = e.get("weights") or (e["alpha"], 1.0 - e["alpha"])
        J = e["upper_bound"]
        if a_r <= 0.0:
            ax.plot(
                [J / a_k] * 2,
                [y_lo, y_hi],
                ls="--",
                lw=0.8,
                color="0.35",
                label="upper bound per alpha" if i == 0 else None,
            )
            continue
        W_r = (J - a_k * W_k) / a_r
        ax.plot(
            W_k,
            W_r,
            ls="--",
            lw=0.8,
            color="0.35",
            label="upper bound per alpha" if i == 0 else None,
        )
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
