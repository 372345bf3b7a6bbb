"""The pages on a server with API keys, in headless chromium.

The page asks for a key, keeps it in the tab's session storage and sends it as a
bearer header; a key sees only its own jobs and shapes (another key's job is a
not-found page); no key material reaches a URL, a cookie, the HTML or the server's logs.
"""

from __future__ import annotations

import httpx
import pytest
from ui_helpers import KEY, OTHER_KEY, Served, Tab, disk

from graspbandit.client import Client

pytestmark = pytest.mark.slow


def test_key_prompt_then_only_the_keys_own_jobs_and_no_key_material(
    tab: Tab, keyed_server: Served
) -> None:
    url = keyed_server.url
    with Client(url, api_key=KEY) as a, Client(url, api_key=OTHER_KEY) as b:
        shape_a = a.create_shape(**disk(7.5))
        job_a = a.plan(shape=shape_a, generate=6, budget={"samples": 300})
        shape_b = b.create_shape(**disk(8.0))
        job_b = b.plan(shape=shape_b, generate=6, budget={"samples": 300})
    page = tab.page

    page.goto(url + "/ui/")
    page.wait_for_selector("#auth:not([hidden])")
    assert page.is_hidden("#content")
    assert page.get_attribute("#key-input", "type") == "password"
    tab.shot("ui-key-prompt.png")

    page.fill("#key-input", "not-a-key-of-this-server")
    page.click("#key-form button[type=submit]")
    page.wait_for_function(
        "() => document.querySelector('#key-error').textContent.includes('not accepted')"
    )
    assert page.is_visible("#auth")

    page.fill("#key-input", KEY)
    page.click("#key-form button[type=submit]")
    page.wait_for_selector(f"#jobs tr[data-job='{job_a.id}']")
    page.wait_for_selector(f"#shapes tr[data-shape='{shape_a.id}']")
    jobs = page.eval_on_selector_all("#jobs tbody tr", "rs => rs.map(r => r.dataset.job)")
    shapes = page.eval_on_selector_all("#shapes tbody tr", "rs => rs.map(r => r.dataset.shape)")
    # Exactly the key's own (other tests may use the same key on this server).
    with Client(url, api_key=KEY) as a:
        assert jobs == [j.id for j in a.list_jobs(limit=50).items]
    own = httpx.get(f"{url}/v1/shapes", headers={"Authorization": f"Bearer {KEY}"}).json()
    assert shapes == [s["id"] for s in own["items"]]
    assert job_a.id in jobs and shape_a.id in shapes
    assert job_b.id not in jobs and shape_b.id not in shapes
    page.wait_for_selector("#state-sampler")  # /metrics needs the key too: it was sent

    # The key stays for the tab's session: a reload does not ask again.
    page.reload()
    page.wait_for_selector(f"#jobs tr[data-job='{job_a.id}']")
    assert page.is_hidden("#auth")

    # Another key's job and shape, and an unknown job: not found, nothing of them shown.
    page.goto(f"{url}/ui/jobs/{job_b.id}")
    page.wait_for_selector("#not-found")
    assert page.text_content("#not-found") == "Job not found"
    assert "this API key" in (page.text_content("#error") or "")
    assert page.locator("#grasps g.grasp").count() == 0
    tab.shot("ui-not-found.png")
    page.goto(f"{url}/ui/shapes/{shape_b.id}")
    page.wait_for_selector("#not-found")
    assert page.text_content("#not-found") == "Shape not found"
    page.goto(f"{url}/ui/jobs/job_0000000000000000")
    page.wait_for_selector("#not-found")

    # Its own job's page works with the key.
    page.goto(f"{url}/ui/jobs/{job_a.id}")
    page.wait_for_selector("#final:not([hidden])")
    assert int(page.get_attribute("#final-best-index", "data-index") or -1) == job_a.best.index

    # No key material in the HTML, any URL, cookies, local storage or the server's logs.
    assert KEY not in page.content()
    assert tab.urls and not [u for u in tab.urls if KEY in u]
    assert page.context.cookies() == []
    assert page.evaluate("() => localStorage.length") == 0
    lines = keyed_server.logs.lines
    assert any(f"/v1/jobs/{job_a.id}" in line for line in lines)  # the capture sees requests
    assert not [line for line in lines if KEY in line or OTHER_KEY in line]

    # Forgetting the key asks again.
    page.click("#forget-key")
    page.wait_for_selector("#auth:not([hidden])")
