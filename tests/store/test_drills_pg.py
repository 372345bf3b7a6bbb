"""The PostgreSQL drills (bench/load/drills_pg.py) with a real server and two real replicas.

Every job is seeded with one batch in flight and re-run without a fault at the
end: its per-arm pulls and means must match exactly, so a sample counted twice
(or one lost) fails the drill.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import drills_pg
import pytest
from pgserver import pg_missing

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(300),
    pytest.mark.skipif(pg_missing() is not None, reason=pg_missing() or ""),
]


def test_killing_one_of_two_replicas_loses_nothing_and_counts_nothing_twice(
    tmp_path: Path,
) -> None:
    # Shorter than the benchmark's run (12 s of fleet, 4 × 40,000-sample side jobs): the
    # kill still lands on running jobs of both kinds, and the suite stays short.
    r = drills_pg.replica_kill(
        tmp_path, before_s=3.0, after_s=4.0, side_jobs=3, samples=20_000, log=lambda *a: None
    )
    assert r["held_by_killed"] > 0  # the kill hit running jobs
    assert r["taken_over"] == r["held_by_killed"]
    assert r["takeover_s_max"] <= r["lease_s"] + 1.0 + 1.0  # lease + heartbeat (+ a loaded host)
    assert r["jobs_lost"] == 0, r
    assert r["double_count_checked"] == r["side_jobs"] and r["double_counted"] == 0, r
    assert r["fleet"]["errors"] == 0, r["fleet"]


def test_a_postgres_restart_answers_503_with_retry_after_then_recovers(tmp_path: Path) -> None:
    r = drills_pg.pg_restart(
        tmp_path,
        before_s=2.0,
        down_s=3.0,
        after_s=4.0,
        side_jobs=3,
        samples=20_000,
        log=lambda *a: None,
    )
    down = r["while_down"]
    assert down["status"] == 503 and down["retry_after"], down
    assert "store_unavailable" in down["body"]
    assert r["recover_s_after_start"] is not None and r["recover_s_after_start"] < 30
    assert r["replicas_alive"]
    assert r["jobs_lost"] == 0 and r["double_counted"] == 0, r
    fleet = r["fleet"]
    # A robot's follow-up GET may meet the outage (503, or a reset through the
    # balancer): that is the clear error wanted, not a lost job (jobs_lost checks them).
    assert fleet["errors"] - fleet["poll_errors"] == 0, fleet
    assert fleet["retry_after_missing"] == 0, fleet


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("mount") is None, reason="mounting a tmpfs needs root"
)
def test_a_full_postgres_disk_answers_507_and_keeps_earlier_jobs(tmp_path: Path) -> None:
    r = drills_pg.pg_disk_full(tmp_path, log=lambda *a: None)
    err = r["sample_error"]
    assert err["status"] == 507 and err["retry_after"] and "full" in err["body"], err
    assert r["earlier_job"] == "done" and r["healthz_while_full"] == 200
