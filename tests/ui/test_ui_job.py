"""/ui/jobs/{id} in headless chromium, against a real server running a real job.

It draws the object and every grasp plan, updates while the job runs (the samples
count grows), and ends with the same best grasp as ``GET /v1/jobs/{id}``.
"""

from __future__ import annotations

import time
from typing import Any

import httpx
import numpy as np
import pytest
from ui_helpers import Served, Tab, grasps_for

from graspbandit.client import ShapeOut

GRASPS = 40

pytestmark = pytest.mark.slow


def _samples_and_status(tab: Tab) -> tuple[int, str]:
    return tab.page.evaluate(
        "() => [Number(document.querySelector('#job-samples').dataset.value || -1),"
        " document.querySelector('#job-status').textContent]"
    )


def test_job_page_draws_updates_and_ends_with_the_api_answer(
    tab: Tab, open_server: Served, open_shape: ShapeOut, tape_roll: Any
) -> None:
    page = tab.page
    with open_server.client() as c:
        # Successive elimination drops arms from the active set: the page must fade them.
        # Wide intervals (z = 8) keep the leading arms in the race until the deadline.
        job = c.submit(
            shape=open_shape,
            grasps=grasps_for(open_shape, GRASPS),
            policy="successive_elimination",
            policy_params={"z": 8.0},
            budget={"deadline_s": 8.0},
        )
        page.goto(f"{open_server.url}/ui/jobs/{job.id}")

        # The object: mean outline, sampled outlines, centre of mass, unobserved cells.
        page.wait_for_selector("#mean-outline")
        assert len(page.get_attribute("#mean-outline", "d") or "") > 100
        assert page.locator("#sampled-outlines path").count() == 12
        assert page.locator("#center-of-mass line").count() == 2
        unobserved = int((~np.asarray(tape_roll.observations.observed)).sum())
        assert unobserved > 0
        assert page.locator("#unobserved rect").count() == unobserved
        # Every grasp plan, once the arms arrive.
        page.wait_for_function(
            f"() => document.querySelectorAll('#grasps g.grasp').length === {GRASPS}"
        )

        # Live: the samples count grows while the status still says running.
        seen: list[int] = []
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            samples, status = _samples_and_status(tab)
            if status == "running" and samples > 0 and (not seen or samples > seen[-1]):
                seen.append(samples)
                if len(seen) == 3:
                    tab.shot("ui-job-running.png")
            if status in ("done", "failed", "cancelled") or len(seen) >= 4:
                break
            time.sleep(0.3)
        assert len(seen) >= 3, f"the page did not update while the job ran: {seen}"
        assert seen == sorted(seen)

        # The end: the final answer, the same best grasp as the API.
        page.wait_for_selector("#final:not([hidden])", timeout=60_000)
        page.wait_for_selector("body[data-state=final]")  # the arms re-read after the end
        final = c.get_job(job.id)
        assert final.status == "done" and final.best is not None
        best = final.best
        assert int(page.get_attribute("#final-best-index", "data-index") or -1) == best.index
        assert page.text_content("#final-best-mean") == f"{best.mean:.4f}"
        assert page.text_content("#final-best-ci") == f"[{best.ci[0]:.4f}, {best.ci[1]:.4f}]"
        assert page.text_content("#final-stop") == final.stop_reason
        samples, status = _samples_and_status(tab)
        assert (samples, status) == (final.samples, "done")
        # P(force closure) of the best grasp, shown whenever the server's arm JSON has it.
        raw_best = httpx.get(f"{open_server.url}/v1/jobs/{job.id}").json()["best"]
        shown = page.locator("#final-best-pfc")
        if "p_force_closure" in raw_best:
            assert shown.text_content() == f"{100 * raw_best['p_force_closure']:.1f} %"
        else:
            assert shown.count() == 0
        # The best grasp is highlighted and labelled with its number.
        page.wait_for_function(
            f"() => document.querySelector('#grasps g.best')?.dataset.index === '{best.index}'"
        )
        assert page.text_content("#grasps g.best text") == f"#{best.index}"
        # The arms the policy eliminated are exactly the faded ones.
        arms = c.get_arms(job.id)
        inactive = sorted(a.index for a in arms.arms if not a.active and a.index != best.index)
        assert inactive, "successive elimination dropped no arm: nothing to fade"
        faded = page.evaluate(
            "() => [...document.querySelectorAll('#grasps g.grasp')]"
            ".filter(g => g.style.opacity !== '1').map(g => Number(g.dataset.index))"
            ".sort((a, b) => a - b)"
        )
        assert faded == inactive
        # The interval plot has one series per top arm (at most five).
        assert page.locator("#intervals g.series").count() == min(5, len(final.top))
        assert page.locator("#pull-bars rect").count() == GRASPS

        # The arms table: every arm, sortable by pulls and by mean.
        rows = page.locator("#arms tbody tr")
        assert rows.count() == GRASPS
        first = rows.first.get_attribute("data-index")
        top_mean = max(arms.arms, key=lambda a: a.mean)
        assert int(first or -1) == top_mean.index  # sorted by mean, descending, at first
        page.click("#arms button[data-sort=pulls]")
        most = max(a.pulls for a in arms.arms)
        assert rows.first.locator("td").nth(4).text_content() == f"{most:,}"
        assert page.get_attribute("#arms th[aria-sort]", "aria-sort") == "descending"
        page.click("#arms button[data-sort=pulls]")
        least = min(a.pulls for a in arms.arms)
        assert rows.first.locator("td").nth(4).text_content() == f"{least:,}"
        page.click("#arms button[data-sort=mean]")
        page.locator("#arms-title").scroll_into_view_if_needed()
        tab.shot("ui-job-arms.png")
        page.evaluate("window.scrollTo(0, 0)")
        tab.shot("ui-job-done.png")


def test_a_finished_job_opens_on_its_final_answer(
    tab: Tab, open_server: Served, open_shape: ShapeOut
) -> None:
    with open_server.client() as c:
        out = c.plan(
            shape=open_shape,
            grasps=grasps_for(open_shape, 10, 1),
            budget={"samples": 500},
            friction={"low": 0.3, "high": 0.7},
            pose_uncertainty={"translation_std": 0.002, "rotation_std": 0.05},
            perturbation_draws=4,
        )
    assert out.status == "done" and out.best is not None
    tab.page.goto(f"{open_server.url}/ui/jobs/{out.id}")
    tab.page.wait_for_selector("body[data-state=final]")
    # The job's uncertainty beyond shape and its set-up route, from its resolved settings.
    assert tab.page.text_content("#job-setup") == out.settings["setup"]
    assert tab.page.text_content("#job-uncertainty") == (
        "friction U[0.3, 0.7]; pose σ 2.0 mm, 2.9°; 4 perturbed copies per grasp"
    )
    assert int(tab.page.get_attribute("#final-best-index", "data-index") or -1) == out.best.index
    assert tab.page.text_content("#final-stop") == out.stop_reason
    tab.page.wait_for_function("() => document.querySelectorAll('#grasps g.grasp').length === 10")


def test_unknown_job_page_says_not_found(tab: Tab, open_server: Served) -> None:
    tab.page.goto(f"{open_server.url}/ui/jobs/job_doesnotexist")
    tab.page.wait_for_selector("#not-found")
    assert tab.page.text_content("#not-found") == "Job not found"
    assert "job_doesnotexist" in (tab.page.text_content("#error") or "")
    assert tab.page.is_hidden("#content")
    assert tab.page.title().startswith("Not found")


def test_unknown_shape_page_says_not_found(tab: Tab, open_server: Served) -> None:
    tab.page.goto(f"{open_server.url}/ui/shapes/shp_nothere")
    tab.page.wait_for_selector("#not-found")
    assert tab.page.text_content("#not-found") == "Shape not found"
