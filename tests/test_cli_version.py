"""``drake-constrained --version``: the package's version and Drake's."""

from __future__ import annotations

import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _declared() -> str:
    """pyproject.toml's [project] version (tomllib is not in Python 3.10)."""
    text = (REPO / "pyproject.toml").read_text()
    return re.search(r'^version = "([^"]+)"', text, re.MULTILINE).group(1)


def test_version_prints_the_package_version_and_drakes():
    declared = _declared()
    done = subprocess.run(
        [sys.executable, "-m", "drake_constrained", "--version"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"drake-constrained {declared} (drake {version('drake')})"


def test_the_package_attribute_matches_pyproject():
    import drake_constrained

    declared = _declared()
    assert drake_constrained.__version__ == declared
