"""SIGKILL of a sampler actor under load (sampler=ray): no plan lost, the actor returns."""

from __future__ import annotations

from pathlib import Path

import drills
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def test_killing_a_sampler_actor_mid_load_loses_no_plan(tmp_path: Path) -> None:
    r = drills.kill_actor(tmp_path, robots=2, before_s=3.0, after_s=6.0, log=lambda *a: None)
    assert r["jobs_lost"] == 0, r
    assert r["fleet"]["errors"] == 0 and r["fleet"]["timeouts"] == 0, r["fleet"]
    assert r["jobs_checked"] > 0
    assert r["actor_restarted_s"] is not None
