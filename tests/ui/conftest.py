"""Fixtures of the browser tests: real uvicorn servers (local sampler) and headless chromium.

The browser is Debian's ``chromium`` (``.ci/run`` installs it when missing) driven by
Playwright with ``executable_path``; Playwright's own browser download is never used.
A missing chromium fails the tests with the command that installs it: nothing is
skipped. Every page runs with all off-machine requests blocked and recorded, so each
test also proves that the pages fetch nothing from outside.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import pytest
from ui_helpers import CHROMIUM, KEY, OBJECT, OTHER_KEY, VIEWPORT, Served, Tab, serve

from graspbandit.client import ShapeOut
from graspbandit.workers.objects import make_object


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


# Per module, not per session: Playwright's sync API keeps an event loop running in this
# thread while it is started, and async tests that run after it (pytest-asyncio) would
# find that loop and fail.
@pytest.fixture(scope="module")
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
