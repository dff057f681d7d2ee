"""Per-step controllers, each a Drake ``LeafSystem`` (see :mod:`.base` for the ports).

``make_controller`` builds the one a scenario names; every controller class has
``from_settings(problem, period, settings)``.

``controller.kind`` is one of ours (:data:`REGISTRY`) or any importable
``package.module:Class``: a :class:`ControllerSystem` subclass, or any
``LeafSystem`` with the same ports (inputs ``theta``, ``p_d``, ``p_d_dot``,
``p_d_next``; outputs ``theta_dot_d`` (n) and ``status`` (at least 2: [step
status, solver code])) and a classmethod ``from_settings``. Such a controller
runs in ``simulate``, ``pareto --methods`` and the figures like ours; a class
attribute ``sweeps_alpha = True`` makes ``pareto`` sweep it over alpha (as the
SQP and the QP) instead of running it once. See ``docs/controllers_in_diagrams.md``.

Importing runs code, and a scenario is data (shared on a folder, sent to a
cluster), so a ``package.module:Class`` is imported only when the user allows it:
inside :func:`importing_allowed` (the CLI's ``--allow-import``,
``load_scenario(..., allow_import=True)``), or when the module is imported already
(no code runs then). A controller installed as an entry point of the group
:data:`ENTRY_POINT_GROUP` is always allowed: it is named by its entry point's name
(``kind: my-controller``) or by its ``package.module:Class`` value.
"""

from __future__ import annotations

import contextlib
import contextvars
import importlib
import importlib.metadata
import sys

from pydrake.systems.framework import LeafSystem

from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import ControlProblem, StepResult, StepStatus
from drake_constrained.systems.controllers.base import ControllerSystem

#: controller kind -> "module:Class" under drake_constrained.systems.controllers.
REGISTRY = {
    "kinematic": "kinematic:KinematicController",
    "sqp": "sqp:SqpController",
    "qp": "qp:QpController",
    "diffik": "diffik:DiffIkController",
    "diffik-constrained": "diffik:ConstrainedDiffIkController",
    "mpc": "mpc:MpcController",
}

_ALLOWED = f"one of {list(REGISTRY)} or an importable 'package.module:Class'"

#: The entry point group of installed controllers (``pyproject.toml``:
#: ``[project.entry-points."drake_constrained.controllers"] name = "pkg.mod:Class"``).
ENTRY_POINT_GROUP = "drake_constrained.controllers"

_IMPORT_ALLOWED = contextvars.ContextVar("drake_constrained_import_allowed", default=False)


@contextlib.contextmanager
def importing_allowed(allowed: bool = True):
    """Within the block (this thread), a ``package.module:Class`` kind may import its
    module (``allowed=False``: the default rule, see the module docstring)."""
    token = _IMPORT_ALLOWED.set(bool(allowed))
    try:
        yield
    finally:
        _IMPORT_ALLOWED.reset(token)


def installed_controllers() -> dict[str, importlib.metadata.EntryPoint]:
    """The controllers installed as entry points of :data:`ENTRY_POINT_GROUP`, by name."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}

#: Ports every controller has: name -> (input?, size; None = the arm's n).
PORTS = {"theta": (True, None), "p_d": (True, 3), "p_d_dot": (True, 3),
         "p_d_next": (True, 3), "theta_dot_d": (False, None), "status": (False, 2)}


def is_plugin(kind: str) -> bool:
    """Whether ``kind`` names a user's class (``package.module:Class``, or the name of
    an installed entry point)."""
    return kind not in REGISTRY and (":" in kind or kind in installed_controllers())


def _may_import(module_name: str, kind: str) -> bool:
    if _IMPORT_ALLOWED.get() or module_name in sys.modules:
        return True
    return any(ep.value.replace(" ", "") == kind for ep in installed_controllers().values())


def import_refused(kind: str) -> ValidationError:
    """The one-line refusal of importing ``kind``'s module, saying how to allow it."""
    module_name = kind.partition(":")[0]
    return ValidationError(
        "controller.kind", kind,
        f"a controller allowed to run code: importing {module_name!r} runs it, so pass "
        f"--allow-import (Python: load_scenario(..., allow_import=True) or "
        f"importing_allowed()), or install it as an entry point of group "
        f"{ENTRY_POINT_GROUP!r}")


def controller_class(kind: str) -> type:
    """The class ``kind`` names, ours or a user's (ValidationError if neither, or if
    importing its module is not allowed: see the module docstring)."""
    if kind in REGISTRY:
        module_name, class_name = REGISTRY[kind].split(":")
        module = importlib.import_module(
            f"drake_constrained.systems.controllers.{module_name}")
        return getattr(module, class_name)
    installed = installed_controllers().get(kind) if ":" not in kind else None
    if installed is not None:
        try:
            cls = installed.load()
        except Exception as error:  # the user's package: any error of its import
            raise ValidationError("controller.kind", kind, f"an installed controller "
                                  f"that loads (entry point {installed.value!r}: "
                                  f"{type(error).__name__}: {error})") from None
        return _checked(cls, kind)
    module_name, _, class_name = kind.partition(":")
    if not (module_name and class_name):
        raise ValidationError("controller.kind", kind, _ALLOWED)
    if not _may_import(module_name, kind):
        raise import_refused(kind)
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValidationError("controller.kind", kind,
                              f"{_ALLOWED} (importing {module_name!r}: {error})") from None
    return _checked(getattr(module, class_name, None), kind)


def _checked(cls, kind: str) -> type:
    if not (isinstance(cls, type) and issubclass(cls, LeafSystem)
            and callable(getattr(cls, "from_settings", None))):
        raise ValidationError("controller.kind", kind,
                              f"{_ALLOWED}, whose Class is a LeafSystem with a "
                              "from_settings(problem, period, settings) classmethod")
    return cls


def check_ports(system: LeafSystem, kind: str, n: int) -> None:
    """ValidationError unless ``system`` has the ports of :data:`PORTS`."""
    for name, (is_input, size) in PORTS.items():
        expected = n if size is None else size
        if is_input:
            port = system.GetInputPort(name) if system.HasInputPort(name) else None
        else:
            port = system.GetOutputPort(name) if system.HasOutputPort(name) else None
        # ``status`` may carry more than the two columns the harness reads.
        at_least = name == "status"
        if port is None or (port.size() < expected if at_least
                            else port.size() != expected):
            raise ValidationError(
                "controller.kind", kind,
                f"a controller with an {'input' if is_input else 'output'} port "
                f"{name!r} of size {expected}{' or more' if at_least else ''}")


def make_controller(problem: ControlProblem, period: float, settings) -> LeafSystem:
    """The controller ``settings.kind`` names, built from ``settings``."""
    system = controller_class(settings.kind).from_settings(problem, period, settings)
    if is_plugin(settings.kind):
        check_ports(system, settings.kind, problem.arm.n)
    return system


__all__ = ["ENTRY_POINT_GROUP", "ControlProblem", "ControllerSystem", "StepResult",
           "StepStatus", "controller_class", "importing_allowed", "installed_controllers",
           "is_plugin", "make_controller"]
