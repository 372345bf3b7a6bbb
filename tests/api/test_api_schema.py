"""Schemathesis over /openapi.json: generated requests to every operation, never a 5xx.

The server runs in a thread on a free loopback port with tight limits, so the
jobs and fits that random valid bodies start stay cheap.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import schemathesis
import uvicorn
from api_helpers import KEY, free_port, settings
from hypothesis import HealthCheck
from hypothesis import settings as hsettings
from schemathesis.checks import not_a_server_error
from schemathesis.generation import GenerationMode

from graspbandit.service.app import create_app

pytestmark = pytest.mark.slow

SEEN: collections.Counter[int] = collections.Counter()


def _serve(tmp: Path) -> Iterator[str]:
    s = settings(
        tmp,
        api_keys=[KEY],
        max_grid_cells=64,
        max_training_points=64,
        max_grasps=8,
        max_line_points=60,
        max_budget_samples=2000,
        max_deadline_s=0.3,
        default_deadline_s=0.3,
        max_running_jobs=2,
        max_queued_jobs=4,
        max_image_cells=16,
    )
    port = free_port()
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(s), host="127.0.0.1", port=port, log_level="warning", lifespan="on"
        )
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    for _ in range(200):
        try:
            if httpx.get(f"{url}/healthz").status_code == 200:
                break
        except httpx.TransportError:
            time.sleep(0.05)
    yield url
    server.should_exit = True
    thread.join(10)


@pytest.fixture(scope="module")
def base_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    yield from _serve(tmp_path_factory.mktemp("schema"))


schema = schemathesis.pytest.from_fixture("api_schema")


@pytest.fixture(scope="module")
def api_schema(base_url: str):
    loaded = schemathesis.openapi.from_url(f"{base_url}/openapi.json")
    # Valid and invalid requests alike: bad input must be a 4xx, never a 5xx.
    loaded.config.generation.update(modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
    return loaded


@schema.parametrize()
@hsettings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.filter_too_much,
        HealthCheck.function_scoped_fixture,
    ],
)
def test_no_server_errors(case, base_url: str) -> None:
    headers = {"Authorization": f"Bearer {KEY}"}
    response = case.call_and_validate(
        base_url=base_url, headers=headers, checks=[not_a_server_error], timeout=30
    )
    SEEN[response.status_code] += 1


def test_both_accepted_and_rejected_requests_were_sent() -> None:
    assert sum(SEEN.values()) >= 50, SEEN
    assert any(200 <= s < 300 for s in SEEN) and any(400 <= s < 500 for s in SEEN), SEEN
