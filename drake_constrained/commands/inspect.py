"""``drake-constrained inspect``: kinematics, constraint and indices at one q.

The constraint is anchored at the paper's theta(0) (its plane, line or point is
the one through p_c(theta(0))), whatever q is inspected; the human-readable
output therefore also shows the residual f(q) of the holonomic kinds.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from drake_constrained.commands._scenario_args import add_allow_import
from drake_constrained.maths.constraint import Constraint, ConstraintKind, ConstraintSpec
from drake_constrained.maths.indices import evaluate_indices
from drake_constrained.maths.inspection import describe
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import PAPER_THETA0, load_arm
from drake_constrained.scenario import load_scenario


def joint_angles(text: str) -> list[float]:
    """argparse type: comma-separated numbers [rad] (count and limits checked later)."""
    parts = [part.strip() for part in text.split(",")]
    values = []
    for i, part in enumerate(parts, start=1):
        try:
            values.append(float(part))  # reads 1e-5 and .5; nan, inf refused later
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"entry {i} of {text!r} is not a number: {part!r} "
                "(expected comma-separated angles in rad)"
            ) from None
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--q",
        type=joint_angles,
        default=None,
        metavar="Q1,...,Q7",
        help="joint angles [rad], comma-separated; default the paper's theta(0) "
        "= 0,-pi/6,pi/2,pi/4,-pi/3,pi/4,0 (write --q=-0.1,... if the first is "
        "negative)",
    )
    parser.add_argument(
        "--constraint",
        choices=[kind.value for kind in ConstraintKind],
        default=None,
        help="constraint kind with its default H, anchored at theta(0) (default: the "
        "scenario's constraint, or plane)",
    )
    parser.add_argument(
        "--scenario",
        default=None,
        metavar="FILE",
        help="take the robot, theta(0) (the default --q and the anchor) and the "
        "constraint from this scenario (a bare name is looked up in sims/); "
        "default: the paper's Baxter arm and theta(0)",
    )
    add_allow_import(parser)
    parser.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (SI units, base frame) instead of text",
    )
    parser.add_argument(
        "--meshcat",
        action="store_true",
        help="live MeshCat view (prints the URL): the arm under Drake's JointSliders "
        "from --q, with w_k, w_r, f and the joint-limit margins in the control panel "
        "and on the terminal as the sliders move; Ctrl-C ends it",
    )
    parser.add_argument(
        "--meshcat-wait",
        type=_seconds,
        default=None,
        metavar="S",
        help="with --meshcat (implied): end after S seconds instead of at Ctrl-C",
    )


def run(args: argparse.Namespace) -> int:
    if args.scenario is None:
        arm, theta0 = load_arm(), PAPER_THETA0
        spec = ConstraintSpec(kind=ConstraintKind(args.constraint or "plane"))
    else:
        scenario = load_scenario(args.scenario)
        arm, theta0 = load_arm(scenario.robot), scenario.q0
        spec = (
            scenario.constraint
            if args.constraint is None
            else ConstraintSpec(kind=ConstraintKind(args.constraint))
        )
    q = arm.check_configuration(theta0 if args.q is None else args.q, "q")
    if args.meshcat or args.meshcat_wait is not None:
        return _live(arm, spec, theta0, q, args.meshcat_wait)
    kin = Kinematics(arm)
    constraint = Constraint(spec, kin.at(np.asarray(theta0, dtype=float)))
    cfg = kin.at(q)
    indices = evaluate_indices(cfg, constraint)
    info = describe(cfg, constraint, indices)
    if args.json:
        print(json.dumps(info))
        return 0
    residual = constraint.residual(cfg)
    print(_text(arm.spec.name, info, residual, constraint.m, constraint.k))
    return 0


def _seconds(text: str) -> float:
    """argparse type: a finite number of seconds >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds >= 0")
    return value


def _live(arm, spec, theta0, q, seconds: float | None) -> int:
    """The sliders' view from ``q`` (the constraint anchored at ``theta0``)."""
    import sys

    from drake_constrained.systems.inspect_view import InspectView, report_line

    view = InspectView(arm.spec, spec, theta0)
    for name, value in zip(arm.spec.joint_names, q, strict=True):
        view.meshcat.SetSliderValue(name, float(value))
    until = "Ctrl-C" if seconds is None else f"{seconds:g} s or Ctrl-C"
    print(
        f"Meshcat: {view.meshcat.web_url()} (move the joint sliders; {until} ends it)",
        file=sys.stderr,
    )
    try:
        view.run(
            lambda values: print(report_line(values, arm.spec.joint_names), flush=True),
            duration=seconds,
        )
    except KeyboardInterrupt:
        print("inspect: stopped", file=sys.stderr)
    return 0


def _vector(values, scale: float = 1.0, fmt: str = "{:+.4f}") -> str:
    return "[" + ", ".join(fmt.format(v * scale) for v in values) + "]"


def _matrix(rows, indent: str, fmt: str = "{:+.5f}") -> str:
    return "\n".join(indent + _vector(row, fmt=fmt) for row in rows)


def _text(name: str, info: dict, residual: np.ndarray, m: int, k: int) -> str:
    q_deg = [math.degrees(v) for v in info["q"]]
    e = "{:+.4e}"
    lines = [
        f"{name}: all positions in the base frame",
        f"  q        [rad]   {_vector(info['q'])}",
        f"           [deg]   {_vector(q_deg, fmt='{:+.2f}')}",
        f"  p_e      [mm]    {_vector(info['p_e'], 1e3, '{:.1f}')}  (end-effector)",
        f"  p_c      [mm]    {_vector(info['p_c'], 1e3, '{:.1f}')}  (constraint point)",
        f"constraint: {info['constraint_kind']} (m = {m}, k = {k}), anchored at theta(0)",
    ]
    if info["constraint_kind"] == ConstraintKind.BODY.value:
        lines.append("  f(q)     (velocity constraint: no position residual)")
    else:
        lines.append(f"  f(q)     [mm]    {_vector(residual, 1e3, '{:+.3f}')}")
    lines += [
        f"  A        [m/rad] ({m} x {k})",
        _matrix(info["constraint_jacobian"], " " * 4),
        "indices:",
        f"  w_k      [m^3]   {info['w_k']:.4e}  (x10^3: {info['w_k'] * 1e3:.4f})",
        f"  w_r      [m^3]   {info['w_r']:.4e}",
        f"  grad w_k [m^3/rad] {_vector(info['grad_w_k'], fmt=e)}",
        f"  grad w_r [m^3/rad] {_vector(info['grad_w_r'], fmt=e)}",
        f"end-effector position Jacobian Jv_WE [m/rad] (3 x {len(info['q'])})",
        _matrix(info["ee_position_jacobian"], " " * 4),
    ]
    return "\n".join(lines)
