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

A user's class is imported only when the user allows it, and installed ones by
their entry point: :mod:`drake_constrained.controller_kinds`, the registry of kinds
below the scenario and the systems (its names are re-exported here).
"""

from __future__ import annotations

import importlib

from pydrake.systems.framework import LeafSystem

from drake_constrained.controller_kinds import (  # noqa: F401 (re-exported)
    ENTRY_POINT_GROUP,
    KINDS,
    import_refused,
    importing_allowed,
    installed_controllers,
    is_plugin,
    plugin_class,
)
from drake_constrained.errors import ValidationError
from drake_constrained.laws.problem import ControlProblem, StepResult, StepStatus
from drake_constrained.systems.controllers.base import ControllerSystem

#: controller kind (:data:`~drake_constrained.controller_kinds.KINDS`) ->
#: "module:Class" under drake_constrained.systems.controllers.
REGISTRY = {
    "kinematic": "kinematic:KinematicController",
    "sqp": "sqp:SqpController",
    "qp": "qp:QpController",
    "diffik": "diffik:DiffIkController",
    "diffik-constrained": "diffik:ConstrainedDiffIkController",
    "mpc": "mpc:MpcController",
}
assert tuple(REGISTRY) == KINDS, "every kind has its shell"

#: Ports every controller has: name -> (input?, size; None = the arm's n).
PORTS = {
    "theta": (True, None),
    "p_d": (True, 3),
    "p_d_dot": (True, 3),
    "p_d_next": (True, 3),
    "theta_dot_d": (False, None),
    "status": (False, 2),
}


def controller_class(kind: str) -> type:
    """The class ``kind`` names, ours or a user's (ValidationError if neither, or if
    importing its module is not allowed: :func:`~drake_constrained.controller_kinds.
    plugin_class`)."""
    if kind in REGISTRY:
        module_name, class_name = REGISTRY[kind].split(":")
        module = importlib.import_module(f"drake_constrained.systems.controllers.{module_name}")
        return getattr(module, class_name)
    return plugin_class(kind)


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
        if port is None or (port.size() < expected if at_least else port.size() != expected):
            raise ValidationError(
                "controller.kind",
                kind,
                f"a controller with an {'input' if is_input else 'output'} port "
                f"{name!r} of size {expected}{' or more' if at_least else ''}",
            )


def make_controller(problem: ControlProblem, period: float, settings) -> LeafSystem:
    """The controller ``settings.kind`` names, built from ``settings``."""
    system = controller_class(settings.kind).from_settings(problem, period, settings)
    if is_plugin(settings.kind):
        check_ports(system, settings.kind, problem.arm.n)
    return system


__all__ = [
    "ENTRY_POINT_GROUP",
    "ControlProblem",
    "ControllerSystem",
    "StepResult",
    "StepStatus",
    "controller_class",
    "importing_allowed",
    "installed_controllers",
    "is_plugin",
    "make_controller",
]
