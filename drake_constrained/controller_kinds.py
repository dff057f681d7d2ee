"""The controller kinds: ours, and a user's named by ``package.module:Class`` or by an
installed entry point, below the scenario and the systems (both read it).

``controller.kind`` is one of :data:`KINDS` (their Drake shells are in
:mod:`drake_constrained.systems.controllers`) or any importable
``package.module:Class``: a ``LeafSystem`` with the controllers' ports and a
classmethod ``from_settings`` (``docs/controllers_in_diagrams.md``).

Importing runs code, and a scenario is data (shared on a folder, sent to a
cluster), so a ``package.module:Class`` is imported only when the user allows it:
inside :func:`importing_allowed` (the CLI's ``--allow-import``,
``load_scenario(..., allow_import=True)``), or when the module is imported already
(no code runs then). A controller installed as an entry point of the group
:data:`ENTRY_POINT_GROUP` is always allowed: it is named by its entry point's name
(``kind: my-controller``) or by its ``package.module:Class`` value. No I/O here.
"""

from __future__ import annotations

import contextlib
import contextvars
import importlib
import importlib.metadata
import sys

from pydrake.systems.framework import LeafSystem

from drake_constrained.errors import ValidationError

#: Our controller kinds, in the order the documentation lists them.
KINDS = ("kinematic", "sqp", "qp", "diffik", "diffik-constrained", "mpc")

ALLOWED = f"one of {list(KINDS)} or an importable 'package.module:Class'"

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


def is_plugin(kind: str) -> bool:
    """Whether ``kind`` names a user's class (``package.module:Class``, or the name of
    an installed entry point)."""
    return kind not in KINDS and (":" in kind or kind in installed_controllers())


def _may_import(module_name: str, kind: str) -> bool:
    if _IMPORT_ALLOWED.get() or module_name in sys.modules:
        return True
    return any(ep.value.replace(" ", "") == kind for ep in installed_controllers().values())


def import_refused(kind: str) -> ValidationError:
    """The one-line refusal of importing ``kind``'s module, saying how to allow it."""
    module_name = kind.partition(":")[0]
    return ValidationError(
        "controller.kind",
        kind,
        f"a controller allowed to run code: importing {module_name!r} runs it, so pass "
        f"--allow-import (Python: load_scenario(..., allow_import=True) or "
        f"importing_allowed()), or install it as an entry point of group "
        f"{ENTRY_POINT_GROUP!r}",
    )


def plugin_class(kind: str) -> type:
    """The user's class ``kind`` names (ValidationError if none, or if importing its
    module is not allowed: see the module docstring)."""
    installed = installed_controllers().get(kind) if ":" not in kind else None
    if installed is not None:
        try:
            cls = installed.load()
        except Exception as error:  # the user's package: any error of its import
            raise ValidationError(
                "controller.kind",
                kind,
                f"an installed controller "
                f"that loads (entry point {installed.value!r}: "
                f"{type(error).__name__}: {error})",
            ) from None
        return _checked(cls, kind)
    module_name, _, class_name = kind.partition(":")
    if not (module_name and class_name):
        raise ValidationError("controller.kind", kind, ALLOWED)
    if not _may_import(module_name, kind):
        raise import_refused(kind)
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValidationError(
            "controller.kind", kind, f"{ALLOWED} (importing {module_name!r}: {error})"
        ) from None
    return _checked(getattr(module, class_name, None), kind)


def _checked(cls, kind: str) -> type:
    if not (
        isinstance(cls, type)
        and issubclass(cls, LeafSystem)
        and callable(getattr(cls, "from_settings", None))
    ):
        raise ValidationError(
            "controller.kind",
            kind,
            f"{ALLOWED}, whose Class is a LeafSystem with a "
            "from_settings(problem, period, settings) classmethod",
        )
    return cls
