"""One run's results as a typed record: the figures of ``summary.json``.

:class:`RunSummary` holds one field per key of ``summary.json`` (the README lists
each key with its unit), the optional parts as small nested records or ``None``:
the body kind's residuals (:class:`BodyResiduals`), the dynamic loop's torque
saturation (:class:`TorqueSaturation`), the divergence monitor's stop
(:class:`Stop`), the acceleration bound the law ran with
(:class:`AccelerationBound`). The keys a study adds to a run (the horizon optimum's,
its bound's, its search's) are kept, in their order, in ``study``.

:meth:`RunSummary.to_json` gives today's keys in today's order, so ``summary.json``
is byte for byte what the plain dict gave; :meth:`RunSummary.from_json` reads one
back (a sweep's records on disk), tolerant of the optional keys missing (older
records), refusing a missing required key or a value of the wrong type with a
:class:`~drake_constrained.errors.ValidationError` naming the key.

Plain data: no Drake, no I/O.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from drake_constrained.errors import ValidationError


@dataclass(frozen=True)
class FailedStep:
    """A step the solver failed at (the fallback ran): index, time [s], solver code."""

    step: int
    t: float
    solver_code: int


@dataclass(frozen=True)
class BodyResiduals:
    """The ``body`` kind's velocity residuals [m/s]: at theta_n and at the predicted
    configuration theta_n + T theta_dot_d (eq. 40), and which one the law holds
    (``"theta_n"`` or ``"predicted"``)."""

    constraint_enforced_at: str
    at_theta_n_max: float
    at_predicted_max: float


@dataclass(frozen=True)
class TorqueSaturation:
    """The dynamic loop's servo counters: the fraction of plant steps with some
    torque at its effort limit, each joint's largest |torque| / limit, the first
    time [s] a torque saturated (``None``: never)."""

    fraction: float
    max_over_limit: tuple[float, ...]
    first_s: float | None


@dataclass(frozen=True)
class Stop:
    """What the divergence monitor says: the time [s] and reason it stopped the
    run, both ``None`` if it did not (the run was monitored and went to its end)."""

    at_s: float | None
    reason: str | None

    @property
    def stopped(self) -> bool:
        return self.at_s is not None


@dataclass(frozen=True)
class AccelerationBound:
    """The joint acceleration bound the law ran with [rad/s^2] (``used``; ``None``:
    unbounded): the scenario's, or the one derived from the servo's effort limits."""

    used: float | None


#: Keys of ``summary.json`` before the body kind's residuals, by field.
_HEAD = (
    "scenario",
    "controller",
    "W_k",
    "W_r",
    "tracking_error_max_m",
    "tracking_error_rms_m",
    "tracking_error_max_after_1s_m",
    "tracking_error_max_axis_m",
    "constraint_violation_max",
    "constraint_violation_kind",
)

#: Keys after the body kind's residuals up to the torque saturation.
_MIDDLE = (
    "steps",
    "solver_failures",
    "retried_steps",
    "inaccurate_steps",
    "failed_steps",
    "degraded",
    "joint_limit_violations",
    "solve_time_ms_median",
    "solve_time_ms_p95",
    "solve_time_ms_p99",
    "deadline_miss_fraction",
    "wall_time_s",
    "kink_branch",
    "theta_change_first_second",
    "w_k_mean",
    "w_r_mean",
    "theta_final",
)

#: Keys after the torque saturation.
_TAIL = ("joint_speed_max", "joint_speed_max_over_bound", "settings")

_BODY_KEYS = (
    "constraint_enforced_at",
    "body_residual_at_theta_n_max",
    "body_residual_at_predicted_max",
)
_SATURATION_KEYS = (
    "torque_saturation_fraction",
    "torque_max_over_limit",
    "torque_saturation_first_s",
)
_STOP_KEYS = ("stopped_at_s", "stop_reason")
_BOUND_KEY = "acceleration_bound_used"

#: Every key a :class:`RunSummary` holds outside ``study``.
RECORD_KEYS = frozenset(
    _HEAD + _BODY_KEYS + _MIDDLE + _SATURATION_KEYS + _TAIL + _STOP_KEYS + (_BOUND_KEY,)
)

_NUMBER = (int, float)


@dataclass(frozen=True)
class RunSummary:
    """The figures of one run's ``summary.json`` (SI units; frames: world W).

    Identity: ``scenario``, ``controller`` (its kind; ``"optimal"`` for a horizon
    optimum's replay). ``W_k``, ``W_r``: the integrals of w_k, w_r over the run
    [m^3 s]. Tracking [m]: ``tracking_error_*``. The constraint's largest
    violation ``constraint_violation_max`` in the unit ``constraint_violation_kind``
    names. Steps and solves: counts, ``failed_steps`` (the first 200), solve times
    [ms], ``deadline_miss_fraction``, ``wall_time_s`` [s]. Joints [rad, rad/s]:
    ``theta_change_first_second``, ``theta_final``, ``joint_speed_max`` and its
    ratio to the bound; ``joint_limit_violations`` counts samples outside the
    limits. ``settings``: the scenario as plain data. ``study``: the keys a study
    added, in order.
    """

    scenario: str
    controller: str
    W_k: float
    W_r: float
    tracking_error_max_m: float
    tracking_error_rms_m: float
    tracking_error_max_after_1s_m: float
    tracking_error_max_axis_m: float
    constraint_violation_max: float
    constraint_violation_kind: str
    steps: int
    solver_failures: int
    retried_steps: int
    inaccurate_steps: int
    failed_steps: tuple[FailedStep, ...]
    degraded: bool
    joint_limit_violations: int
    solve_time_ms_median: float
    solve_time_ms_p95: float
    solve_time_ms_p99: float
    deadline_miss_fraction: float
    wall_time_s: float
    kink_branch: int
    theta_change_first_second: tuple[float, ...]
    w_k_mean: float
    w_r_mean: float
    theta_final: tuple[float, ...]
    joint_speed_max: float
    joint_speed_max_over_bound: float
    settings: Mapping[str, Any]
    body: BodyResiduals | None = None
    saturation: TorqueSaturation | None = None
    #: ``None``: not through ``simulate`` (no monitor), the keys are absent.
    stop: Stop | None = None
    #: ``None``: the controller has no acceleration bound (diff IK, MPC), the key is absent.
    acceleration_bound: AccelerationBound | None = None
    study: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict:
        """The keys of ``summary.json`` in their order (plain JSON data)."""
        out: dict[str, Any] = {key: getattr(self, key) for key in _HEAD}
        if self.body is not None:
            out["constraint_enforced_at"] = self.body.constraint_enforced_at
            out["body_residual_at_theta_n_max"] = self.body.at_theta_n_max
            out["body_residual_at_predicted_max"] = self.body.at_predicted_max
        for key in _MIDDLE:
            out[key] = getattr(self, key)
        out["failed_steps"] = [dataclasses.asdict(f) for f in self.failed_steps]
        out["theta_change_first_second"] = list(self.theta_change_first_second)
        out["theta_final"] = list(self.theta_final)
        s = self.saturation
        out["torque_saturation_fraction"] = None if s is None else s.fraction
        out["torque_max_over_limit"] = None if s is None else list(s.max_over_limit)
        out["torque_saturation_first_s"] = None if s is None else s.first_s
        for key in _TAIL:
            out[key] = getattr(self, key)
        if self.stop is not None:
            out["stopped_at_s"] = self.stop.at_s
            out["stop_reason"] = self.stop.reason
        if self.acceleration_bound is not None:
            out[_BOUND_KEY] = self.acceleration_bound.used
        out.update(self.study)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunSummary:
        """The record of a ``summary.json``'s data (or a sweep record's summary).

        The body residuals, torque saturation, stop and acceleration bound may be
        missing (older records); every other key of the record is required. Keys
        it does not know are kept in ``study``. Raises
        :class:`~drake_constrained.errors.ValidationError` naming a missing key or
        one of the wrong type.
        """
        if not isinstance(data, Mapping):
            raise ValidationError("summary", type(data).__name__, "a mapping of summary keys")
        read = _Reader(data)
        return cls(
            **{key: read.field(key) for key in _HEAD + _MIDDLE + _TAIL},
            body=read.body(),
            saturation=read.saturation(),
            stop=read.stop(),
            acceleration_bound=read.acceleration_bound(),
            study={k: v for k, v in data.items() if k not in RECORD_KEYS},
        )

    def updated(self, keys: Mapping[str, Any]) -> RunSummary:
        """A copy with ``keys`` set, as ``dict.update`` would on :meth:`to_json`:
        a key of the record replaces its value there (checked as by
        :meth:`from_json`), any other is added to ``study`` (a study's own keys)."""
        data = self.to_json()
        data.update(keys)
        return RunSummary.from_json(data)

    @property
    def stopped(self) -> bool:
        """The divergence monitor stopped the run before its end."""
        return self.stop is not None and self.stop.stopped


#: The type each required key must have (``None`` allowed where listed).
_TYPES: dict[str, tuple[tuple[type, ...], bool]] = {
    "scenario": ((str,), False),
    "controller": ((str,), False),
    "constraint_violation_kind": ((str,), False),
    "steps": ((int,), False),
    "solver_failures": ((int,), False),
    "retried_steps": ((int,), False),
    "inaccurate_steps": ((int,), False),
    "joint_limit_violations": ((int,), False),
    "failed_steps": ((list, tuple), False),
    "degraded": ((bool,), False),
    "kink_branch": ((int,), False),
    "theta_change_first_second": ((list, tuple), False),
    "theta_final": ((list, tuple), False),
    "settings": ((Mapping,), False),
}


def _check(key: str, value: Any, types: tuple[type, ...], nullable: bool) -> Any:
    if value is None and nullable:
        return value
    if isinstance(value, bool) and bool not in types:
        ok = False  # True is an int to Python, not a count nor a figure
    else:
        ok = isinstance(value, types)
    if not ok:
        allowed = " or ".join(_TYPE_NAMES.get(t, t.__name__) for t in types)
        raise ValidationError(f"summary.{key}", value, allowed + (" or null" if nullable else ""))
    return value


_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true/false"}


def _numbers(key: str, value: Any) -> tuple[float, ...]:
    _check(key, value, (list, tuple), False)
    for item in value:
        _check(key, item, _NUMBER, False)
    return tuple(value)


class _Reader:
    """Reads the keys of one summary's data, each checked, naming the key."""

    def __init__(self, data: Mapping[str, Any]):
        self.data = data

    def required(self, key: str) -> Any:
        if key not in self.data:
            raise ValidationError(f"summary.{key}", "missing", "a key of every run's summary")
        return self.data[key]

    def field(self, key: str) -> Any:
        value = self.required(key)
        if key == "failed_steps":
            return tuple(self.failed_step(item) for item in _check(key, value, (list,), False))
        if key in ("theta_change_first_second", "theta_final"):
            return _numbers(key, value)
        types, nullable = _TYPES.get(key, (_NUMBER, False))
        return _check(key, value, types, nullable)

    def failed_step(self, item: Any) -> FailedStep:
        _check("failed_steps", item, (Mapping,), False)
        parts = {}
        for name, types in (("step", (int,)), ("t", _NUMBER), ("solver_code", (int,))):
            key = f"failed_steps.{name}"
            if name not in item:
                raise ValidationError(f"summary.{key}", "missing", "step, t and solver_code")
            parts[name] = _check(key, item[name], types, False)
        return FailedStep(**parts)

    def optional(self, keys: tuple[str, ...]) -> bool:
        """All of ``keys`` present (True), none (False); some only is refused."""
        present = [k in self.data for k in keys]
        if all(present) or not any(present):
            return all(present)
        missing = keys[present.index(False)]
        raise ValidationError(f"summary.{missing}", "missing", f"all of {', '.join(keys)} or none")

    def body(self) -> BodyResiduals | None:
        if not self.optional(_BODY_KEYS):
            return None
        d = self.data
        return BodyResiduals(
            _check(_BODY_KEYS[0], d[_BODY_KEYS[0]], (str,), False),
            _check(_BODY_KEYS[1], d[_BODY_KEYS[1]], _NUMBER, False),
            _check(_BODY_KEYS[2], d[_BODY_KEYS[2]], _NUMBER, False),
        )

    def saturation(self) -> TorqueSaturation | None:
        if not self.optional(_SATURATION_KEYS):
            return None
        d = self.data
        fraction = _check(_SATURATION_KEYS[0], d[_SATURATION_KEYS[0]], _NUMBER, True)
        if fraction is None:
            for key in _SATURATION_KEYS[1:]:
                _check(key, d[key], (type(None),), False)
            return None
        return TorqueSaturation(
            fraction,
            _numbers(_SATURATION_KEYS[1], d[_SATURATION_KEYS[1]]),
            _check(_SATURATION_KEYS[2], d[_SATURATION_KEYS[2]], _NUMBER, True),
        )

    def stop(self) -> Stop | None:
        if not self.optional(_STOP_KEYS):
            return None
        d = self.data
        return Stop(
            _check(_STOP_KEYS[0], d[_STOP_KEYS[0]], _NUMBER, True),
            _check(_STOP_KEYS[1], d[_STOP_KEYS[1]], (str,), True),
        )

    def acceleration_bound(self) -> AccelerationBound | None:
        if _BOUND_KEY not in self.data:
            return None
        return AccelerationBound(_check(_BOUND_KEY, self.data[_BOUND_KEY], _NUMBER, True))
