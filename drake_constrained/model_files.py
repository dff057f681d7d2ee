"""Robot descriptions as users get them: ``package://`` URLs and meshes Drake cannot show.

A URDF taken from a public robot-description package often refers to its meshes as
``package://<name>/meshes/...`` where ``<name>`` is the folder's name, not the
``<name>`` of the package's ``package.xml``, and its meshes are COLLADA (``.dae``) or
STL files. Drake parses the kinematics without reading any geometry, so ``inspect``
and a plain ``simulate`` work; but as soon as the plant is registered with a
``SceneGraph`` (the Meshcat view, the dynamic loop) it resolves every mesh and stops
at the first unknown package or at a collision mesh it cannot take a convex hull of.

:func:`prepare_model` makes such a model loadable everywhere:

Packages, in this order: the scenario's ``robot.packages`` (name -> folder), the
``package.xml`` named by ``robot.package_xml`` (under its declared name), then for
every name the model still refers to, a folder found next to the model, used as it
is: an enclosing folder or a sibling folder of that name, or else the nearest
enclosing folder holding a ``package.xml`` (whatever name it declares).

Meshes (URDF models): a visual mesh Drake cannot show (no such file, a package not
found, a type Meshcat does not draw, a ``.dae`` that is not COLLADA) is replaced by
the link's collision geometry when it has a usable one, else by a cylinder from the
link's origin to its child joints (a sphere on a link with none); a collision mesh
Drake cannot use (not ``.obj``, ``.vtk`` or ``.gltf``, or missing) is left out, since
no computation here uses contact. Each such file is named in one warning line (once
per process) on the ``drake_constrained`` logger; nothing fails. The kinematics and
inertias are untouched: only ``<visual>`` and ``<collision>`` elements change.

Pure file reading and XML; the caller hands the result to Drake's ``Parser``.
"""

from __future__ import annotations

import copy
import io
import logging
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple
from urllib.parse import unquote, urlparse

import numpy as np

from drake_constrained.errors import ValidationError

LOG = logging.getLogger("drake_constrained")

#: Mesh types Drake's Meshcat draws (its own warning lists these).
SHOWN_MESH_SUFFIXES = (".obj", ".gltf", ".dae")
#: Mesh types Drake takes as collision geometry (it builds their convex hull).
COLLISION_MESH_SUFFIXES = (".obj", ".vtk", ".gltf")
#: How many enclosing folders of the model are searched for a package.
SEARCH_LEVELS = 3
#: Radius of the stand-in cylinder along a link, and of the sphere on a link with no
#: child joint [m].
STAND_IN_RADIUS = 0.03

_PACKAGE_URL = re.compile(r"package://([^/\"'\s<>]+)/")
#: Files already warned about in this process (a model is loaded several times).
_WARNED: set[str] = set()


@dataclass
class ModelSource:
    """What Drake's parser gets for one model file.

    Attributes:
        path: the model file.
        packages: name -> package folder, to add to the parser's package map.
        text: the URDF with its geometry fixed, to parse instead of ``path``; ``None``
            when the file can be parsed as it is.
        notes: one line per mesh replaced or left out.
    """

    path: Path
    packages: dict[str, Path] = field(default_factory=dict)
    text: str | None = None
    notes: list[str] = field(default_factory=list)


def package_name(package_xml: Path) -> str | None:
    """The ``<name>`` a package.xml declares, or None if it has none."""
    try:
        name = ET.parse(package_xml).getroot().findtext("name")
    except (ET.ParseError, OSError):
        return None
    return name.strip() if name and name.strip() else None


def referenced_packages(text: str) -> list[str]:
    """The package names of the ``package://`` URLs in ``text``, in order, once each."""
    return list(dict.fromkeys(_PACKAGE_URL.findall(text)))


def find_package(model_path: Path, name: str) -> Path | None:
    """A folder next to the model that serves as package ``name`` (module docstring)."""
    folders = [model_path.parent, *model_path.parent.parents][: SEARCH_LEVELS + 1]
    for folder in folders:
        if folder.name == name:
            return folder
        if (folder / name).is_dir():
            return folder / name
    for folder in folders:
        if (folder / "package.xml").is_file():
            return folder
    return None


def resolve_packages(
    model_path: Path,
    text: str,
    explicit: dict[str, str] | None,
    package_xml: Path | None,
    known=lambda name: False,
) -> dict[str, Path]:
    """name -> folder for every package the model refers to that can be found.

    ``explicit`` is ``robot.packages`` (folders relative to the model's folder);
    ``known(name)`` says whether the parser already knows a name (Drake's own).
    """
    packages: dict[str, Path] = {}
    for name, folder in (explicit or {}).items():
        path = Path(folder)
        if not path.is_absolute():
            path = model_path.parent / path
        if not path.is_dir():
            raise ValidationError(
                f"robot.packages.{name}",
                folder,
                "the package's folder (a relative path is taken "
                f"from the model's folder {model_path.parent})",
            )
        packages[name] = path.resolve()
    if package_xml is not None and package_xml.is_file():
        declared = package_name(package_xml)
        if declared and declared not in packages:
            packages[declared] = package_xml.parent.resolve()
    for name in referenced_packages(text):
        if name in packages or known(name):
            continue
        folder = find_package(model_path, name)
        if folder is not None:
            packages[name] = folder.resolve()
    return packages


def _resolve_uri(uri: str, model_dir: Path, packages: dict[str, Path]) -> tuple[Path | None, str]:
    """(file, "") for a mesh URI, or (None, why it cannot be found)."""
    if uri.startswith("package://"):
        name, _, rest = uri[len("package://") :].partition("/")
        if name not in packages:
            return None, f"package {name!r} not found (name it in robot.packages)"
        path = packages[name] / unquote(rest)
    elif uri.startswith("file://"):
        path = Path(unquote(urlparse(uri).path))
    elif "://" in uri:
        return None, "a URL scheme the package does not resolve"
    else:
        path = Path(uri) if Path(uri).is_absolute() else model_dir / uri
    if not path.is_file():
        return None, f"no such file {path}"
    return path.resolve(), ""


def _is_collada(path: Path) -> bool:
    try:
        for _, element in ET.iterparse(path, events=("start",)):
            return element.tag.rsplit("}", 1)[-1] == "COLLADA"
    except (ET.ParseError, OSError):
        return False
    return False


def _mesh_problem(path: Path | None, reason: str, suffixes: tuple[str, ...]) -> str:
    """Why Drake cannot use this mesh file, or "" if it can."""
    if path is None:
        return reason
    suffix = path.suffix.lower()
    if suffix not in suffixes:
        return f"Drake cannot use {suffix or 'extension-less'} meshes here"
    if suffix == ".dae" and not _is_collada(path):
        return "not a COLLADA document"
    return ""


def _rpy_z_to(u: np.ndarray) -> str:
    """URDF rpy of a rotation taking z to the unit vector ``u`` (roll 0)."""
    pitch = math.atan2(math.hypot(u[0], u[1]), u[2])
    yaw = math.atan2(u[1], u[0])
    return f"0 {pitch:.12g} {yaw:.12g}"


def _xyz(element: ET.Element | None) -> np.ndarray:
    if element is None:
        return np.zeros(3)
    return np.array([float(v) for v in element.get("xyz", "0 0 0").split()])


def _stand_in(visual: ET.Element, child_origins: list[np.ndarray]) -> str:
    """Turn ``visual`` into a cylinder along the link (or a sphere); returns how."""
    for element in visual.findall("origin") + visual.findall("geometry"):
        visual.remove(element)
    geometry = ET.Element("geometry")
    tip = np.mean(child_origins, axis=0) if child_origins else np.zeros(3)
    length = float(np.linalg.norm(tip))
    if length < 2 * STAND_IN_RADIUS:
        ET.SubElement(geometry, "sphere", radius=f"{STAND_IN_RADIUS:g}")
        how = "as a sphere at its origin"
    else:
        mid = 0.5 * tip
        ET.SubElement(
            visual, "origin", xyz=" ".join(f"{v:.12g}" for v in mid), rpy=_rpy_z_to(tip / length)
        )
        ET.SubElement(geometry, "cylinder", radius=f"{STAND_IN_RADIUS:g}", length=f"{length:.12g}")
        how = "as a cylinder along the link"
    visual.insert(len(visual.findall("origin")), geometry)
    return how


def _warn(key: str, message: str, notes: list[str]) -> None:
    notes.append(message)
    if key not in _WARNED:
        _WARNED.add(key)
        LOG.warning("%s", message)


def fix_geometry(
    text: str, model_dir: Path, packages: dict[str, Path], known=lambda name: False
) -> tuple[str | None, list[str]]:
    """The URDF with every mesh made usable (module docstring), or (None, []) when
    nothing needs to change. In a rewritten document every mesh URI is an
    absolute ``file://`` one (Drake resolves no relative path in a string)."""
    root = ET.fromstring(text)
    # Keep the document's prefixes (drake:...) when it is written back: Drake's
    # parser matches them by name.
    for _, (prefix, uri) in ET.iterparse(io.StringIO(text), events=("start-ns",)):
        if not re.fullmatch(r"ns\d+", prefix):  # ElementTree's own names otherwise
            ET.register_namespace(prefix, uri)
    children: dict[str, list[np.ndarray]] = {}
    for joint in root.findall("joint"):
        parent = joint.find("parent")
        if parent is not None:
            children.setdefault(parent.get("link"), []).append(_xyz(joint.find("origin")))
    notes: list[str] = []
    rewritten_uris: list[tuple[ET.Element, Path]] = []
    rewrite = _Rewrite(model_dir, packages, known, notes, rewritten_uris)
    for link in root.findall("link"):
        _fix_collisions(link, rewrite)
        _fix_visuals(link, children.get(link.get("name"), []), rewrite)
    if not notes:
        return None, []
    for mesh, path in rewritten_uris:
        mesh.set("filename", path.as_uri())
    return ET.tostring(root, encoding="unicode"), notes


class _Rewrite(NamedTuple):
    """One document's rewrite: where its meshes are found (the model's folder, the
    packages, ``known``: :func:`fix_geometry`'s) and what it gathers (the notes;
    every mesh kept or copied with its file, ``rewritten_uris``)."""

    model_dir: Path
    packages: dict[str, Path]
    known: Callable[[str], bool]
    notes: list[str]
    rewritten_uris: list[tuple[ET.Element, Path]]


def _fix_collisions(link: ET.Element, rewrite: _Rewrite) -> None:
    """Leave out ``link``'s collision meshes Drake cannot use (a note each); the
    usable ones' (mesh, file) go to ``rewritten_uris``."""
    model_dir, packages, known, notes, rewritten_uris = rewrite
    name = link.get("name")
    for collision in link.findall("collision"):
        checked = _check_mesh(collision, model_dir, packages, known, COLLISION_MESH_SUFFIXES)
        if checked is None:
            continue
        mesh, uri, path, problem = checked
        if problem:
            link.remove(collision)
            _warn(
                f"{model_dir}:collision:{uri}",
                f"robot.model: collision mesh {uri} of link {name!r}: {problem}; "
                "left out (nothing here uses contact)",
                notes,
            )
        else:
            rewritten_uris.append((mesh, path))


def _fix_visuals(link: ET.Element, child_origins: list[np.ndarray], rewrite: _Rewrite) -> None:
    """Replace ``link``'s visual meshes Drake cannot show by its (kept) collision
    geometry, else by a stand-in (a note each); every mesh kept or copied goes to
    ``rewritten_uris`` with its file."""
    model_dir, packages, known, notes, rewritten_uris = rewrite
    name = link.get("name")
    usable = next(
        (c for c in link.findall("collision") if _showable_collision(c, model_dir, packages)), None
    )
    for visual in link.findall("visual"):
        checked = _check_mesh(visual, model_dir, packages, known, SHOWN_MESH_SUFFIXES)
        if checked is None:
            continue
        mesh, uri, path, problem = checked
        if not problem:
            rewritten_uris.append((mesh, path))
            continue
        if usable is not None:
            for element in visual.findall("origin") + visual.findall("geometry"):
                visual.remove(element)
            for position, element in enumerate(
                usable.findall("origin") + usable.findall("geometry")
            ):
                visual.insert(position, copy.deepcopy(element))
            how = "with its collision geometry"
            replacement = visual.find("geometry/mesh")
            if replacement is not None:
                rewritten_uris.append(
                    (
                        replacement,
                        _resolve_uri(replacement.get("filename", ""), model_dir, packages)[0],
                    )
                )
        else:
            how = _stand_in(visual, child_origins)
        _warn(
            f"{model_dir}:visual:{uri}",
            f"robot.model: mesh {uri} of link {name!r}: {problem}; drawn {how}",
            notes,
        )


def _check_mesh(
    element: ET.Element,
    model_dir: Path,
    packages: dict[str, Path],
    known,
    suffixes: tuple[str, ...],
):
    """(mesh, uri, file, problem) of a visual/collision element's mesh, problem ""
    when Drake can use it; None for no mesh or a mesh of Drake's own packages."""
    mesh = element.find("geometry/mesh")
    if mesh is None or _drake_package(mesh.get("filename", ""), packages, known):
        return None
    uri = mesh.get("filename", "")
    path, reason = _resolve_uri(uri, model_dir, packages)
    return mesh, uri, path, _mesh_problem(path, reason, suffixes)


def _showable_collision(collision: ET.Element, model_dir: Path, packages: dict[str, Path]) -> bool:
    """Whether a (kept) collision element can also be drawn: a primitive, or a mesh
    of a type both lists share (.obj, .gltf)."""
    geometry = collision.find("geometry")
    if geometry is None or len(geometry) == 0:
        return False
    mesh = geometry.find("mesh")
    if mesh is None:
        return True
    path, reason = _resolve_uri(mesh.get("filename", ""), model_dir, packages)
    both = tuple(s for s in SHOWN_MESH_SUFFIXES if s in COLLISION_MESH_SUFFIXES)
    return not _mesh_problem(path, reason, both)


def _drake_package(uri: str, packages: dict[str, Path], known) -> bool:
    """A ``package://`` URL of a package Drake itself provides: left to Drake."""
    if not uri.startswith("package://"):
        return False
    name = uri[len("package://") :].partition("/")[0]
    return name not in packages and known(name)


def prepare_model(
    model_path: Path,
    explicit_packages: dict[str, str] | None,
    package_xml: Path | None,
    known=lambda name: False,
) -> ModelSource:
    """The packages and (for a URDF whose meshes need it) the fixed text of a model."""
    text = model_path.read_text(encoding="utf-8", errors="replace")
    packages = resolve_packages(model_path, text, explicit_packages, package_xml, known)
    source = ModelSource(path=model_path, packages=packages)
    if model_path.suffix.lower() == ".urdf":
        try:
            source.text, source.notes = fix_geometry(text, model_path.parent, packages, known)
        except ET.ParseError:
            pass  # Drake's parser reports it, naming the file
    return source
