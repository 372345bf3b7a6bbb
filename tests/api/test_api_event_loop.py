"""No store call on the event loop: a slow store read must not hold up ``/healthz``.

Every SQLite access a request makes goes through the app's ``StoreThread``;
a store whose reads sleep 1 s shows it: requests that read it wait, while
``/healthz`` (and everything else on the loop) keeps answering.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
from api_helpers import serve, settings

SLOW_S = 1.0


def _slowed(fn: Any) -> Any:
    def slow(*args: Any, **kwargs: Any) -> Any:
        time.sleep(SLOW_S)  # blocks whichever thread runs it
        return fn(*args, **kwargs)

    return slow


async def _healthz_during(
    api: httpx.AsyncClient, slow_call: Any
) -> tuple[list[float], httpx.Response]:
    """Latencies of ``/healthz`` while ``slow_call`` runs, and its response."""
    slow = asyncio.create_task(slow_call)
    await asyncio.sleep(0.1)  # the slow read is in progress now
    latencies = []
    for _ in range(5):
        t0 = time.perf_counter()
        r = await api.get("/healthz")
        latencies.append(time.perf_counter() - t0)
        assert r.status_code == 200, r.text
        assert not slow.done(), "the slow store call ended before /healthz was asked"
        await asyncio.sleep(0.05)
    return latencies, await slow


@pytest.mark.parametrize(
    ("method", "path", "status"),
    [("list_jobs", "/v1/jobs", 200), ("get_job", "/v1/jobs/job_missing", 404)],
)
async def test_healthz_answers_while_a_store_read_is_slow(
    tmp_path: Path, method: str, path: str, status: int
) -> None:
    async with serve(settings(tmp_path)) as api:
        store = api.app.state.store  # type: ignore[attr-defined]
        setattr(store, method, _slowed(getattr(store, method)))
        t0 = time.perf_counter()
        latencies, r = await _healthz_during(api, api.get(path))
        assert r.status_code == status, r.text
        # The read really was slow (it ran), and /healthz did not wait for it.
        assert time.perf_counter() - t0 >= SLOW_S
        assert statistics.median(latencies) < 0.05, latencies
