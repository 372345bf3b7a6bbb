"""Admission control under load: beyond capacity a robot gets 503 + Retry-After, never a
timeout, a 500 or a reset, and every plan it was served is retrievable afterwards."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from loadlib import Server, check_jobs, run_fleet

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def test_saturated_server_answers_503_with_retry_after(tmp_path: Path) -> None:
    env = {"GRASPBANDIT_MAX_RUNNING_JOBS": "1", "GRASPBANDIT_MAX_QUEUED_JOBS": "1"}
    with Server(tmp_path / "s.db", tmp_path / "s.log", env=env) as server:
        shape_id = server.create_shapes()
        res = asyncio.run(run_fleet(server.url, shape_id, 6, 4.0))
        assert res.rejected_503 > 0
        assert res.retry_after_missing == 0
        assert res.error_count == 0, res.summary()
        assert res.timeouts == 0 and res.transport_errors == 0
        assert res.served > 0
        chk = check_jobs(server.url, dict(res.job_keys))
        assert chk["by_status"] == {"done": res.served}, chk
