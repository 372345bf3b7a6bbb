"""The cluster-wide cap (``max_cluster_jobs``) on the embedded SQLite store, in-process.

One process over SQLite is a cluster of one: the cap counts the store's active
jobs, answers 503 ``saturated`` naming the limit, and reopens when a job stops.
The two-replica cases on PostgreSQL are in ``tests/store/test_cluster_admission_api.py``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "api"))

from api_helpers import job_body, serve, settings, shape_body, wait_for

from graspbandit.service import admission
from graspbandit.service.faults import Saturated
from graspbandit.service.settings import Settings


def _gauge(text: str, name: str, scope: str) -> float:
    m = re.search(rf'^{name}{{scope="{scope}"}} (\S+)$', text, re.M)
    assert m, f"{name}{{scope={scope}}} missing from /metrics"
    return float(m.group(1))


def test_the_refusal_names_the_cluster_limit() -> None:
    fault = admission.cluster_full(Settings(db=":memory:", retry_after_s=4), 12, 12)
    assert isinstance(fault, Saturated) and fault.code == "saturated"
    assert fault.retry_after == 4
    assert "max_cluster_jobs is 12" in fault.message and "12 jobs" in fault.message


def test_the_setting_defaults_to_no_cap_and_reads_its_env(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert Settings(db=":memory:").max_cluster_jobs == 0
    monkeypatch.setenv("GRASPBANDIT_MAX_CLUSTER_JOBS", "24")
    assert Settings(db=":memory:").max_cluster_jobs == 24


async def test_the_cap_refuses_at_the_limit_and_reopens_when_a_job_stops(tmp_path: Path) -> None:
    # The replica's own room (2 running + 8 queued) is larger: the cluster cap answers.
    s = settings(
        tmp_path,
        max_cluster_jobs=2,
        max_running_jobs=2,
        max_queued_jobs=8,
        admission_max_wait=0,
        retry_after_s=3,
    )
    async with serve(s) as api:
        sid = (await api.post("/v1/shapes", json=shape_body())).json()["id"]
        long = job_body({"id": sid}, budget={"deadline_s": 300})
        a = (await api.post("/v1/jobs", json=long)).json()
        b = (await api.post("/v1/jobs", json=long)).json()
        r = await api.post("/v1/jobs", json=long)
        assert r.status_code == 503, r.text
        assert r.json()["code"] == "saturated" and "max_cluster_jobs" in r.json()["message"]
        assert r.headers["retry-after"] == "3"
        metrics = (await api.get("/metrics")).text
        assert _gauge(metrics, "graspbandit_active_jobs", "cluster") == 2
        assert _gauge(metrics, "graspbandit_active_jobs", "replica") == 2
        assert _gauge(metrics, "graspbandit_active_jobs_limit", "cluster") == 2
        assert _gauge(metrics, "graspbandit_active_jobs_limit", "replica") == 10
        await api.delete(f"/v1/jobs/{a['id']}")
        c = await api.post("/v1/jobs", json=job_body({"id": sid}, budget={"samples": 300}))
        assert c.status_code == 202, c.text
        assert (await wait_for(api, c.json()["id"]))["status"] == "done"
        assert (await api.post("/v1/jobs", json=long)).status_code == 202  # c's place is free
        assert (await api.post("/v1/jobs", json=long)).status_code == 503
        for job in (await api.get("/v1/jobs", params={"status": "queued"})).json()["items"]:
            await api.delete(f"/v1/jobs/{job['id']}")
        await api.delete(f"/v1/jobs/{b['id']}")
