"""Scenarios as data: every setting of a simulation, loaded from YAML and checked.

A scenario file (``sims/*.yaml``) is a mapping whose keys are the fields of
:class:`Scenario`; nested sections map to the nested dataclasses. Missing keys
take the defaults below (the paper's values and ``docs/formulation.md``'s). Every
setting can be overridden by a dotted path, e.g. ``controller.alpha=0.3``.

Errors are :class:`~drake_constrained.errors.ValidationError` naming the dotted
field, the bad value and what is allowed; nothing is simulated before the whole
scenario has been checked. Two layers: :func:`from_dict` / :func:`validate` check
the data alone (types, unknown keys, ranges, H's shape and rank);
:func:`check_scenario` loads the model and checks what needs it (file, frame and
joint names, q0 against the joint limits, the constraint at q0).
:func:`load_scenario` runs both.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from drake_constrained.controller_kinds import KINDS, importing_allowed, is_plugin, plugin_class
from drake_constrained.errors import ValidationError
from drake_constrained.laws.settings import SETTINGS, check_section, settings_for
from drake_constrained.maths.constraint import Constraint, ConstraintKind, ConstraintSpec, check_H
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import (
    BAXTER_RIGHT_ARM,
    PAPER_THETA0,
    Arm,
    ArmSpec,
    data_dir,
    load_arm,
)

SIMS_DIR = data_dir("sims")

#: A number as YAML 1.2 writes it (core schema) where YAML 1.1, which PyYAML
#: follows, reads a string: ``1e-5``, ``1E5``, ``-.5``, ``1.0e5``, ``+2.``. Integers
#: without an exponent are left to the integer resolver (``5`` stays an int).
_YAML12_FLOAT = re.compile(
    r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+\.[0-9]*)(?:[eE][-+]?[0-9]+)?
                              |[-+]?[0-9]+[eE][-+]?[0-9]+
                              |[-+]?\.(?:inf|Inf|INF)
                              |\.(?:nan|NaN|NAN))$""",
    re.X,
)


class NumberLoader(yaml.SafeLoader):
    """PyYAML's safe loader reading numbers as YAML 1.2 does (:data:`_YAML12_FLOAT`):
    every number a scenario file or ``--set`` holds is a number, however written."""


# Added after the YAML 1.1 resolvers: a scalar they read as an int, a float, a bool
# or null keeps that meaning; only what they would leave a string is read again.
NumberLoader.add_implicit_resolver("tag:yaml.org,2002:float", _YAML12_FLOAT, list("-+0123456789."))


def load_yaml(text: str):
    """``text`` parsed as YAML with :class:`NumberLoader` (``yaml.YAMLError`` on
    bad syntax)."""
    return yaml.load(text, Loader=NumberLoader)  # noqa: S506 (a SafeLoader subclass)


def read_number(text: str) -> float:
    """A number written as in a scenario file (``0.3``, ``5``, ``1e-5``, ``.5``);
    ``ValueError`` for anything else (a word, an empty string, ``.nan`` included:
    it is finite numbers that commands take)."""
    stripped = text.strip()
    try:
        value = load_yaml(stripped) if stripped else None
    except yaml.YAMLError:
        value = None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"not a number: {text!r}")
    return float(value)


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
    """

    kind: str = "ideal"
    time_step: float = 0.001
    servo_gain: float = 100.0
    effort_limit_scale: float = 1.0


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


def check_scenario(scenario: Scenario) -> Arm:
    """Every check that needs the robot model, after the data checks; returns the arm.

    Loads the arm (model file, frame and joint names, limits), checks q0 against
    the joint limits, builds the constraint at q0 (H against link k) and checks
    that the arm can move against it there (A(q0) of full row rank m, otherwise
    its null space is not the constraint's). A :class:`Scenario` built in Python
    rather than loaded gets the data checks here too. Raises
    :class:`~drake_constrained.errors.ValidationError`; nothing is simulated.
    """
    scenario = from_dict(to_dict(scenario))  # types and ranges, as for a file
    arm = load_arm(scenario.robot)
    q0 = arm.check_configuration(scenario.q0, "q0")
    cfg0 = Kinematics(arm).at(q0)
    constraint = Constraint(scenario.constraint, cfg0)
    A = constraint.jacobian(cfg0)
    rank = int(np.linalg.matrix_rank(A, tol=1e-9 * max(1.0, float(np.abs(A).max()))))
    if rank < constraint.m:
        raise ValidationError(
            "constraint.H",
            constraint.H.tolist(),
            f"a constraint the arm can move against at q0 (A(q0) "
            f"has rank {rank} < m = {constraint.m})",
        )
    return arm


def load_scenario(
    path: str | Path,
    overrides: dict[str, object] | None = None,
    *,
    check_model: bool = True,
    allow_import: bool = False,
) -> Scenario:
    """Read a scenario file (a bare name is looked up in ``sims/``) and apply overrides.

    With ``check_model`` (the default) the result also passes :func:`check_scenario`
    (model file, names, q0 limits, H at q0); without it only the data checks run.
    A ``controller.kind`` of the form ``package.module:Class`` imports its module
    only with ``allow_import`` (the CLI's ``--allow-import``), unless it is imported
    already or installed as an entry point (:mod:`.systems.controllers`).
    """
    # Without allow_import, the caller's permission holds (the CLI's flag).
    with importing_allowed() if allow_import else contextlib.nullcontext():
        return _load_scenario(path, overrides, check_model)


def _load_scenario(path, overrides, check_model: bool) -> Scenario:
    path = Path(path)
    if not path.is_file() and not path.is_absolute():
        candidate = SIMS_DIR / path
        if not candidate.suffix:
            candidate = candidate.with_suffix(".yaml")
        if candidate.is_file():
            path = candidate
    if not path.is_file():
        raise ValidationError("scenario", str(path), "an existing scenario file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ValidationError(
            "scenario", str(path), f"a readable UTF-8 text file ({type(error).__name__})"
        ) from error
    try:
        data = load_yaml(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ValidationError("scenario", str(path), f"valid YAML (parse error{where})") from error
    if data is None:
        raise ValidationError(
            "scenario",
            str(path),
            "a YAML mapping of settings (the file is empty; write {} for all defaults)",
        )
    if not isinstance(data, dict):
        raise ValidationError(
            "scenario",
            str(path),
            f"a YAML mapping of settings (it holds a value of type {type(data).__name__})",
        )
    data.setdefault("name", path.stem)
    scenario = from_dict(data)
    if overrides:
        scenario = scenario.with_overrides(overrides)
    if check_model:
        check_scenario(scenario)
    return scenario


def parse_override(text: str) -> tuple[str, object]:
    """``"controller.alpha=0.3"`` -> ("controller.alpha", 0.3), the value read as YAML
    (numbers as YAML 1.2 reads them: ``controller.delta=1e-5`` is a number)."""
    if "=" not in text:
        raise ValidationError("--set", text, "KEY=VALUE, e.g. controller.alpha=0.3")
    key, raw = text.split("=", 1)
    try:
        value = load_yaml(raw)
    except yaml.YAMLError:
        value = raw
    return key.strip(), value
