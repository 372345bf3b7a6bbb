"""``graspbandit.client`` needs only numpy, pydantic and httpx."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import graspbandit.api
import graspbandit.client

SCRIPT = """
import sys
for name in ("scipy", "ray", "fastapi", "matplotlib", "sklearn", "starlette", "uvicorn",
             "pydantic_settings"):
    sys.modules[name] = None  # any import of these now raises ImportError
import numpy as np
import graspbandit.api as api
ours = sorted(m for m in sys.modules if m.startswith("graspbandit."))
assert ours == ["graspbandit.api", "graspbandit.api.grasps", "graspbandit.api.models"], ours
assert api.random_grasps([0.06, 0.06], 0.04, 5, 1).shape == (5, 2, 2, 2)
import graspbandit.client as gb
from graspbandit.api.models import JobOut
assert JobOut is api.JobOut and gb.JobOut is api.JobOut
yy, xx = np.mgrid[0:12, 0:12]
grid = gb.observations_from_mask((xx - 5.5) ** 2 + (yy - 5.5) ** 2 < 16, 0.01)
t = np.linspace(0, 2 * np.pi, 20, endpoint=False)
points = gb.observations_from_points(np.c_[np.cos(t), np.sin(t)])
grasps = gb.random_grasps([0.06, 0.06], 0.04, 5, seed=1)
job = gb.build_job(shape=grid, grasps=grasps, budget={"samples": 100})
with gb.Client("http://127.0.0.1:9"):
    pass
banned = [m for m in sys.modules if m.split(".")[0] in {"scipy", "ray", "fastapi", "matplotlib",
          "sklearn"} and sys.modules[m] is not None]
loaded = [m for m in sys.modules if m.startswith(("graspbandit.workers", "graspbandit.service"))]
assert not banned and not loaded, (banned, loaded)
print("ok", len(points.points), job.num_grasps)
"""


def test_client_imports_and_works_without_the_server_stack() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("ok 60 5")


def _imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names.append(node.module or "")
    return names


def test_the_wire_models_import_nothing_else_of_graspbandit() -> None:
    folder = Path(graspbandit.api.__file__).parent
    assert sorted(p.name for p in folder.glob("*.py")) == ["__init__.py", "grasps.py", "models.py"]
    for path in folder.glob("*.py"):
        for name in _imports(path):
            top = name.split(".")[0]
            assert top in sys.stdlib_module_names | {"numpy", "pydantic"} or (
                name.startswith("graspbandit.api")
            ), f"{path.name} imports {name}"


def test_no_client_module_imports_the_core_or_the_service() -> None:
    folder = Path(graspbandit.client.__file__).parent
    for path in folder.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            for name in names:
                assert not name.startswith(("graspbandit.workers", "graspbandit.service")), (
                    f"{path.name} imports {name}"
                )
