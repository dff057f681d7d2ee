"""Scenarios loaded from YAML and checked: the file, the overrides, the model's checks.

A scenario file (``sims/*.yaml``) is a mapping whose keys are the fields of
:class:`~drake_constrained.scenario_data.Scenario` (the dataclasses and their
conversion: :mod:`~drake_constrained.scenario_data`). Every setting can be
overridden by a dotted path, e.g. ``controller.alpha=0.3``.

Errors are :class:`~drake_constrained.errors.ValidationError` naming the dotted
field, the bad value and what is allowed; nothing is simulated before the whole
scenario has been checked. Two layers: :func:`~.scenario_data.from_dict` /
:func:`~.scenario_data.validate` check the data alone (types, unknown keys,
ranges, H's shape and rank); :func:`check_scenario` loads the model and checks what
needs it (file, frame and joint names, q0 against the joint limits, the constraint
at q0). :func:`load_scenario` runs both.
"""

from __future__ import annotations

import contextlib
import math
import re
from pathlib import Path

import numpy as np
import yaml

from drake_constrained.controller_kinds import importing_allowed
from drake_constrained.errors import ValidationError
from drake_constrained.maths.constraint import Constraint
from drake_constrained.maths.kinematics import Kinematics
from drake_constrained.maths.robot import Arm, data_dir, load_arm
from drake_constrained.scenario_data import Scenario, from_dict, to_dict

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
