"""Fixtures of the browser tests: real uvicorn servers (local sampler) and headless chromium.

The browser is Debian's ``chromium`` (``.ci/run`` installs it when missing) driven by
Playwright with ``executable_path``; Playwright's own browser download is never used.
A missing chromium fails the tests with the command that installs it: nothing is
skipped. Every page runs with all off-machine requests blocked and recorded, so each
test also proves that the pages fetch nothing from outside.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from graspbandit.client import Client, ShapeOut, random_grasps
from graspbandit.service.cli import background_server
from graspbandit.service.settings import Settings
from graspbandit.workers.objects import make_object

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


@pytest.fixture(scope="session")
def open_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """A server without keys (loopback): the pages just work."""
    with serve(tmp_path_factory.mktemp("ui-open") / "jobs.db") as served:
        yield served


@pytest.fixture(scope="session")
def keyed_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """A server with two API keys."""
    with serve(tmp_path_factory.mktemp("ui-keys") / "jobs.db", (KEY, OTHER_KEY)) as served:
        yield served


@pytest.fixture(scope="session")
def tape_roll() -> Any:
    return make_object(OBJECT, 25, seed=0)


@pytest.fixture(scope="session")
def open_shape(open_server: Served, tape_roll: Any) -> ShapeOut:
    """The bundled object fitted on the open server (once per session)."""
    with open_server.client() as c:
        return c.create_shape(tape_roll.observations)


def grasps_for(shape: ShapeOut, count: int, seed: int = 0) -> list[Any]:
    return random_grasps(shape.center_of_mass, shape.torque_scale, count, seed)


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        pytest.fail(
            f"the browser tests need Debian's chromium at {CHROMIUM}: run "
            "'apt-get update && apt-get install -y chromium' (.ci/run does it), or set "
            "GRASPBANDIT_CHROMIUM to a chromium binary",
            pytrace=False,
        )
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        try:
            yield b
        finally:
            b.close()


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


@pytest.fixture
def tab(browser: Any) -> Iterator[Tab]:
    context = browser.new_context(viewport=VIEWPORT, device_scale_factor=1)
    page = context.new_page()
    page.set_default_timeout(30_000)
    t = Tab(page)

    def route(r: Any) -> None:
        url = r.request.url
        t.urls.append(url)
        host = urlsplit(url).hostname
        if url.startswith(("data:", "blob:")) or host in ("127.0.0.1", "localhost"):
            r.continue_()
        else:
            t.offsite.append(url)
            r.abort()

    context.route("**/*", route)
    page.on("pageerror", lambda exc: t.errors.append(str(exc)))
    try:
        yield t
    finally:
        context.close()
    assert not t.offsite, f"the page tried to fetch from outside: {t.offsite}"
    assert not t.errors, f"JavaScript errors on the page: {t.errors}"
