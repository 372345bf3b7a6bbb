"""Capture job checkpoints in the version-1 format, for the resume test of old checkpoints.

Run once at commit f3e5716 (the release before the #13 policy refactor), from the
repository root::

    .venv/bin/python tests/service/data/capture_checkpoints_v1.py

For every policy: a job (12 arms, batches of 7, two in flight) is stopped with
its fourth and fifth batches out, checkpointed through JSON, and resumed to
its stop by the same code; the final policy state and answer are recorded next
to the checkpoint. Later code must resume each checkpoint to exactly that state.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np

from graspbandit.service.coordinator import Coordinator, JobConfig, make_job_policy
from graspbandit.service.rewards import ZeroInflatedArms
from graspbandit.service.sampling import LocalSampler

OUT = Path(__file__).with_name("checkpoints_v1.json")
POLICIES = [
    ("uniform", {}),
    ("successive_elimination", {}),
    ("anytime_elimination", {"epsilon": 0.05}),
    ("lucb", {"epsilon_rel": 0.2}),
    ("sequential_halving", {}),
    ("top_two_thompson", {"recommend": "lcb"}),
]
ARMS = ZeroInflatedArms.random(12, np.random.default_rng(3), best_gap=0.3)


class StallingSampler:
    """Answers the first ``answered`` batches, then holds every later one until cancelled."""

    def __init__(self, answered: int, stalls: int) -> None:
        self.inner = LocalSampler(ARMS)
        self.answered, self.calls = answered, 0
        self.stalled = asyncio.Semaphore(0)
        self.stalls = stalls

    num_arms = property(lambda self: self.inner.num_arms)
    reward_bound = property(lambda self: self.inner.reward_bound)

    async def sample(self, arms, counts, seed):
        self.calls += 1
        if self.calls > self.answered:
            self.stalled.release()
            await asyncio.Event().wait()
        return self.inner.pull_now(arms, counts, seed)


async def capture(name: str, params: dict) -> dict:
    cfg = JobConfig(seed=11, budget=600, batch_size=7, max_in_flight=2, snapshot_interval_s=0.0)
    sampler = StallingSampler(answered=3, stalls=2)
    coord = Coordinator(make_job_policy(name, sampler, cfg, **params), sampler, cfg)
    task = asyncio.create_task(coord.run())
    for _ in range(sampler.stalls):
        await sampler.stalled.acquire()
    coord.cancel()
    await task
    ckpt = json.loads(json.dumps(coord.checkpoint()))
    resumed = Coordinator.from_checkpoint(json.loads(json.dumps(ckpt)), LocalSampler(ARMS))
    final = await resumed.run()
    return {
        "checkpoint": ckpt,
        "final": {
            "policy": json.loads(json.dumps(resumed.policy.snapshot())),
            "answer": final.to_dict(),
        },
    }


async def main() -> None:
    out = {name: await capture(name, params) for name, params in POLICIES}
    OUT.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    asyncio.run(main())
