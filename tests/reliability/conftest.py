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
