"""Everything the package knows about the arm at one configuration, as plain data.

:func:`describe` gathers the kinematics, the constraint and both indices at a
:class:`~drake_constrained.maths.kinematics.Configuration` into one JSON-ready dict
(SI units, base frame W, lists for arrays). ``drake-constrained inspect`` prints
it; anything else that wants a snapshot (reports, logs) can use it too.
"""

from __future__ import annotations

import numpy as np

from drake_constrained.maths.constraint import Constraint, ConstraintKind, ConstraintSpec
from drake_constrained.maths.indices import Indices, evaluate_indices
from drake_constrained.maths.kinematics import Configuration, Kinematics
from drake_constrained.maths.robot import PAPER_THETA0

#: The keys of :func:`describe`'s dict, in the order they are printed.
DESCRIPTION_KEYS = (
    "q",
    "p_e",
    "p_c",
    "w_k",
    "w_r",
    "grad_w_k",
    "grad_w_r",
    "constraint_jacobian",
    "ee_position_jacobian",
    "constraint_kind",
    "f",
)


def anchored_constraint(
    kin: Kinematics,
    kind: ConstraintKind | str = ConstraintKind.PLANE,
    q_anchor=PAPER_THETA0,
) -> Constraint:
    """The constraint of ``kind`` (default H) anchored at ``q_anchor`` [rad].

    For the holonomic kinds the anchor fixes the world plane, line or point
    (p_WC(q_anchor) and F_c's axes there); the paper's anchor is theta(0).
    """
    spec = ConstraintSpec(kind=ConstraintKind(kind))
    return Constraint(spec, kin.at(np.asarray(q_anchor, dtype=float)))


def describe(cfg: Configuration, constraint: Constraint, indices: Indices | None = None) -> dict:
    """A JSON-ready snapshot of the arm at ``cfg`` (SI units, base frame W).

    Keys (:data:`DESCRIPTION_KEYS`):
        q: joint angles [rad], length n.
        p_e: end-effector point p_WE [m].
        p_c: constraint point p_WC [m].
        w_k, w_r: the manipulability indices [m^3].
        grad_w_k, grad_w_r: their gradients d w / d theta [m^3/rad], length n.
        constraint_jacobian: A (m x k) [m/rad for H's linear rows].
        ee_position_jacobian: Jv_WE (3 x n) [m/rad].
        constraint_kind: ``plane``, ``point``, ``body`` or ``rcm``.
        f: the holonomic residual f(q) [m] (length m; ``None`` for ``body``,
            which constrains velocities only).

    ``indices`` defaults to :func:`~drake_constrained.maths.indices.evaluate_indices`
    at ``cfg`` (kink branch +1).
    """
    if indices is None:
        indices = evaluate_indices(cfg, constraint)
    return {
        "q": _floats(cfg.q),
        "p_e": _floats(cfg.p_WE),
        "p_c": _floats(cfg.p_WC),
        "w_k": float(indices.w_k),
        "w_r": float(indices.w_r),
        "grad_w_k": _floats(indices.grad_w_k),
        "grad_w_r": _floats(indices.grad_w_r),
        "constraint_jacobian": _floats(constraint.jacobian(cfg)),
        "ee_position_jacobian": _floats(cfg.Jv_WE),
        "constraint_kind": constraint.kind.value,
        "f": _floats(constraint.residual(cfg)) if constraint.holonomic else None,
    }


def _floats(array) -> list:
    """A nested list of Python floats (``tolist`` already gives floats for float64)."""
    return np.asarray(array, dtype=float).tolist()


def limit_margins(q, lower, upper) -> np.ndarray:
    """Distance of each joint to its nearer limit [rad]: min(q - lower, upper - q)
    (negative outside the limits). All arguments (n,) [rad]."""
    q = np.asarray(q, dtype=float)
    return np.minimum(q - np.asarray(lower, dtype=float), np.asarray(upper, dtype=float) - q)


def limit_proximity(q, lower, upper) -> np.ndarray:
    """How near each joint is to a limit, in [0, 1]: 0 at the middle of its range,
    1 at (or past) a limit; 1 - margin / half-range. A joint with infinite limits
    is 0."""
    half = 0.5 * (np.asarray(upper, dtype=float) - np.asarray(lower, dtype=float))
    with np.errstate(invalid="ignore", divide="ignore"):
        near = 1.0 - limit_margins(q, lower, upper) / half
    return np.where(np.isfinite(near), np.clip(near, 0.0, 1.0), 0.0)


def ellipsoid_axes(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The manipulability ellipsoid {J u : |u| <= 1} of a 3 x r Jacobian.

    Returns (R, radii): R (3, 3) a rotation whose columns are the ellipsoid's axes
    (J's left singular vectors, in J's row frame), radii (3,) the singular values
    (zero past J's rank; units of J, e.g. m/s per unit of u). A squashed ellipsoid
    (a radius near zero) is a singularity coming.
    """
    J = np.asarray(J, dtype=float).reshape(3, -1)
    U, sigma, _ = np.linalg.svd(J)  # U (3, 3): full, also when r < 3
    radii = np.zeros(3)
    radii[: sigma.size] = sigma[:3]
    if np.linalg.det(U) < 0:
        U[:, 2] = -U[:, 2]  # the same axes as a proper rotation
    return U, radii
