"""The package's layers: no module imports from a layer above its own.

Every ``import`` and ``from ... import`` of every module of ``drake_constrained/``
is read with ``ast`` (imports inside functions too, where the climbs used to hide),
and each edge between two top-level parts of the package is checked against the
order of docs/architecture.md. Two parts of the same layer are siblings: neither
imports the other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "drake_constrained"

#: Bottom first. A part is a subpackage or a top-level module of drake_constrained
#: (``__init__`` is the package's own ``__init__.py``).
LAYERS = [
    {"errors"},
    {"model_files"},
    {"__init__", "maths", "results", "run_summary", "solvers", "controller_kinds"},
    {"laws"},
    {"horizon"},
    {"systems", "scenario_data"},
    {"scenario"},
    {"simulation", "run_plan"},
    {"figures", "meshcat_replay"},
    {"studies"},
    {"commands"},
    {"cli"},
    {"__main__"},
]

#: Edges that still climb, in files another open issue owns, with the issue that
#: removes them: the lead drops the entry after the merge (the test then keeps it out).
KNOWN_EXCEPTIONS: dict[tuple[str, str], str] = {}

#: The edges the issue names, checked on their own whatever the order says.
FORBIDDEN = [
    ("systems", "studies"),
    ("systems", "simulation"),
    ("systems", "scenario"),
    ("figures", "studies"),
    ("results", "figures"),
    ("horizon", "systems"),
    ("horizon", "studies"),
    ("horizon", "simulation"),
]


def _rank() -> dict[str, int]:
    return {part: i for i, layer in enumerate(LAYERS) for part in layer}


def part_of(module: str) -> str:
    """``drake_constrained.systems.controllers.sqp`` -> ``systems``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _module_name(path: Path) -> str:
    relative = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(relative.parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1] if len(parts) > 2 else [parts[0], "__init__"]
    return ".".join(parts)


def _is_module(name: str) -> bool:
    return (PACKAGE / name).is_dir() or (PACKAGE / f"{name}.py").is_file()


def imports_of(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every drake_constrained module ``source`` (the text of ``module``) imports,
    relative imports resolved, at any depth of the syntax tree."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("drake_constrained")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("drake_constrained"):
                # ``from drake_constrained import results``, ``from . import bound``:
                # the modules named.
                if target == "drake_constrained":
                    found |= {
                        f"{target}.{a.name}" if _is_module(a.name) else target for a in node.names
                    }
                elif node.module is None:
                    found |= {f"{target}.{a.name}" for a in node.names}
                else:
                    found.add(target)
    return found


def climbs(edges: dict[str, set[str]]) -> list[str]:
    """The edges (importer -> imported) that go up the layers or across to a
    sibling, or are forbidden, minus the known exceptions."""
    rank = _rank()
    bad = []
    for importer, targets in sorted(edges.items()):
        a = part_of(importer)
        for target in sorted(targets):
            b = part_of(target)
            if a == b or (a, b) in KNOWN_EXCEPTIONS:
                continue
            if b not in rank or a not in rank:
                bad.append(f"{importer} -> {target}: a part missing from LAYERS")
            elif rank[b] >= rank[a] or (a, b) in FORBIDDEN:
                bad.append(f"{importer} -> {target}")
    return bad


def package_edges() -> dict[str, set[str]]:
    return {
        (name := _module_name(path)): imports_of(path.read_text(), name, path.name == "__init__.py")
        for path in PACKAGE.rglob("*.py")
    }


def test_no_import_climbs_a_layer():
    assert climbs(package_edges()) == []


def test_every_part_of_the_package_has_a_layer():
    parts = {part_of(_module_name(p)) for p in PACKAGE.rglob("*.py")}
    assert parts - set(_rank()) == set()


def test_the_known_exceptions_still_exist():
    """An exception that no longer climbs is dropped from the list, so it cannot
    come back unseen."""
    edges = {(part_of(a), part_of(b)) for a, targets in package_edges().items() for b in targets}
    assert set(KNOWN_EXCEPTIONS) <= edges


@pytest.mark.parametrize(
    "source, module",
    [
        # a climb inside a function, as visualization.py's save_replay had
        (
            "def f():\n    from drake_constrained.simulation import simulate\n",
            "drake_constrained.systems.visualization",
        ),
        # a relative one
        ("from ...studies import optimal\n", "drake_constrained.systems.controllers.mpc"),
        # a sibling
        ("import drake_constrained.scenario\n", "drake_constrained.systems.monitor"),
        # the package itself
        ("from drake_constrained import figures\n", "drake_constrained.results"),
    ],
)
def test_the_check_sees_a_climb(source, module):
    assert climbs({module: imports_of(source, module)}) != []


def test_the_check_lets_a_downward_import_through():
    module = "drake_constrained.studies.optimal"
    source = "from drake_constrained.horizon.task import HorizonTask\nfrom . import bound\n"
    assert imports_of(source, module) == {
        "drake_constrained.horizon.task",
        "drake_constrained.studies.bound",
    }
    assert climbs({module: imports_of(source, module)}) == []


# --- no private name taken from another module -------------------------------------

ROOT = PACKAGE.parent

#: The trees whose modules are read: the package and the scripts beside it.
SCRIPT_TREES = ("drake_constrained", "experiments", "benchmarks", "tools")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _package_module(dotted: str) -> bool:
    """``dotted`` (``drake_constrained.maths._linalg``) names a module of the package."""
    path = ROOT.joinpath(*dotted.split("."))
    return path.is_dir() or path.with_suffix(".py").is_file()


def _from_target(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The module a ``from ... import`` reads, relative imports resolved."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base[: len(base) - node.level + (1 if is_package else 0)]
    return ".".join(base + ([node.module] if node.module else []))


def _bound(node: ast.Import | ast.ImportFrom, module: str, is_package: bool):
    """(what the statement says, the module it reads, the name it imports, the name
    it binds, whether that is a module of the package), per name imported."""
    for a in node.names:
        if isinstance(node, ast.Import):
            bound = a.asname or a.name.split(".")[0]
            yield f"import {a.name}", a.name, a.name, bound, a.name.startswith("drake_constrained")
        else:
            target = _from_target(node, module, is_package)
            dotted = f"{target}.{a.name}"
            is_module = target.startswith("drake_constrained") and _package_module(dotted)
            yield f"from {target} import {a.name}", target, a.name, a.asname or a.name, is_module


def private_imports(source: str, module: str, is_package: bool = False) -> list[str]:
    """The private names ``source`` (the text of ``module``) takes from another
    module: ``from X import _y``, a name bound as a private alias (``import X as _y``,
    ``from X import y as _y``), and ``m._y`` on a module ``m`` of the package it
    imported. A private *module* (``maths/_linalg.py``, ``commands/_scenario_args.py``)
    is the package's own: any module of the package may import it and its public
    names, nothing outside the package may."""
    inside = module.startswith("drake_constrained")
    found, modules = [], set()
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        for where, target, name, bound, is_module in _bound(node, module, is_package):
            if is_module:
                modules.add(bound)
            path = target.split(".") + ([name] if isinstance(node, ast.ImportFrom) else [])
            if not inside and target.startswith("drake_constrained") and any(map(_private, path)):
                found.append(where)  # the package's own modules, from outside
            elif isinstance(node, ast.ImportFrom) and _private(name) and not is_module:
                found.append(where)
            elif bound != name.split(".")[0] and _private(bound):
                found.append(f"{where} as {bound}")
    found += [
        f"{node.value.id}.{node.attr} (line {node.lineno})"
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute)
        and _private(node.attr)
        and isinstance(node.value, ast.Name)
        and node.value.id in modules
    ]
    return found


def _script_modules():
    for tree in SCRIPT_TREES:
        for path in sorted((ROOT / tree).rglob("*.py")):
            name = _module_name(path) if tree == "drake_constrained" else f"{tree}.{path.stem}"
            yield path, name


def test_no_private_name_is_imported_from_another_module():
    bad = [
        f"{path.relative_to(ROOT)}: {what}"
        for path, name in _script_modules()
        for what in private_imports(path.read_text(), name, path.name == "__init__.py")
    ]
    assert bad == []


@pytest.mark.parametrize(
    "source, module",
    [
        (
            "from drake_constrained.studies.execution import _worker_arm\n",
            "drake_constrained.studies.sweep",
        ),
        ("from .step_sqp import _merit\n", "drake_constrained.maths.sqp_loop"),
        (
            "from drake_constrained.horizon.task import restrict as _piece\n",
            "drake_constrained.studies.bound",
        ),
        (
            "def f():\n    from drake_constrained.commands.pareto import _count\n",
            "drake_constrained.commands.optimal",
        ),
        (
            "from drake_constrained.horizon import families\nfamilies._distance(1, 2)\n",
            "benchmarks.family_search",
        ),
        ("from drake_constrained.maths._linalg import svd\n", "tools.same_numbers"),
        ("from reconfigure import _OPTIMUM\n", "experiments.reconfigure_behind_servo"),
    ],
)
def test_the_check_sees_a_private_import(source, module):
    assert private_imports(source, module) != []


def test_the_check_lets_public_names_and_the_package_s_own_modules_through():
    module = "drake_constrained.maths.indices"
    source = (
        "from drake_constrained.maths._linalg import svd\n"
        "from drake_constrained.maths import _linalg\n"
        "from . import step_sqp\n"
        "from __future__ import annotations\n"
        "import os\nos._exit\n"
        "_linalg.svd\nstep_sqp.SqpResult\n"
    )
    assert private_imports(source, module) == []
