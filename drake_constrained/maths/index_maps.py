"""The index maps of the paper's Figures 5 and 6, as grids (no I/O, no plotting).

Figure 5: w_k over (theta2, theta3); Figure 6: w_r over (theta5, theta6). Every
other joint stays at the reference configuration (the paper's theta(0)), and w_r
uses the plane constraint anchored there. Grids span the joint limits.

With k = 4 the constraint Jacobian A depends on theta1..theta4 only, so over
Figure 6's grid A, and with it N, is fixed: the map is exact for theta1..4 at
theta(0), and only approximately "a function of theta5 and theta6" in general
(``docs/formulation.md``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from drake_constrained.errors import ValidationError
from drake_constrained.maths.constraint import Constraint
from drake_constrained.maths.indices import w_k, w_r
from drake_constrained.maths.inspection import anchored_constraint
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import PAPER_THETA0

#: Points per axis of the default grids (about a second for both maps).
DEFAULT_RESOLUTION = 101


class IndexMap(NamedTuple):
    """One index sampled on a grid of two joints.

    Attributes:
        index: ``"w_k"`` or ``"w_r"``.
        x_joint, y_joint: the two joints, 1-based (2 and 3 for ``w_k``).
        x, y: the joint angles of the grid [rad], shapes (nx,), (ny,).
        values: the index [m^3], shape (nx, ny): ``values[i, j]`` is at
            (x[i], y[j]).
        q_ref: the configuration the other joints are held at [rad], (n,).
    """

    index: str
    x_joint: int
    y_joint: int
    x: np.ndarray
    y: np.ndarray
    values: np.ndarray
    q_ref: np.ndarray

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Named arrays (``theta2``, ``theta3``, ``w_k``, ``q_ref`` ...) for saving."""
        return {
            f"theta{self.x_joint}": self.x,
            f"theta{self.y_joint}": self.y,
            self.index: self.values,
            "q_ref": self.q_ref,
        }


def joint_grid(kin: Kinematics, joint: int, resolution: int) -> np.ndarray:
    """``resolution`` evenly spaced angles over joint ``joint``'s limits [rad]."""
    if resolution < 2:
        raise ValidationError("resolution", resolution, "at least 2 points per axis")
    arm = kin.arm
    return np.linspace(arm.q_lower[joint - 1], arm.q_upper[joint - 1], resolution)


def index_map(
    kin: Kinematics,
    index: str,
    x_joint: int,
    y_joint: int,
    resolution: int = DEFAULT_RESOLUTION,
    *,
    constraint: Constraint | None = None,
    q_ref=PAPER_THETA0,
) -> IndexMap:
    """``index`` (``w_k`` or ``w_r``) on a grid of joints ``x_joint`` x ``y_joint``.

    ``constraint`` is needed for ``w_r``. The other joints stay at ``q_ref``.
    """
    if index not in ("w_k", "w_r"):
        raise ValidationError("index", index, "'w_k' or 'w_r'")
    if index == "w_r" and constraint is None:
        raise ValidationError("constraint", None, "a Constraint for w_r")
    q_ref = np.array(q_ref, dtype=float)
    x = joint_grid(kin, x_joint, resolution)
    y = joint_grid(kin, y_joint, resolution)
    values = np.empty((x.size, y.size))
    q = q_ref.copy()
    for i, xi in enumerate(x):
        q[x_joint - 1] = xi
        for j, yj in enumerate(y):
            q[y_joint - 1] = yj
            cfg = kin.at(q)
            values[i, j] = w_k(cfg) if index == "w_k" else w_r(cfg, constraint)
    return IndexMap(index, x_joint, y_joint, x, y, values, q_ref)


def paper_maps(
    kin: Kinematics, resolution: int = DEFAULT_RESOLUTION, q_ref=PAPER_THETA0
) -> tuple[IndexMap, IndexMap]:
    """Figure 5's w_k(theta2, theta3) and Figure 6's w_r(theta5, theta6).

    w_r uses the plane constraint anchored at ``q_ref``.
    """
    constraint = anchored_constraint(kin, "plane", q_ref)
    fig5 = index_map(kin, "w_k", 2, 3, resolution, q_ref=q_ref)
    fig6 = index_map(kin, "w_r", 5, 6, resolution, constraint=constraint, q_ref=q_ref)
    return fig5, fig6
