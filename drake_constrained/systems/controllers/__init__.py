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
"""

from __future__ import annotations

import importlib

from pydrake.systems.framework import LeafSystem

from drake_constrained.errors import ValidationError
from drake_constrained.systems.controllers.base import (
    ControllerSystem,
    ControlProblem,
    StepResult,
    StepStatus,
)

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

#: Ports every controller has: name -> (input?, size; None = the arm's n).
PORTS = {"theta": (True, None), "p_d": (True, 3), "p_d_dot": (True, 3),
         "p_d_next": (True, 3), "theta_dot_d": (False, None), "status": (False, 2)}


def is_plugin(kind: str) -> bool:
    """Whether ``kind`` names a user's class (``package.module:Class``)."""
    return kind not in REGISTRY and ":" in kind


def controller_class(kind: str) -> type:
    """The class ``kind`` names, ours or a user's (ValidationError if neither)."""
    if kind in REGISTRY:
        module_name, class_name = REGISTRY[kind].split(":")
        module = importlib.import_module(
            f"drake_constrained.systems.controllers.{module_name}")
        return getattr(module, class_name)
    module_name, _, class_name = kind.partition(":")
    if not (module_name and class_name):
        raise ValidationError("controller.kind", kind, _ALLOWED)
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValidationError("controller.kind", kind,
                              f"{_ALLOWED} (importing {module_name!r}: {error})") from None
    cls = getattr(module, class_name, None)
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


__all__ = ["ControlProblem", "ControllerSystem", "StepResult", "StepStatus",
           "controller_class", "is_plugin", "make_controller"]
