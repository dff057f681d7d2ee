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


def describe(
    cfg: Configuration, constraint: Constraint, indices: Indices | None = None
) -> dict:
    """A JSON-ready snapshot of the arm at ``cfg`` (SI units, base frame W).

    Keys (:data:`DESCRIPTION_KEYS`):
        q: joint angles [rad], length n.
        p_e: end-effector point p_WE [m].
        p_c: constraint point p_WC [m].
        w_k, w_r: the manipulability indices [m^3].
        grad_w_k, grad_w_r: their gradients d w / d theta [m^3/rad], length n.
        constraint_jacobian: A (m x k) [m/rad for H's linear rows].
        ee_position_jacobian: Jv_WE (3 x n) [m/rad].
        constraint_kind: ``plane``, ``point`` or ``body``.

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
    }


def _floats(array) -> list:
    """A nested list of Python floats (``tolist`` already gives floats for float64)."""
    return np.asarray(array, dtype=float).tolist()
