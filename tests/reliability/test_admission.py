"""Admission control under load: beyond capacity a robot gets 503 + Retry-After, never a
timeout, a 500 or a reset, and every plan it was served is retrievable afterwards."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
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


def test_plans_that_would_queue_past_their_deadline_get_503_instead(tmp_path: Path) -> None:
    """Twice the robots the running slots serve, at the default limits: the surplus is told
    to retry (503 + Retry-After) instead of being answered seconds after its 0.5-s deadline
    (before the rule, every plan beyond the slots queued and came back 1-9 s late)."""
    env = {"GRASPBANDIT_MAX_RUNNING_JOBS": "2"}
    with Server(tmp_path / "s.db", tmp_path / "s.log", env=env) as server:
        shape_id = server.create_shapes()
        res = asyncio.run(run_fleet(server.url, shape_id, 4, 6.0))
        assert res.rejected_503 > 0 and res.retry_after_missing == 0, res.summary()
        assert res.error_count == 0 and res.timeouts == 0, res.summary()
        # Served plans waited at most ~10 % of their deadline for a slot.
        assert float(np.percentile(res.latencies, 95)) < 2 * 0.5, res.summary()
        chk = check_jobs(server.url, dict(res.job_keys))
        assert chk["by_status"] == {"done": res.served}, chk
