"""Fixtures for the best-arm engine: synthetic instances with known answers, test samplers."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from graspbandit.service.rewards import ZeroInflatedArms
from graspbandit.service.sampling import LocalSampler

B = float(np.sqrt(1.25))  # reward bound for mu = 0.5


@pytest.fixture
def arms20() -> ZeroInflatedArms:
    """20 zero-inflated arms, the best 30 % above the runner-up."""
    return ZeroInflatedArms.random(20, np.random.default_rng(7), best_gap=0.3)


@pytest.fixture
def easy5() -> ZeroInflatedArms:
    """5 well-separated arms (E[Q] = 0.4, 0.2, 0.15, 0.1, 0.05), failures included."""
    success = np.array([0.8, 0.5, 0.5, 0.4, 0.25])
    quality = np.array([0.5, 0.4, 0.3, 0.25, 0.2])
    return ZeroInflatedArms(success, quality, B, 20.0)


class DelayedSampler:
    """A sampler whose batches take random times, so they come back out of order.

    The delay is a function of the batch seed, the rewards those of ``inner``.
    """

    def __init__(self, inner: LocalSampler, max_delay: float = 0.004) -> None:
        self.inner = inner
        self.max_delay = max_delay
        self.started: list[int] = []
        self.finished: list[int] = []

    @property
    def num_arms(self) -> int:
        return self.inner.num_arms

    @property
    def reward_bound(self) -> float:
        return self.inner.reward_bound

    async def sample(self, arms, counts, seed):
        key = seed.spawn_key[-1]
        self.started.append(key)
        delay = np.random.default_rng([*seed.spawn_key, 99]).uniform(0, self.max_delay)
        await asyncio.sleep(delay)
        out = self.inner.pull_now(arms, counts, seed)
        self.finished.append(key)
        return out


class FlakySampler:
    """Fails the first ``failures`` attempts of every batch, then answers; records seeds."""

    def __init__(self, inner: LocalSampler, failures: int = 1) -> None:
        self.inner = inner
        self.failures = failures
        self.attempts: dict[int, list[bytes]] = {}

    @property
    def num_arms(self) -> int:
        return self.inner.num_arms

    @property
    def reward_bound(self) -> float:
        return self.inner.reward_bound

    async def sample(self, arms, counts, seed):
        key = seed.spawn_key[-1]
        self.attempts.setdefault(key, []).append(seed.generate_state(4).tobytes())
        await asyncio.sleep(0)
        if len(self.attempts[key]) <= self.failures:
            raise ConnectionError(f"worker lost during batch {key}")
        return self.inner.pull_now(arms, counts, seed)


@pytest.fixture
def delayed_sampler() -> type[DelayedSampler]:
    return DelayedSampler


@pytest.fixture
def flaky_sampler() -> type[FlakySampler]:
    return FlakySampler
