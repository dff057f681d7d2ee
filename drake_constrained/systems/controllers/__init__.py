"""Per-step controllers, each a Drake ``LeafSystem`` (see :mod:`.base` for the ports).

``make_controller`` builds the one a scenario names; every controller class has
``from_settings(problem, period, settings)``.
"""

from __future__ import annotations

import importlib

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
}


def controller_class(kind: str) -> type[ControllerSystem]:
    if kind not in REGISTRY:
        raise ValidationError("controller.kind", kind, f"one of {list(REGISTRY)}")
    module_name, class_name = REGISTRY[kind].split(":")
    module = importlib.import_module(f"drake_constrained.systems.controllers.{module_name}")
    return getattr(module, class_name)


def make_controller(problem: ControlProblem, period: float, settings) -> ControllerSystem:
    """The controller ``settings.kind`` names, built from ``settings``."""
    return controller_class(settings.kind).from_settings(problem, period, settings)


__all__ = ["ControlProblem", "ControllerSystem", "StepResult", "StepStatus",
           "controller_class", "make_controller"]
