"""The expected wait for a running slot, against a brute-force FIFO queue simulation."""

from __future__ import annotations

import numpy as np
import pytest

from graspbandit.service.admission import WaitEstimator


def simulate(slots: int, remaining: list[float], queued_runs: list[float]) -> float:
    """Step time in 1-ms ticks: when does the next job get a slot (brute force)?"""
    busy = sorted(remaining)
    queue = list(queued_runs)
    t, dt = 0.0, 1e-3
    ends = list(busy)
    while True:
        running = [e for e in ends if e > t + 1e-12]
        while len(running) < slots and queue:
            running.append(t + queue.pop(0))
        if len(running) < slots:
            return t
        ends = running
        t = round(t + dt, 9)


def test_free_slot_means_no_wait() -> None:
    w = WaitEstimator(slots=2)
    assert w.expected_wait_s([(0.1, 0.5)], []) == 0.0
    assert w.expected_wait_s([], []) == 0.0


def test_full_slots_wait_for_the_first_to_end() -> None:
    w = WaitEstimator(slots=2)
    assert w.expected_wait_s([(0.1, 0.5), (0.3, 0.5)], []) == pytest.approx(0.2)
    # One queued 0.5-s job ahead takes the slot that frees at 0.2 s.
    assert w.expected_wait_s([(0.1, 0.5), (0.3, 0.5)], [0.5]) == pytest.approx(0.4)


def test_a_job_past_its_expected_end_frees_its_slot_now() -> None:
    w = WaitEstimator(slots=1)
    assert w.expected_wait_s([(2.0, 0.5)], []) == 0.0


@pytest.mark.parametrize("seed", range(20))
def test_matches_a_simulated_fifo_queue(seed: int) -> None:
    rng = np.random.default_rng(seed)
    slots = int(rng.integers(1, 5))
    w = WaitEstimator(slots=slots)
    for _ in range(int(rng.integers(0, 6))):
        w.observe(float(rng.uniform(0, 1.5)), 1.0)
    running = [
        (float(rng.uniform(0, 1)), float(rng.choice([0.5, 1.0, 2.0])))
        for _ in range(int(rng.integers(0, slots + 1)))
    ]
    queued = [float(rng.choice([0.5, 1.0, 2.0])) for _ in range(int(rng.integers(0, 8)))]
    remaining = [max(0.0, w.ratio * d - e) for e, d in running]
    expect = simulate(slots, remaining, [w.ratio * d for d in queued])
    assert w.expected_wait_s(running, queued) == pytest.approx(expect, abs=2e-3)


def test_ratio_learns_from_finished_jobs() -> None:
    w = WaitEstimator(slots=1, smoothing=0.5)
    w.observe(0.25, 0.5)  # the first observation replaces the prior ratio of 1
    assert w.ratio == pytest.approx(0.5)
    w.observe(0.5, 0.5)
    assert w.ratio == pytest.approx(0.75)
    w.observe(100.0, 0.5)  # clipped: one slow fit must not shut admission
    assert w.ratio == pytest.approx(0.5 * 0.75 + 0.5 * 2.0)
    assert w.expected_run_s(2.0) == pytest.approx(2 * w.ratio)


def test_invalid_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="slots"):
        WaitEstimator(slots=0)
    with pytest.raises(ValueError, match="smoothing"):
        WaitEstimator(slots=1, smoothing=0)
