"""``drake-constrained maps``: the paper's Figures 5 and 6 and their grid data.

Writes ``fig5_w_k.png`` / ``fig5_w_k.npz`` (w_k over theta2 x theta3) and
``fig6_w_r.png`` / ``fig6_w_r.npz`` (w_r over theta5 x theta6, plane constraint),
the other joints at theta(0). The npz files hold the axes [rad], the values
[m^3] (``values[i, j]`` at (x[i], y[j])) and ``q_ref``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_constrained.commands._scenario_args import add_output_folder
from drake_constrained.maths.index_maps import DEFAULT_RESOLUTION, paper_maps
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import load_arm

#: Above this the maps take minutes; refuse rather than hang.
MAX_RESOLUTION = 1000


def resolution(text: str) -> int:
    """argparse type: an integer number of grid points per axis, 2..1000."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not an integer: {text!r} (grid points per axis)"
        ) from None
    if not 2 <= value <= MAX_RESOLUTION:
        raise argparse.ArgumentTypeError(
            f"{value} is outside 2..{MAX_RESOLUTION} (grid points per axis)"
        )
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_output_folder(parser, "output folder (created if missing)")
    parser.add_argument(
        "--resolution",
        type=resolution,
        default=DEFAULT_RESOLUTION,
        metavar="N",
        help=f"grid points per axis (default {DEFAULT_RESOLUTION})",
    )


def run(args: argparse.Namespace) -> int:
    # Imported here so that `inspect` does not pay for matplotlib.
    from drake_constrained.figures.maps import plot_w_k_surface, plot_w_r_map
    from drake_constrained.results import check_output_folder, write_npz

    out: Path = check_output_folder(args.out)
    fig5, fig6 = paper_maps(Kinematics(load_arm()), args.resolution)
    written = []
    for index_map, stem, plot in (
        (fig5, "fig5_w_k", plot_w_k_surface),
        (fig6, "fig6_w_r", plot_w_r_map),
    ):
        write_npz(out / f"{stem}.npz", index_map.as_arrays())
        written += [plot(index_map, out / f"{stem}.png"), out / f"{stem}.npz"]
    print(
        f"w_k over theta2 x theta3: max {fig5.values.max():.4e} m^3, "
        f"min {fig5.values.min():.2e} m^3"
    )
    print(
        f"w_r over theta5 x theta6: max {fig6.values.max():.4e} m^3, "
        f"min {fig6.values.min():.2e} m^3"
    )
    for path in written:
        print(f"wrote {path}")
    return 0
