"""Every package folder is listed in pyproject.toml, so a non-editable install ships it."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_is_listed_for_installation() -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    found = set()
    for name, folder in config["package-dir"].items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            found.add(".".join([name, *rel.parts]))
    assert found == listed


def test_the_wire_models_are_a_package_of_their_own() -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert config["package-dir"]["graspbandit.api"] == "api"
    assert "graspbandit.api" in config["packages"]


@pytest.mark.slow
def test_the_wheel_ships_the_api_package(tmp_path: Path) -> None:
    # A real (non-editable) build, of a copy so that no build/ lands in the checkout:
    # the bare install must carry graspbandit.api.
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    src = tmp_path / "src"
    for name in ("pyproject.toml", "README.md"):
        src.mkdir(exist_ok=True)
        shutil.copy(ROOT / name, src / name)
    for folder in set(config["package-dir"].values()):
        shutil.copytree(ROOT / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__"))
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("graspbandit-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for module in ("__init__", "models", "grasps"):
        assert f"graspbandit/api/{module}.py" in names
    # The operator pages are put together from templates at run time: they, the styles and
    # the scripts must ship too.
    ui = ROOT / "service" / "ui"
    shipped = [*ui.glob("templates/*.html"), *ui.glob("static/*.js"), *ui.glob("static/*.css")]
    assert len(shipped) >= 4 + 6 + 1
    for path in shipped:
        assert f"graspbandit/service/ui/{path.relative_to(ui).as_posix()}" in names
