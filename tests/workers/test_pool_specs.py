"""Spec retention without Ray: one stored copy per distinct spec, dropped once idle long enough."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.pool.pieces import JobSpec
from graspbandit.workers.pool.specs import SpecRetention


class Clock:
    def __init__(self) -> None:
        self.now = 50.0

    def __call__(self) -> float:
        return self.now


class Store:
    """Counts the puts; a reference is the put's number."""

    def __init__(self) -> None:
        self.puts: list[JobSpec] = []

    def __call__(self, spec: JobSpec) -> int:
        self.puts.append(spec)
        return len(self.puts)


def _spec(gpis: GPIS, seed: int, block_arms: int = 4) -> JobSpec:
    mp = mass_properties(gpis)
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, 8, np.random.default_rng(seed))
    ev = GraspEvaluator(
        gpis, list(plans), center_of_mass=mp.center_of_mass, torque_scale=mp.torque_scale
    )
    return JobSpec.from_evaluator(ev, block_arms=block_arms)


@pytest.fixture(scope="module")
def specs(ellipse_gpis: GPIS) -> tuple[JobSpec, JobSpec, JobSpec]:
    """Two specs of the same grasps cut differently (one state), and other grasps."""
    a, b = _spec(ellipse_gpis, 1, block_arms=4), _spec(ellipse_gpis, 1, block_arms=2)
    return a, b, _spec(ellipse_gpis, 2)


def test_jobs_with_the_same_spec_share_one_stored_copy(specs: tuple[JobSpec, ...]) -> None:
    a, same, other = specs
    assert a.state_key == same.state_key != other.state_key
    store = Store()
    kept = SpecRetention(store, clock=Clock())
    first = kept.acquire("j1", a, 5.0)
    second = kept.acquire("j2", same, 5.0)
    third = kept.acquire("j3", other, 5.0)
    assert first is second and first is not third
    assert len(store.puts) == 2 and len(kept) == 2
    assert (first.ref, third.ref) == (1, 2)
    assert first.spec_bytes == len(pickle.dumps(a, protocol=5))
    assert first.jobs == {"j1", "j2"}
    assert kept.of_job("j2") is first and a.state_key in kept
    with pytest.raises(ValueError):
        kept.acquire("j1", a, 5.0)


def test_a_spec_expires_its_retain_s_after_its_last_job_ended(
    specs: tuple[JobSpec, ...],
) -> None:
    a, same, _ = specs
    clock, store = Clock(), Store()
    kept = SpecRetention(store, clock=clock)
    spec = kept.acquire("j1", a, 5.0)
    kept.acquire("j2", same, 1.0)  # a less patient job does not shorten it
    assert spec.retain_s == 5.0
    assert kept.release("j1") is spec and spec.idle_since is None  # j2 still uses it
    clock.now = 60.0
    kept.release("j2")
    assert spec.idle_since == 60.0
    clock.now = 64.9
    assert kept.expired() == []
    clock.now = 65.0
    assert kept.expired() == [a.state_key]
    assert len(kept) == 0 and a.state_key not in kept
    # Used again after it expired: stored again.
    again = kept.acquire("j3", a, 0.0)
    assert again is not spec and again.ref == 2 and again.retain_s == 0.0


def test_a_job_that_reuses_an_idle_spec_keeps_it(specs: tuple[JobSpec, ...]) -> None:
    a, _, _ = specs
    clock, store = Clock(), Store()
    kept = SpecRetention(store, clock=clock)
    spec = kept.acquire("j1", a, 10.0)
    kept.release("j1")
    clock.now = 58.0
    assert kept.acquire("j2", a, 2.0) is spec and spec.idle_since is None
    clock.now = 100.0
    assert kept.expired() == []  # in use: never expires
    assert kept.expired(older_than_s=0.0) == []
    kept.release("j2")
    assert spec.retain_s == 10.0 and spec.idle_since == 100.0
    assert len(store.puts) == 1


def test_on_demand_every_idle_spec_expires_and_none_in_use(specs: tuple[JobSpec, ...]) -> None:
    a, _, other = specs
    kept = SpecRetention(Store(), clock=Clock())
    kept.acquire("idle", a, 3600.0)
    kept.acquire("busy", other, 0.0)
    kept.release("idle")
    assert kept.expired() == []
    assert kept.expired(older_than_s=0.0) == [a.state_key]
    assert kept.expired(older_than_s=0.0) == []
    assert other.state_key in kept
    assert kept.release("nobody") is None
    with pytest.raises(KeyError):
        kept.of_job("idle")
