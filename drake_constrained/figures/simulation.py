"""Figures of one simulation: what a user looks at after ``simulate``.

Pure plotting (matplotlib, Agg): each function takes a
:class:`~drake_constrained.simulation.SimulationResult` and returns a Figure.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _title(result) -> str:
    s = result.scenario
    c = s.controller
    detail = {
        "kinematic": f"K_k={c.K_k:g}, K_r={c.K_r:g}",
        "sqp": f"alpha={c.alpha:g}, delta={1e3 * c.delta:g} mm",
        "qp": f"alpha={c.alpha:g}, delta={1e3 * c.delta:g} mm",
    }.get(c.kind, "")
    return f"{s.name}: {c.kind} {detail} ({s.internal_loop.kind} loop){_status_note(result)}"


def _status_note(result) -> str:
    """The steps that were not plain solves, e.g. "; steps: 3 fallback, 2 inaccurate"."""
    s = result.summary
    if s is None:
        return ""
    parts = [
        f"{count} {label}"
        for count, label in (
            (s.solver_failures, "fallback"),
            (s.inaccurate_steps, "inaccurate"),
            (s.retried_steps, "retried"),
        )
        if count
    ]
    return f"\nsteps: {', '.join(parts)} of {s.steps}" if parts else ""


def path_3d(result, ax=None):
    """Desired vs actual end-effector path relative to p(0), in mm (Figures 7 and 9)."""
    fig = plt.figure(figsize=(6.4, 5.2)) if ax is None else ax.figure
    ax = ax or fig.add_subplot(projection="3d")
    p0 = result.p_d[0]
    d = 1e3 * (result.p_d - p0)
    e = 1e3 * (result.p_e - p0)
    ax.plot(d[:, 0], d[:, 1], d[:, 2], "k--", lw=1.2, label="desired p_d")
    ax.plot(e[:, 0], e[:, 1], e[:, 2], "r-", lw=0.9, label="actual p_e")
    ax.set_xlabel("x - x(0) [mm]")
    ax.set_ylabel("y - y(0) [mm]")
    ax.set_zlabel("z - z(0) [mm]")
    ax.legend(loc="upper left")
    ax.set_title(_title(result), fontsize=9)
    return fig


def time_series(result):
    """Tracking error, w_k, w_r, constraint error and joint angles against time."""
    t = result.t
    fig, axes = plt.subplots(5, 1, figsize=(8, 12), sharex=True)
    e = result.p_d - result.p_e
    axes[0].plot(t, 1e3 * np.linalg.norm(e, axis=1), "r", lw=1.0, label="|p_d - p_e|")
    axes[0].plot(t, 1e3 * np.abs(e).max(axis=1), "b", lw=0.8, label="largest axis |p_d,i - p_e,i|")
    if result.scenario.controller.kind in ("sqp", "qp"):
        axes[0].axhline(
            1e3 * result.scenario.controller.delta,
            color="grey",
            ls=":",
            label="tube delta, per axis",
        )
    axes[0].set_ylabel("tracking error [mm]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t, 1e3 * result.w_k, "C0")
    axes[1].set_ylabel("w_k x 10^3 [m^3]")
    axes[2].plot(t, result.w_r, "C1")
    axes[2].set_ylabel("w_r [m^3]")
    holonomic = result.scenario.constraint.kind.value != "body"
    if holonomic:
        for i in range(result.f.shape[1]):
            axes[3].plot(t, 1e6 * result.f[:, i], label=f"f_{i + 1}")
        axes[3].set_ylabel("constraint error f [um]")
    else:
        for i in range(result.velocity_residual.shape[1]):
            axes[3].plot(t[:-1], 1e6 * result.velocity_residual[:, i], label=f"row {i + 1}")
        axes[3].set_ylabel("A theta_dot [um/s]")
    axes[3].legend(loc="upper right", fontsize=8)
    for i in range(result.theta.shape[1]):
        axes[4].plot(t, result.theta[:, i], label=f"theta{i + 1}")
    axes[4].set_ylabel("joint angle [rad]")
    axes[4].set_xlabel("t [s]")
    axes[4].legend(loc="upper right", ncol=4, fontsize=7)
    axes[0].set_title(_title(result), fontsize=9)
    fig.tight_layout()
    return fig


def joint_limits(result, q_lower, q_upper):
    """Each joint angle against its limits, one panel per joint."""
    n = result.theta.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.4 * n + 1), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(result.t, result.theta[:, i], "b")
        ax.axhline(q_lower[i], color="r", ls="--", lw=0.8)
        ax.axhline(q_upper[i], color="r", ls="--", lw=0.8)
        ax.set_ylabel(f"theta{i + 1} [rad]", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    np.atleast_1d(axes)[0].set_title("joint angles (blue) and limits (red)", fontsize=9)
    fig.tight_layout()
    return fig


def save_figures(result, out_dir: str | Path, q_lower, q_upper) -> dict[str, Path]:
    """Draw and save, atomically, the three figures of one run in ``out_dir``:
    ``path_3d.png``, ``time_series.png``, ``joint_limits.png`` (the joint limits
    ``q_lower``, ``q_upper`` [rad]). Returns the paths by name (``path``,
    ``time_series``, ``joint_limits``)."""
    from drake_constrained.results import save_figure

    out = Path(out_dir)
    figures = {
        "path": (path_3d(result), "path_3d.png"),
        "time_series": (time_series(result), "time_series.png"),
        "joint_limits": (joint_limits(result, q_lower, q_upper), "joint_limits.png"),
    }
    written = {}
    for name, (fig, filename) in figures.items():
        written[name] = save_figure(fig, out / filename)
        plt.close(fig)
    return written
