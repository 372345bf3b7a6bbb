"""kill -9 of the API mid-load, restart on the same store: no job lost."""

from __future__ import annotations

from pathlib import Path

import drills
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def test_kill_and_restart_the_api_mid_load_loses_no_job(tmp_path: Path) -> None:
    r = drills.kill_api(
        tmp_path, robots=2, before_s=4.0, after_s=6.0, side_jobs=2, log=lambda *a: None
    )
    assert r["jobs_lost"] == 0, r
    assert r["fleet"]["errors"] == 0, r["fleet"]
    assert r["jobs_checked"] > 0
    assert r["affected"] > 0  # the kill really hit work in flight
    assert all(v["status"] == "done" and v["best"] for v in r["side_jobs_after"].values())
    assert r["readyz_after_restart_s"] < 60
