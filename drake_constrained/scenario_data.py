"""Scenarios as data: the dataclasses of every setting, their conversion, their ranges.

A scenario file's mapping has the fields of :class:`Scenario` as keys; nested
sections map to the nested dataclasses. Missing keys take the defaults below (the
paper's values and ``docs/formulation.md``'s). :func:`from_dict` converts and
type-checks plain data (unknown keys, types, required keys) and runs
:func:`validate`, the range checks that need no robot model; :func:`to_dict` is
its inverse. Loading a file and the checks that need the model:
:mod:`~drake_constrained.scenario`.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from dataclasses import dataclass, field

import numpy as np

from drake_constrained.controller_kinds import KINDS, is_plugin, plugin_class
from drake_constrained.errors import ValidationError
from drake_constrained.laws.servo_torque import GRAVITY_MARGIN
from drake_constrained.laws.settings import SETTINGS, check_section, settings_for
from drake_constrained.maths.constraint import ConstraintKind, ConstraintSpec, check_H
from drake_constrained.maths.robot import BAXTER_RIGHT_ARM, PAPER_THETA0, ArmSpec

#: Our controller kinds (the registry below the scenario and the systems).
CONTROLLER_KINDS = KINDS
INTERNAL_LOOP_KINDS = ("ideal", "dynamic", "dynamic-python")


@dataclass(frozen=True)
class TrajectorySettings:
    """The desired path around p0 = p_e(q0) (see :mod:`.trajectory`).

    Attributes:
        shape: ``smooth`` (case I, eq. 47) or ``triangle`` (case II).
        amplitude: (a_x, a_y, a_z) [m].
        period: 2 pi / omega [s].
    """

    shape: str = "smooth"
    amplitude: tuple[float, float, float] = (0.015, 0.066, 0.030)
    period: float = 40.0


@dataclass(frozen=True)
class ControllerSettings:
    """Settings of every controller, the flat ``controller:`` section; each reads the
    ones it uses, as its own frozen dataclass cut from it
    (:func:`~drake_constrained.laws.settings.settings_for`), and every range is
    stated once (:data:`~drake_constrained.laws.settings.CHECKS`).

    Attributes:
        kind: one of :data:`CONTROLLER_KINDS`, or a user's controller as an
            importable ``package.module:Class`` (:mod:`.systems.controllers`).
        K_p: Cartesian gains [1/s] (kinematic, qp, diffik).
        K_k, K_r: null-space gradient gains (kinematic).
        null_space: the kinematic controller's null-space law: ``gradient`` (the
            paper's, K_r grad w_r per step) or ``bounded`` (the same ascent cut so the
            step neither exceeds velocity_bound nor passes the index's maximum, with a
            position-level correction; docs/kinematic_stability.md).
        acceleration_bound: per-joint bound on how fast the ``bounded`` law's
            null-space motion may change [rad/s^2] (its change per step over T);
            ``None`` (default): none with the ideal loop, and with the dynamic loop
            the acceleration the effort limits leave after gravity (and the
            Coriolis terms at velocity_bound, ``dynamic``) at theta(0), through the
            servo
            (:func:`~.systems.internal_loop.servo_acceleration_bound`; none if
            gravity alone takes a whole limit); a large value (1e9) sets none.
            For sqp and qp it bounds the whole command's change per step
            (and cuts the box to brake before the joint limits), set or derived
            the same way (docs/optimisers_behind_servo.md).
        servo_feedforward: the ``bounded`` law feeds forward the dynamic loop's
            servo velocity error (its lag, and with ``dynamic-python`` the
            Coriolis terms it leaves) in the
            constraint and task directions (no effect with the ideal loop).
            For sqp and qp (dynamic loop): each step solved where the servo's
            lag takes the arm, with a look-ahead tube
            (docs/optimisers_behind_servo.md).
        alpha: weight of w_k against w_r in [0, 1] (sqp, qp).
        delta: half-width of the tracking tube per axis [m] (sqp, qp).
        velocity_bound: |theta_dot_i| bound [rad/s] (sqp, qp, diffik, kinematic
            with ``null_space: bounded``).
        solver: ``snopt``, ``ipopt`` or ``sqp-daqp`` (sqp; the last our own SQP).
        qp_solver: ``daqp`` (default: one direct dense call), ``osqp`` or ``clarabel``
            (qp; through MathematicalProgram, the references).
        qp_tracking: ``tube`` (the linearised eq. 39, default) or ``feedback``
            (Jv_WE theta_dot = u_p exactly) (qp).
        qp_constraint: ``position`` (f(theta~) = 0 to second order, default) or
            ``velocity`` (A theta_dot = -k_c f, k_c = ``constraint.gain``) (qp).
        kink_branch: subgradient at a zero of an index, +1, -1 or 0 (see
            :mod:`.indices`).
        objective_scale: constant factor on the objective (sqp, qp); a common
            factor changes no optimum but lets solvers see ~1e-4 m^3 differences.
        normalize_indices: divide each index by its own scale first (a different
            problem from the paper's, labelled so in reports).
        regularization: weight of the joint-velocity regulariser
            (regularization * |theta_dot|^2, in the scaled objective's units),
            which makes the degenerate per-step problems' solutions unique.
        horizon: steps H of the receding horizon (mpc; H = 1 is the SQP's problem).
        reconfigure: ``off`` (default) or ``auto``: search the configuration
            families of the previewed path at initialisation and head for one
            when it pays (sqp, qp; docs/reconfigure.md).
        reconfigure_period: how often [s] the decision is revisited while staying.
        preview: how far ahead [s] the search looks (``None``: the whole task).
    """

    kind: str = "kinematic"
    K_p: tuple[float, float, float] = (2.5, 3.0, 3.75)
    K_k: float = 0.0
    K_r: float = 0.0
    null_space: str = "gradient"
    alpha: float = 0.5
    delta: float = 0.001
    velocity_bound: float = 0.5
    acceleration_bound: float | None = None
    servo_feedforward: bool = True
    solver: str = "snopt"
    qp_solver: str = "daqp"
    qp_tracking: str = "tube"
    qp_constraint: str = "position"
    kink_branch: int = 1
    objective_scale: float = 1000.0
    normalize_indices: bool = False
    regularization: float = 1e-4
    horizon: int = 1
    reconfigure: str = "off"
    reconfigure_period: float = 10.0
    preview: float | None = None


@dataclass(frozen=True)
class InternalLoopSettings:
    """How theta follows theta_dot_d.

    Attributes:
        kind: ``ideal`` (theta_dot = theta_dot_d exactly, the paper's Figure 2),
            ``dynamic`` (the MultibodyPlant with inertias and gravity, driven by a
            velocity servo of Drake's systems: inverse dynamics, an effort-limit
            ``Saturation``) or ``dynamic-python`` (the same plant behind the servo
            before, a Python ``LeafSystem`` without Coriolis compensation;
            :mod:`~.systems.internal_loop`).
        time_step: the dynamic plant's and servo's step [s].
        servo_gain: K_v [1/s] of tau = M(q) K_v (theta_dot_d - v) + C(q, v) v -
            tau_g(q) (``dynamic``; ``dynamic-python`` without C(q, v) v).
        effort_limit_scale: the servo clips tau at this multiple of the model's
            effort limits (1: the real arm's; a large value, e.g. 1000, lifts them).
        gravity_margin: behind Drake's servo, the fraction of each (scaled) effort
            limit that gravity alone leaves free in the per-step optimisers' gravity
            rows, their family search's slices and ``optimal --torque``'s knots
            (:mod:`~.laws.servo_torque`; the request's own margin stays 0.005).
    """

    kind: str = "ideal"
    time_step: float = 0.001
    servo_gain: float = 100.0
    effort_limit_scale: float = 1.0
    gravity_margin: float = GRAVITY_MARGIN


@dataclass(frozen=True)
class StopSettings:
    """When a run stops before its duration: the Simulator's monitor
    (:mod:`~drake_constrained.systems.divergence`), checked at every control period.

    Attributes:
        tracking_error: |p_d - p_e| [m] above which the run has diverged and stops
            (the default, 0.1 m, is the "diverged" verdict of the K_r sweeps);
            ``None``: never.
        constraint_residual: max |f_i| [m] (holonomic kinds) above which it stops;
            ``None``: never.
        non_finite: stop when theta, p_e, the indices or f are NaN or infinite.
    """

    tracking_error: float | None = 0.1
    constraint_residual: float | None = 0.1
    non_finite: bool = True


@dataclass(frozen=True)
class Scenario:
    """Everything one simulation needs.

    Attributes:
        name: label used in file names and reports.
        robot: the arm (:class:`~drake_constrained.maths.robot.ArmSpec`).
        q0: theta(0) [rad].
        period: control period T [s].
        duration: t_f [s].
        trajectory, constraint, controller, internal_loop, stop: the sections above.
    """

    name: str = "scenario"
    robot: ArmSpec = BAXTER_RIGHT_ARM
    q0: tuple[float, ...] = PAPER_THETA0
    period: float = 0.01
    duration: float = 40.0
    trajectory: TrajectorySettings = field(default_factory=TrajectorySettings)
    constraint: ConstraintSpec = field(default_factory=ConstraintSpec)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    internal_loop: InternalLoopSettings = field(default_factory=InternalLoopSettings)
    stop: StopSettings = field(default_factory=StopSettings)

    @property
    def steps(self) -> int:
        """Number of control steps, round(t_f / T)."""
        return int(round(self.duration / self.period))

    def with_overrides(self, overrides: dict[str, object]) -> Scenario:
        """A copy with dotted-path settings replaced (values as YAML would give them)."""
        data = to_dict(self)
        for path, value in overrides.items():
            node = data
            keys = path.split(".")
            for key in keys[:-1]:
                if not isinstance(node.get(key), dict):
                    raise ValidationError(
                        path, value, f"a known setting ({key!r} is not a section)"
                    )
                node = node[key]
            if keys[-1] not in node:
                section = ".".join(keys[:-1]) or "the scenario"
                raise ValidationError(
                    path, value, f"a known setting of {section} ({', '.join(node)})"
                )
            node[keys[-1]] = value
        return from_dict(data)


def to_dict(obj) -> dict:
    """The scenario as plain YAML/JSON data (tuples as lists, enums as strings)."""

    def plain(value):
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, enum.Enum):
            return value.value
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        return value

    return plain(obj)


def _convert(value, tp, path: str):
    """``value`` as type ``tp``, or ValidationError naming ``path``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return None
        (inner,) = [t for t in options if t is not type(None)]
        return _convert(value, inner, path)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ValidationError(path or "scenario", value, "a mapping of settings")
        return _build(tp, value, path)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        allowed = [m.value for m in tp]
        if value not in allowed:
            raise ValidationError(path, value, f"one of {allowed}")
        return tp(value)
    if origin is dict:
        return _convert_mapping(value, tp, path)
    if origin is tuple:
        return _convert_tuple(value, tp, path)
    if tp in _SCALARS:
        return _SCALARS[tp](value, path)
    raise TypeError(f"unsupported setting type {tp!r} at {path}")


def _convert_mapping(value, tp, path: str) -> dict:
    key_type, value_type = typing.get_args(tp)
    if not isinstance(value, dict):
        raise ValidationError(path, value, "a mapping of names to values")
    return {
        _convert(k, key_type, path): _convert(v, value_type, f"{path}.{k}")
        for k, v in value.items()
    }


def _convert_tuple(value, tp, path: str) -> tuple:
    args = typing.get_args(tp)
    if not isinstance(value, (list, tuple)):
        raise ValidationError(path, value, "a list")
    if len(args) == 2 and args[1] is Ellipsis:
        if typing.get_origin(args[0]) is tuple and any(
            not isinstance(v, (list, tuple)) for v in value
        ):
            # e.g. H: [1, 0, 0, 0, 0, 0] where a list of rows is meant.
            raise ValidationError(path, value, "a list of rows (lists), e.g. [[1, 0, 0, 0, 0, 0]]")
        return tuple(_convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ValidationError(path, value, f"a list of {len(args)} values")
    return tuple(
        _convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
    )


def _to_bool(value, path: str) -> bool:
    if not isinstance(value, bool):
        raise ValidationError(path, value, "true or false")
    return value


def _to_int(value, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValidationError(path, value, "an integer")
    return value


def _to_float(value, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValidationError(path, value, "a number")
    if not math.isfinite(value):
        raise ValidationError(path, value, "a finite number")
    return float(value)


def _to_str(value, path: str) -> str:
    if not isinstance(value, str):
        raise ValidationError(path, value, "a string")
    return value


#: A scalar setting's type -> its check and conversion.
_SCALARS = {bool: _to_bool, int: _to_int, float: _to_float, str: _to_str}


def _build(cls, data: dict, path: str):
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            where = f"{path}.{key}" if path else str(key)
            raise ValidationError(
                where,
                data[key],
                f"a known setting of {path or 'the scenario'} ({', '.join(names)})",
            )
    for f in dataclasses.fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if required and f.name not in data:
            where = f"{path}.{f.name}" if path else f.name
            raise ValidationError(
                where, _MISSING, f"a required setting of {path or 'the scenario'} (no default)"
            )
    kwargs = {
        key: _convert(value, hints[key], f"{path}.{key}" if path else key)
        for key, value in data.items()
    }
    return cls(**kwargs)


class _Missing:
    def __repr__(self) -> str:
        return "nothing"


_MISSING = _Missing()


def from_dict(data: dict) -> Scenario:
    """Build and check a :class:`Scenario` from plain data."""
    scenario = _convert(data, Scenario, "")
    if "q0" not in data and scenario.robot != BAXTER_RIGHT_ARM:
        # The default q0 is the paper's theta(0), a Baxter pose: never another arm's.
        raise ValidationError(
            "q0",
            None,
            f"theta(0) of robot {scenario.robot.name!r}, "
            f"{scenario.robot.n} joint angles [rad] (the default is "
            "the paper's Baxter pose)",
        )
    validate(scenario)
    return scenario


def _require(condition: bool, path: str, value, allowed: str):
    if not condition:
        raise ValidationError(path, value, allowed)


def validate(s: Scenario) -> None:
    """Range checks that do not need the robot model (those happen when it loads)."""
    _require(s.period > 0, "period", s.period, "a control period T > 0 [s]")
    _require(s.duration > 0, "duration", s.duration, "a duration > 0 [s]")
    _require(
        s.duration >= s.period,
        "duration",
        s.duration,
        f"at least one control period ({s.period} s)",
    )
    _require(
        len(s.q0) == s.robot.n,
        "q0",
        list(s.q0),
        f"{s.robot.n} joint angles [rad], one per robot.joint_names entry",
    )
    _require(
        s.trajectory.shape in ("smooth", "triangle"),
        "trajectory.shape",
        s.trajectory.shape,
        "'smooth' (case I) or 'triangle' (case II)",
    )
    _require(s.trajectory.period > 0, "trajectory.period", s.trajectory.period, "a period > 0 [s]")
    c = s.controller
    if c.kind not in CONTROLLER_KINDS:
        # A user's controller: allowed to be imported, importable, a LeafSystem.
        _require(
            is_plugin(c.kind),
            "controller.kind",
            c.kind,
            f"one of {list(CONTROLLER_KINDS)}, an importable 'package.module:Class' "
            "or an installed controller's name",
        )
        plugin_class(c.kind)
    # Every key of the section (laws/settings.py: one statement of each range),
    # then the kind's own settings, which may narrow one (the MPC's solver).
    check_section(c)
    if c.kind in SETTINGS:
        settings_for(c.kind, c)
    _require(
        s.constraint.gain >= 0,
        "constraint.gain",
        s.constraint.gain,
        "a drift-correction gain k_c >= 0 [1/s]",
    )
    _require(
        isinstance(s.constraint.kind, ConstraintKind),
        "constraint.kind",
        s.constraint.kind,
        f"one of {[k.value for k in ConstraintKind]}",
    )
    _validate_H(s)
    loop = s.internal_loop
    _require(
        loop.kind in INTERNAL_LOOP_KINDS,
        "internal_loop.kind",
        loop.kind,
        f"one of {list(INTERNAL_LOOP_KINDS)}",
    )
    _require(loop.time_step > 0, "internal_loop.time_step", loop.time_step, "a plant step > 0 [s]")
    _require(loop.servo_gain > 0, "internal_loop.servo_gain", loop.servo_gain, "a gain > 0 [1/s]")
    _require(
        loop.effort_limit_scale > 0,
        "internal_loop.effort_limit_scale",
        loop.effort_limit_scale,
        "a factor > 0 on the model's effort limits",
    )
    _require(
        0.0 <= loop.gravity_margin < 1.0,
        "internal_loop.gravity_margin",
        loop.gravity_margin,
        "a fraction in [0, 1) of each effort limit",
    )
    for name in ("tracking_error", "constraint_residual"):
        value = getattr(s.stop, name)
        _require(
            value is None or value > 0,
            f"stop.{name}",
            value,
            "a threshold > 0 [m] or null (never stop on it)",
        )
    if loop.kind != "ideal":
        ratio = s.period / loop.time_step
        _require(
            abs(ratio - round(ratio)) < 1e-9 and ratio >= 1,
            "internal_loop.time_step",
            loop.time_step,
            f"a divisor of the control period T = {s.period} s",
        )


def _validate_H(s: Scenario) -> None:
    """H's shape, rank and kind-specific form (k from the robot spec, no model needed)."""
    H = s.constraint.H
    if H is None:
        return
    if len(H) == 0:
        raise ValidationError(
            "constraint.H", [], "an m x 6 matrix, m >= 1 (or omit it for the kind's default)"
        )
    for i, row in enumerate(H):
        _require(
            len(row) == 6, f"constraint.H[{i}]", list(row), "a row of 6 numbers, [v; omega] in F_c"
        )
    k = s.robot.constraint_joint
    if 1 <= k <= s.robot.n:  # otherwise load_arm names robot.constraint_joint
        check_H(ConstraintKind(s.constraint.kind), np.array(H, dtype=float), k)
