"""/ui/ and /ui/shapes/{id} in headless chromium: the jobs, the shapes, the service's state."""

from __future__ import annotations

import httpx
import pytest
from ui_helpers import Served, Tab, grasps_for

from graspbandit.client import ShapeOut

pytestmark = pytest.mark.slow


def _metric(text: str, name: str) -> float:
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[1])
    raise AssertionError(f"{name} not in /metrics")


def test_root_redirects_to_the_ui(open_server: Served) -> None:
    r = httpx.get(open_server.url + "/", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/ui/"
    page = httpx.get(open_server.url + "/ui/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "script-src 'self'" in page.headers["content-security-policy"]


def test_index_lists_jobs_newest_first_shapes_and_the_service_state(
    tab: Tab, open_server: Served, open_shape: ShapeOut
) -> None:
    with open_server.client() as c:
        first = c.plan(
            shape=open_shape, grasps=grasps_for(open_shape, 8, 2), budget={"samples": 300}
        )
        second = c.plan(
            shape=open_shape, grasps=grasps_for(open_shape, 8, 3), budget={"samples": 300}
        )
        page = tab.page
        page.goto(open_server.url + "/ui/")
        page.wait_for_selector(f"#jobs tr[data-job='{second.id}']")
        ids = page.eval_on_selector_all("#jobs tbody tr", "rs => rs.map(r => r.dataset.job)")
        listed = [j.id for j in c.list_jobs(limit=50).items]
        assert ids == listed  # the API's order: newest first
        assert ids.index(second.id) < ids.index(first.id)
        row = page.locator(f"#jobs tr[data-job='{second.id}'] td")
        assert row.nth(1).text_content() == "done"
        assert row.nth(3).text_content() == f"{second.samples:,}"
        assert row.nth(4).text_content() == f"{second.best.mean:.4f} (#{second.best.index})"
        assert row.nth(5).text_content() == second.stop_reason
        # Real links to the job's and the shape's pages.
        assert page.get_attribute(f"#jobs tr[data-job='{second.id}'] a", "href") == (
            f"/ui/jobs/{second.id}"
        )
        page.wait_for_selector(f"#shapes tr[data-shape='{open_shape.id}']")

        # The service's state: the same numbers as /readyz and /metrics.
        page.wait_for_selector("#state-sampler")
        ready = c.ready()
        metrics = c.metrics()
        assert page.text_content("#state-sampler") == "local" == ready.sampler
        assert page.text_content("#state-pool-size") == str(ready.pool_size)
        assert _metric(metrics, "graspbandit_pool_size") == ready.pool_size
        page.wait_for_function(
            "n => document.querySelector('#state-submitted').textContent === String(n)",
            arg=int(_metric(c.metrics(), "graspbandit_jobs_submitted_total")),
        )
        assert page.text_content("#state-running") == "0"
        assert page.text_content("#state-queued") == "0"
        assert page.text_content("#state-rejected-late") == str(
            int(_metric(metrics, "graspbandit_jobs_rejected_late_total"))
        )
        assert "not measured" in (page.text_content("#state-utilisation") or "")
        page.click(f"#jobs tr[data-job='{second.id}'] a")
        page.wait_for_url(f"**/ui/jobs/{second.id}")
        page.wait_for_selector("#final:not([hidden])")
        page.go_back()
        page.wait_for_selector(f"#jobs tr[data-job='{second.id}']")
        tab.shot("ui-index.png")


def test_shape_page_shows_the_gpis_its_fit_and_its_jobs(
    tab: Tab, open_server: Served, open_shape: ShapeOut
) -> None:
    with open_server.client() as c:
        out = c.plan(shape=open_shape, grasps=grasps_for(open_shape, 8, 4), budget={"samples": 300})
    page = tab.page
    page.goto(f"{open_server.url}/ui/shapes/{open_shape.id}")
    page.wait_for_selector("#mean-outline")
    assert page.locator("#sampled-outlines path").count() == 12
    facts = dict(
        zip(
            page.eval_on_selector_all("#params dt", "e => e.map(x => x.textContent)"),
            page.eval_on_selector_all("#params dd", "e => e.map(x => x.textContent)"),
            strict=True,
        )
    )
    gp = open_shape.gp
    assert facts["lengthscale l"] == f"{gp.lengthscale:.4f} m"
    assert facts["signal variance s2"].startswith(f"{gp.variance:.3e}".replace("e-0", "e-"))
    assert facts["training points"] == f"{open_shape.training_points:,}"
    assert facts["torque scale ρ"] == f"{open_shape.torque_scale:.4f} m"
    page.wait_for_selector(f"#shape-jobs tr[data-job='{out.id}']")
    tab.shot("ui-shape.png")
