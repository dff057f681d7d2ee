"""README's layout section against the tree: every module named, nothing named that is gone."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "drake_constrained"


def layout_block() -> str:
    """The package's part of README's ``## Layout`` code block."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Layout", 1)[1]
    block = section.split("```", 2)[1]
    return block.split("drake_constrained/", 1)[1]


def sections(block: str) -> dict[str, str]:
    """Sub-package name -> its lines ('' for the package's own modules): a line that
    starts with 4 spaces and ``name/`` opens a section, deeper-indented lines go on it."""
    found: dict[str, str] = {"": ""}
    current = ""
    for line in block.splitlines():
        opener = re.match(r"^ {4}(\w+)/\s", line)
        if opener:
            current = opener.group(1)
            found[current] = line
        elif re.match(r"^ {4}\S", line):
            current = ""
            found[""] += "\n" + line
        else:
            found[current] = found.get(current, "") + "\n" + line
    return found


def modules() -> list[Path]:
    """Every module of the package but the ``__init__``/``__main__`` ones."""
    return sorted(
        p.relative_to(PACKAGE)
        for p in PACKAGE.rglob("*.py")
        if not p.name.startswith("__") and "__pycache__" not in p.parts
    )


def test_the_layout_names_every_module_of_the_package():
    parts = sections(layout_block())
    missing = []
    for module in modules():
        top = module.parts[0] if len(module.parts) > 1 else ""
        if top == "commands":  # "cli.py + commands/ (argument parsing only)"
            continue
        text = parts.get(top, "")
        if not re.search(rf"(?<![\w.]){re.escape(module.stem)}(\.py)?\b", text):
            missing.append(str(module))
    assert not missing, f"README's layout omits {missing}"


def test_the_layout_names_no_module_that_does_not_exist():
    block = layout_block()
    stems = {m.stem for m in modules()}
    named = set(re.findall(r"(?<![\w/.])(\w+)\.py\b", block))
    assert named <= stems, f"README's layout names {sorted(named - stems)}, not in the tree"
    subpackages = {p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__"}
    opened = set(re.findall(r"^ {4}(\w+)/", block, re.M))
    assert opened <= subpackages, f"README's layout opens {sorted(opened - subpackages)}"
    assert subpackages <= opened | {"commands"}, (
        f"README's layout has no section for {sorted(subpackages - opened - {'commands'})}"
    )
