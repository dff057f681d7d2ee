"""Each controller's settings, as frozen dataclasses that validate themselves.

A scenario's ``controller:`` section (:class:`~drake_constrained.scenario_data.
ControllerSettings`) holds every controller's keys, flat, as scenario files and
``--set controller.X=...`` write them; :func:`settings_for` cuts from it the
section of one kind (:data:`SETTINGS`: kind -> its dataclass), which is what that
controller's ``from_settings`` reads. Every field is checked in one place,
:data:`CHECKS`, with the one-line errors of docs/errors.md (``controller.<field>``,
the value, what is allowed): by each dataclass on construction, and by
:func:`check_section` for the flat section (every key, whatever the kind, as the
scenario has always done). Lists of kinds and solvers come from their registries
(:mod:`drake_constrained.controller_kinds`, :mod:`drake_constrained.solvers`).
Units: K_p [1/s], velocity_bound [rad/s], acceleration_bound [rad/s^2], delta [m].
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

from drake_constrained.errors import ValidationError
from drake_constrained.laws.kinematic import NULL_SPACE_LAWS, PAPER_KP
from drake_constrained.solvers import HORIZON_SOLVERS, QP_SOLVERS, STEP_SOLVERS


class ConstraintLevel(str, enum.Enum):
    """How the QP holds a holonomic constraint: f(theta~) = 0 to second order, or
    the velocity law A x = -k_c f (:mod:`~drake_constrained.systems.controllers.qp`)."""

    POSITION = "position"
    VELOCITY = "velocity"


class Tracking(str, enum.Enum):
    """How the QP tracks p_d: the paper's tube (39') or the feedback equality."""

    TUBE = "tube"
    FEEDBACK = "feedback"


def _values(kind: type[enum.Enum]) -> tuple[str, ...]:
    return tuple(member.value for member in kind)


def _quoted(names) -> str:
    names = [f"'{name}'" for name in names]
    return " or ".join([", ".join(names[:-1]), names[-1]]) if len(names) > 1 else names[0]


#: field -> (the check, what is allowed): the one statement of every setting's range.
CHECKS: dict[str, tuple[Callable[[object], bool], str]] = {
    "alpha": (lambda v: 0.0 <= v <= 1.0, "a weight in [0, 1]"),
    "delta": (lambda v: v > 0, "a tube half-width > 0 [m]"),
    "velocity_bound": (lambda v: v > 0, "a speed bound > 0 [rad/s]"),
    "acceleration_bound": (
        lambda v: v is None or v > 0,
        "a bound > 0 [rad/s^2] or null (from the internal loop)",
    ),
    "K_p": (lambda v: all(g > 0 for g in v), "three gains > 0 [1/s]"),
    "K_k": (lambda v: v >= 0, "a gain >= 0"),
    "K_r": (lambda v: v >= 0, "a gain >= 0"),
    "null_space": (lambda v: v in NULL_SPACE_LAWS, f"one of {list(NULL_SPACE_LAWS)}"),
    "kink_branch": (lambda v: v in (-1, 0, 1), "-1, 0 or 1"),
    "objective_scale": (lambda v: v > 0, "a factor > 0"),
    "regularization": (lambda v: v >= 0, "a weight >= 0"),
    "horizon": (lambda v: v >= 1, "an integer >= 1 (steps)"),
    "solver": (lambda v: v in STEP_SOLVERS, f"one of {list(STEP_SOLVERS)}"),
    "qp_tracking": (lambda v: v in _values(Tracking), _quoted(_values(Tracking))),
    "qp_constraint": (lambda v: v in _values(ConstraintLevel), _quoted(_values(ConstraintLevel))),
    "qp_solver": (lambda v: v in QP_SOLVERS, f"one of {list(QP_SOLVERS)}"),
    "reconfigure": (lambda v: v in ("off", "auto"), "'off' or 'auto'"),
    "reconfigure_period": (lambda v: v > 0 and math.isfinite(v), "a period > 0 [s]"),
    "preview": (
        lambda v: v is None or (v > 0 and math.isfinite(v)),
        "a horizon > 0 [s] or null (the whole task)",
    ),
}

#: Checks a kind narrows: the MPC's solver is a horizon program's.
NARROWED: dict[tuple[str, str], tuple[Callable[[object], bool], str]] = {
    ("mpc", "solver"): (lambda v: v in HORIZON_SOLVERS, f"one of {list(HORIZON_SOLVERS)}"),
}


def check(field: str, value, kind: str | None = None) -> None:
    """ValidationError ``controller.<field>`` unless ``value`` is allowed (for
    ``kind``, where it narrows the check)."""
    ok, allowed = NARROWED.get((kind, field), CHECKS[field])
    if not ok(value):
        raise ValidationError(
            f"controller.{field}", list(value) if isinstance(value, tuple) else value, allowed
        )


def check_section(section) -> None:
    """Every field of the flat ``controller:`` section that :data:`CHECKS` knows."""
    for field in CHECKS:
        check(field, getattr(section, field))


class _Checked:
    """Checks every field on construction (:data:`CHECKS`, narrowed for ``KIND``)."""

    KIND = ""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if f.name in CHECKS:
                check(f.name, getattr(self, f.name), self.KIND)


@dataclass(frozen=True)
class _Reconfiguring(_Checked):
    """What the laws that reconfigure share (kinematic, SQP, QP): the rate limit
    and controller.reconfigure's settings."""

    acceleration_bound: float | None = None
    reconfigure: str = "off"
    reconfigure_period: float = 10.0
    preview: float | None = None


@dataclass(frozen=True)
class KinematicSettings(_Reconfiguring):
    """The kinematic controller's (eqs. 22-32 and the ``bounded`` law)."""

    KIND = "kinematic"
    K_p: tuple[float, float, float] = PAPER_KP
    K_k: float = 0.0
    K_r: float = 0.0
    null_space: str = "gradient"
    kink_branch: int = 1
    velocity_bound: float = 0.5


@dataclass(frozen=True)
class _Optimising(_Checked):
    """What the optimising laws (SQP, QP, MPC) share: eq. 38's weights, the tube,
    the speed bound, the fallback's gains."""

    alpha: float = 0.5
    delta: float = 0.001
    velocity_bound: float = 0.5
    K_p: tuple[float, float, float] = PAPER_KP
    kink_branch: int = 1
    objective_scale: float = 1000.0
    normalize_indices: bool = False


@dataclass(frozen=True)
class _PerStep(_Reconfiguring, _Optimising):
    """What the per-step optimisers (SQP, QP) add to the optimisers': the
    regulariser rho, and the reconfiguring laws' settings."""

    regularization: float = 1e-4


@dataclass(frozen=True)
class SqpSettings(_PerStep):
    """The per-step program's (eqs. 33-42) on SNOPT, IPOPT or our SQP."""

    KIND = "sqp"
    solver: str = "snopt"


@dataclass(frozen=True)
class QpSettings(_PerStep):
    """The linearised per-step problem's, one QP per step."""

    KIND = "qp"
    qp_solver: str = "daqp"
    qp_tracking: str = "tube"
    qp_constraint: str = "position"


@dataclass(frozen=True)
class DiffIkSettings(_Checked):
    """Drake's differential IK's, plain or with the constraint rows."""

    KIND = "diffik"
    K_p: tuple[float, float, float] = PAPER_KP
    velocity_bound: float = 0.5


@dataclass(frozen=True)
class MpcSettings(_Optimising):
    """The receding horizon's (the horizon program over H steps, each step)."""

    KIND = "mpc"
    horizon: int = 1
    solver: str = "snopt"


#: controller kind -> its settings (every kind of :data:`~drake_constrained.
#: controller_kinds.KINDS`).
SETTINGS: dict[str, type] = {
    "kinematic": KinematicSettings,
    "sqp": SqpSettings,
    "qp": QpSettings,
    "diffik": DiffIkSettings,
    "diffik-constrained": DiffIkSettings,
    "mpc": MpcSettings,
}


def settings_for(kind: str, section):
    """The settings of controller ``kind`` cut from a flat ``controller:`` section
    (anything with those attributes); a settings dataclass of its own is returned
    as it is. ValidationError ``controller.<field>`` for a value the kind does not
    allow."""
    cls = SETTINGS[kind]
    if isinstance(section, cls):
        return section
    return cls(**{f.name: getattr(section, f.name) for f in dataclasses.fields(cls)})


def constructor_arguments(settings, **renamed: str) -> dict:
    """A controller's settings as its constructor's keywords: each field under its
    own name or the keyword ``renamed`` gives it (``keyword="field"``), and
    ``acceleration_bound`` null as inf (none)."""
    keyword_of = {field: keyword for keyword, field in renamed.items()}
    arguments = {}
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if f.name == "acceleration_bound" and value is None:
            value = math.inf
        arguments[keyword_of.get(f.name, f.name)] = value
    return arguments
