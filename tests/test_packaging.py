"""The wheel carries the package, its models and its scenarios, and works on its own."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(REPO)],
        check=True,
        capture_output=True,
    )
    (path,) = out.glob("drake_constrained-*.whl")
    return path


def test_the_wheel_holds_every_subpackage_the_models_and_the_scenarios(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in (
        "",
        "maths/",
        "laws/",
        "horizon/",
        "systems/",
        "systems/controllers/",
        "studies/",
        "figures/",
        "commands/",
    ):
        assert f"drake_constrained/{folder}__init__.py" in names
    # PEP 561: type checkers read the package's own annotations.
    assert "drake_constrained/py.typed" in names
    for model in (REPO / "models").iterdir():
        assert f"drake_constrained/models/{model.name}" in names
    for sim in (REPO / "sims").glob("*.yaml"):
        assert f"drake_constrained/sims/{sim.name}" in names


def _seed_numba_cache(site: Path) -> int:
    """Copy the repository's numba cache files beside the unpacked sources.

    numba (>= 0.59) keys a cached kernel by the sha256 of its source file, not by
    its path or mtime, so a kernel the suite has already compiled from the same
    source loads here instead of compiling again (~50 s of CPU for the case1 run on
    a cold cache); a kernel whose source differs, or one not compiled yet, compiles
    as before. Returns the number of files copied."""
    copied = 0
    for cached in (REPO / "drake_constrained").rglob("__pycache__/*.nb[ic]"):
        target = site / cached.relative_to(REPO)
        if target.parent.parent.is_dir():  # the wheel has the module's folder
            target.parent.mkdir(exist_ok=True)
            shutil.copy2(cached, target)
            copied += 1
    return copied


def test_the_unpacked_wheel_finds_its_own_models_and_runs_a_step(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    _seed_numba_cache(site)
    script = (
        "import drake_constrained.maths.robot as robot\n"
        "from drake_constrained.scenario import load_scenario\n"
        "from drake_constrained.simulation import simulate\n"
        "print(robot.MODELS_DIR)\n"
        "r = simulate(scenario=load_scenario('case1', {'duration': 0.05}))\n"
        "print(r.theta.shape)\n"
    )
    # Run away from the repository so that nothing but the unpacked wheel is importable.
    done = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        check=True,
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "PYTHONNOUSERSITE": "1"},
    )
    models_dir, shape = done.stdout.split("\n")[:2]
    assert Path(models_dir) == site / "drake_constrained" / "models"
    assert shape == "(6, 7)"
