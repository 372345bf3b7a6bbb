"""The import rules of docs/architecture.md, checked on the source tree.

Every ``import graspbandit.X`` or ``from graspbandit.X import ...`` anywhere in a
module (functions included) counts; relative imports are resolved against the
module's package. A rule broken here is a room leaking into another.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Folder on disk -> the import package it maps to (pyproject.toml's package-dir).
ROOMS = {
    "api": "graspbandit.api",
    "workers": "graspbandit.workers",
    "service": "graspbandit.service",
    "client": "graspbandit.client",
}
# Room -> the rooms it may import besides itself.
ALLOWED = {
    "graspbandit.api": set(),
    "graspbandit.workers": set(),
    "graspbandit.client": {"graspbandit.api"},
    "graspbandit.service": {"graspbandit.api", "graspbandit.workers"},
}
# The one composition root: `graspbandit demo` drives the service through the client.
EXCEPTIONS = {("service/cli.py", "graspbandit.client")}


def _room(name: str) -> str | None:
    for room in ALLOWED:
        if name == room or name.startswith(room + "."):
            return room
    return None


def _imports(path: Path, package: str) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
    return out


def _modules() -> list[tuple[Path, str]]:
    """Each source file with the package it belongs to (``a/b.py`` and ``a/__init__.py``: ``a``)."""
    mods = []
    for folder, package in ROOMS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            sub = path.relative_to(ROOT / folder).parts[:-1]
            mods.append((path, ".".join([package, *sub])))
    return mods


def test_every_room_exists() -> None:
    for folder in ROOMS:
        assert (ROOT / folder / "__init__.py").is_file(), folder


@pytest.mark.parametrize("room", sorted(ALLOWED))
def test_a_room_imports_only_what_it_may(room: str) -> None:
    broken = []
    for path, package in _modules():
        if _room(package) != room:
            continue
        rel = str(path.relative_to(ROOT))
        for line, name in _imports(path, package):
            target = _room(name)
            if target is None or target == room or target in ALLOWED[room]:
                continue
            if (rel, target) in EXCEPTIONS:
                continue
            broken.append(f"{rel}:{line} imports {name}")
    assert not broken, "\n".join(broken)


def test_the_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    bad = tmp_path / "m.py"
    bad.write_text("def f():\n    from graspbandit.service.jobs import JobManager\n")
    assert _imports(bad, "graspbandit.workers") == [(2, "graspbandit.service.jobs")]
    rel = tmp_path / "r.py"
    rel.write_text("from ...service import jobs\n")
    assert _room(_imports(rel, "graspbandit.workers.pool")[0][1]) == "graspbandit.service"


MAX_MODULE_LINES = 700


def test_no_module_is_a_grab_bag() -> None:
    """Modules stay small and named for what they hold (docs/architecture.md): none of
    the package's modules, benchmarks included, is over MAX_MODULE_LINES lines."""
    folders = [*ROOMS, "bench"]
    long = {
        str(p.relative_to(ROOT)): n
        for folder in folders
        for p in (ROOT / folder).rglob("*.py")
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f"over {MAX_MODULE_LINES} lines: {long}"
