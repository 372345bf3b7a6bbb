"""``graspbandit_pool_utilisation``: the pool's busy share over a sliding window of scrapes,
checked against ``PoolStats.utilisation`` on the pool's own numbers."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from graspbandit.service.ui.pool_usage import PoolUsage
from graspbandit.workers.pool.stats import ActorStats, PoolStats


def stats(wall_s: float, busy: list[float]) -> PoolStats:
    actors = tuple(
        ActorStats(
            aid=i,
            pid=100 + i,
            node_id="n",
            healthy=True,
            calls=0,
            pieces=0,
            samples=0,
            busy_s=b,
            cpu_s=b,
            restarts=0,
            max_in_flight=1,
        )
        for i, b in enumerate(busy)
    )
    return PoolStats(
        actors=actors, wall_s=wall_s, lost_calls=0, resent_pieces=0, discarded_pieces=0
    )


class ScriptedPool:
    """Answers ``stats()`` with the next of a list of real ``PoolStats``."""

    closed = False

    def __init__(self, seq: list[PoolStats]) -> None:
        self.seq = list(seq)

    def stats(self) -> PoolStats:
        return self.seq.pop(0)


def usage(pool: object, window_s: float = 10.0) -> PoolUsage:
    app = SimpleNamespace(state=SimpleNamespace(backend=SimpleNamespace(pool=pool)))
    return PoolUsage(app, window_s=window_s)  # type: ignore[arg-type]


def test_first_scrape_is_the_share_since_the_pool_started() -> None:
    s = stats(4.0, [2.0, 4.0])
    u = usage(ScriptedPool([s]))
    assert u() == pytest.approx(sum(s.utilisation()) / 2) == pytest.approx(0.75)


def test_later_scrapes_cover_the_last_window_only() -> None:
    seq = [stats(0.0, [0, 0]), stats(5.0, [5, 5]), stats(12.0, [5, 5]), stats(20.0, [13, 9])]
    u = usage(ScriptedPool(seq), window_s=10.0)
    assert u() == 0.0  # nothing elapsed yet
    assert u() == pytest.approx(1.0)  # 0 → 5 s: both busy
    assert u() == pytest.approx(10 / 24)  # 0 → 12 s: 5 + 5 busy of 2 × 12
    # At 20 s the baseline is the newest scrape at least 10 s old (5 s): 8 + 4 of 2 × 15.
    assert u() == pytest.approx(sum(seq[3].utilisation(seq[1])) / 2) == pytest.approx(12 / 30)


def test_no_pool_reads_nan() -> None:
    assert math.isnan(usage(None)())
    closed = ScriptedPool([])
    closed.closed = True
    assert math.isnan(usage(closed)())
