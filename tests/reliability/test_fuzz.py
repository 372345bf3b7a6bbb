"""Malformed and oversized requests while a robot plans: every answer a 4xx ErrorBody."""

from __future__ import annotations

import asyncio
import threading

import fuzz
import httpx
import pytest
from loadlib import KEYS, Server, auth, check_jobs, run_fleet

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def test_fuzz_at_load_gets_only_error_bodies(local_server: Server) -> None:
    shape_id = local_server.create_shapes()
    box = {}
    t = threading.Thread(
        target=lambda: box.setdefault(
            "res", asyncio.run(run_fleet(local_server.url, shape_id, 1, 6.0))
        )
    )
    t.start()
    # Every case once.
    n = len(fuzz.cases(shape_id, KEYS[-1]))
    res = asyncio.run(
        fuzz.run_fuzz(local_server.url, shape_id, KEYS[-1], 30.0, max_requests=n, concurrency=1)
    )
    t.join(120)
    unexpected = list(res.unexpected)
    resets = list(res.resets)
    assert res.fivexx == 0, res.summary()
    assert unexpected == [], unexpected
    assert resets == [], resets
    status, _ = fuzz.bad_content_length(local_server.port, KEYS[-1])
    assert status == 400
    robot = box["res"]
    assert robot.error_count == 0 and robot.served > 0
    chk = check_jobs(local_server.url, dict(robot.job_keys))
    assert chk["by_status"] == {"done": robot.served}


def test_oversized_body_gets_its_413(local_server: Server) -> None:
    # An async client still sending the body used to get a reset (fixed in d697710).
    body = b'{"shape": {"id": "' + b"x" * (9 * 2**20) + b'"}}'

    async def send() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=local_server.url, timeout=30) as c:
            return [
                await c.post(
                    "/v1/plan",
                    content=body,
                    headers={**auth(KEYS[0]), "Content-Type": "application/json"},
                )
                for _ in range(3)
            ]

    for r in asyncio.run(send()):
        assert r.status_code == 413
        assert r.json()["code"] == "limit_exceeded"
