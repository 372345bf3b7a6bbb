"""/docs and /redoc render in headless chromium with every off-machine request blocked."""

from __future__ import annotations

import httpx
import pytest
from ui_helpers import Served, Tab

pytestmark = pytest.mark.slow


def _operations(url: str) -> list[tuple[str, str]]:
    doc = httpx.get(url + "/openapi.json").json()
    return [(m.upper(), p) for p, item in doc["paths"].items() for m in item]


def test_swagger_ui_renders_every_operation_without_internet(tab: Tab, open_server: Served) -> None:
    page = tab.page
    html = httpx.get(open_server.url + "/docs").text
    assert "cdn" not in html.lower() and "https://" not in html
    page.goto(open_server.url + "/docs")
    page.wait_for_selector(".opblock")
    ops = _operations(open_server.url)
    shown = page.eval_on_selector_all(
        ".opblock",
        "bs => bs.map(b => [b.querySelector('.opblock-summary-method').textContent,"
        " b.querySelector('.opblock-summary-path').dataset.path])",
    )
    assert sorted(map(tuple, shown)) == sorted(ops)
    assert page.locator(".opblock-summary-path[data-path='/v1/plan']").count() == 1
    tab.shot("docs-swagger.png")


def test_redoc_renders_the_operations_without_internet(tab: Tab, open_server: Served) -> None:
    page = tab.page
    page.goto(open_server.url + "/redoc")
    page.wait_for_selector("[data-section-id='operation/plan']", timeout=60_000)
    ids = page.eval_on_selector_all(
        "[data-section-id^='operation/']", "es => es.map(e => e.dataset.sectionId)"
    )
    doc = httpx.get(open_server.url + "/openapi.json").json()
    expected = {
        f"operation/{op['operationId']}" for item in doc["paths"].values() for op in item.values()
    }
    assert set(ids) == expected
