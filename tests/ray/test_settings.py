"""Pool settings come from GRASPBANDIT_RAY_* variables, with laptop defaults."""

from __future__ import annotations

import pytest

from graspbandit.workers.pool import PoolSettings


def test_defaults_work_on_a_laptop(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GRASPBANDIT_RAY_ADDRESS", raising=False)
    s = PoolSettings()
    assert s.address is None
    assert s.num_actors is None
    assert s.max_calls_per_actor == 2
    assert 0.02 <= s.target_call_s <= 0.05
    assert s.actor_env()["OPENBLAS_NUM_THREADS"] == "1"


def test_environment_is_read(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GRASPBANDIT_RAY_ADDRESS", "auto")
    monkeypatch.setenv("GRASPBANDIT_RAY_NUM_ACTORS", "3")
    monkeypatch.setenv("GRASPBANDIT_RAY_CACHE_MB", "64")
    s = PoolSettings()
    assert s.address == "auto"
    assert s.num_actors == 3
    assert s.cache_bytes == 64 * 2**20


def test_bad_values_are_rejected() -> None:
    with pytest.raises(ValueError):
        PoolSettings(max_calls_per_actor=0)
