"""Concurrent 0.5-s plans on the Ray pool must still sample (found by bench/load/robots.py)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
from loadlib import Server, run_fleet

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def test_two_robots_on_the_ray_pool_get_sampled_answers(tmp_path: Path) -> None:
    # Was 0 samples at the median: every plan rebuilt its lines on the actors (fixed in
    # 28f664f, actors hold job state by spec content).
    with Server(tmp_path / "s.db", tmp_path / "s.log", sampler="ray") as server:
        shape_id = server.create_shapes()
        asyncio.run(run_fleet(server.url, shape_id, 1, 0.1, max_plans=1))
        res = asyncio.run(run_fleet(server.url, shape_id, 2, 6.0))
    assert res.error_count == 0 and res.served > 0
    assert np.median(res.samples) > 0, sorted(res.samples)
