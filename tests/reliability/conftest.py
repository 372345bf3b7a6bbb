"""Fixtures of the reliability drills: the bench/load tools, a real server on loopback."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

LOAD = Path(__file__).resolve().parents[2] / "bench" / "load"
sys.path.insert(0, str(LOAD))

from loadlib import Server  # noqa: E402


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    return tmp_path


@pytest.fixture
def local_server(tmp_path: Path) -> Iterator[Server]:
    """``graspbandit serve --sampler local`` on a free port, defaults, 32 keys."""
    with Server(tmp_path / "store.db", tmp_path / "server.log", sampler="local") as s:
        yield s


@pytest.fixture
def no_ray_driver_here() -> None:
    """Skip a drill whose server starts its own Ray while this pytest process is a Ray driver.

    Known issue (docs/reliability.md): after tests/ray has started its session
    cluster in this process, a `graspbandit serve --sampler ray` subprocess does
    not become ready within 180 s; run alone (`pytest tests/reliability`) the
    drill passes. Kept visible as a skip with this reason until it is fixed.
    """
    import sys

    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        pytest.skip("a Ray driver is running in this pytest process (tests/ray); "
                    "run tests/reliability on its own for this drill")
