"""Helpers of the browser tests: real uvicorn servers (local sampler), the keys, a browser tab
with what it fetched, and small request bodies. The fixtures are in ``conftest.py``."""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from graspbandit.client import Client, ShapeOut, observations_from_mask, random_grasps
from graspbandit.service.cli import background_server
from graspbandit.service.settings import Settings

REPO = Path(__file__).resolve().parents[2]
IMG = REPO / "docs" / "img"
CHROMIUM = Path(os.environ.get("GRASPBANDIT_CHROMIUM", "/usr/bin/chromium"))
VIEWPORT = {"width": 1280, "height": 800}
KEY = "ui-key-alice-5f1c0e2b9a"
OTHER_KEY = "ui-key-bob-77d3a41c08"
LOGGERS = ("uvicorn", "uvicorn.access", "uvicorn.error", "graspbandit", "fastapi")
OBJECT = "tape_roll"  # a bundled object with an occluded side: sampled outlines spread there


def server_settings(db: Path, **overrides: Any) -> Settings:
    base: dict[str, Any] = {
        "db": str(db),
        "sampler": "local",
        "ray_address": None,
        "api_keys": [],
        "api_key_hashes": [],
        "snapshot_interval_s": 0.1,
        "local_threads": 1,
    }
    base.update(overrides)
    return Settings(**base)


class LogCapture(logging.Handler):
    """Every record of the server's loggers, formatted (to look for key material)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.setFormatter(logging.Formatter("%(name)s %(levelname)s %(message)s %(args)s"))
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(self.format(record))


@dataclass
class Served:
    url: str
    logs: LogCapture
    keys: tuple[str, ...] = ()

    def client(self, key: str | None = None) -> Client:
        return Client(self.url, api_key=key)


@contextlib.contextmanager
def serve(db: Path, keys: tuple[str, ...] = ()) -> Iterator[Served]:
    """uvicorn in a thread on a free loopback port, with access logs captured at INFO."""
    capture = LogCapture()
    with background_server(server_settings(db, api_keys=list(keys))) as url:
        saved = {}
        for name in LOGGERS:
            logger = logging.getLogger(name)
            saved[name] = logger.level
            logger.setLevel(logging.DEBUG)  # uvicorn set warning: see every access line
            logger.addHandler(capture)
        try:
            with Client(url, api_key=keys[0] if keys else None) as c:
                for _ in range(600):
                    if c.ready().ready:
                        break
                    time.sleep(0.05)
            yield Served(url, capture, keys)
        finally:
            for name in LOGGERS:
                logging.getLogger(name).removeHandler(capture)
                logging.getLogger(name).setLevel(saved[name])


def grasps_for(shape: ShapeOut, count: int, seed: int = 0) -> list[Any]:
    return random_grasps(shape.center_of_mass, shape.torque_scale, count, seed)


@dataclass
class Tab:
    """One page in a fresh browser context, with what it tried to fetch from elsewhere."""

    page: Any
    offsite: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    urls: list[str] = field(default_factory=list)

    def shot(self, name: str) -> Path:
        """A 1280×800 screenshot into docs/img/ (the test run writes the docs' pictures)."""
        IMG.mkdir(parents=True, exist_ok=True)
        path = IMG / name
        self.page.screenshot(path=str(path), full_page=False)
        return path


GP = {"variance": 5e-6, "lengthscale": 0.045, "noise_floor": 1e-6}


def disk(cx: float) -> dict[str, Any]:
    """A 16x16 disk of radius 5 cells centred at column ``cx``, with its ``gp`` given in full."""
    yy, xx = np.mgrid[0:16, 0:16]
    obs = observations_from_mask((xx - cx) ** 2 + (yy - 7.5) ** 2 < 25, 0.01, noise=1e-6)
    return {"observations": obs, "gp": GP}
