"""GRASPBANDIT_RAY_ADDRESS joins an existing cluster (a second driver process)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

SCRIPT = textwrap.dedent("""
    import asyncio, json
    import numpy as np
    import ray
    from graspbandit.workers.pool import JobSpec, PoolSettings, SamplerPool
    from builders import ellipse_observations
    from graspbandit.workers.evaluator import build_evaluator

    ev = build_evaluator(ellipse_observations(), np.array([[[[0.0, 0.15], [0.15, 0.15]],
                                                            [[0.3, 0.15], [0.15, 0.15]]]]))
    pool = SamplerPool(PoolSettings(num_actors=1, actor_cpus=0))

    async def main():
        with pool.open_job(ev) as sampler:
            got = await sampler.sample(np.array([0]), np.array([500]),
                                       np.random.SeedSequence(0, spawn_key=(1, 0)))
        return got[0].size

    size = asyncio.run(main())
    print(json.dumps({"size": size, "address": ray.get_runtime_context().gcs_address}))
    pool.close()
""")


def test_pool_joins_the_cluster_named_in_the_environment(ray_cluster: object) -> None:
    env = dict(os.environ, GRASPBANDIT_RAY_ADDRESS=ray_cluster.address, OPENBLAS_NUM_THREADS="1")
    tests_dir = os.path.dirname(os.path.dirname(__file__))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [tests_dir, env.get("PYTHONPATH")]))
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=100
    )
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["size"] == 500
    assert result["address"] == ray_cluster.address


LOCAL_SCRIPT = textwrap.dedent("""
    import json, time
    import psutil
    from graspbandit.workers.pool import PoolSettings, SamplerPool, connect

    connect(PoolSettings(local_cpus=3, object_store_mb=100))
    pool = SamplerPool(PoolSettings(num_actors=1))
    time.sleep(3.0)  # Ray prestarts its workers within a second of the driver joining
    names = []
    for p in psutil.Process().children(recursive=True):
        try:
            names.append(p.name())
        except psutil.Error:
            pass
    print(json.dumps({"size": pool.num_actors, "names": names}))
    pool.close()
""")


def test_the_embedded_ray_starts_no_idle_workers() -> None:
    """The pool runs only actors: a worker Ray would prestart for the driver only idles.

    With 3 CPUs and one actor, Ray 2.60 used to keep two ``ray::IDLE``
    workers, each polling at about 0.5 % of a core.
    """
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    env.pop("GRASPBANDIT_RAY_ADDRESS", None)
    env.pop("RAY_ADDRESS", None)
    out = subprocess.run(
        [sys.executable, "-c", LOCAL_SCRIPT], env=env, capture_output=True, text=True, timeout=100
    )
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["size"] == 1
    assert "ray::SamplerActor" in result["names"]
    assert "ray::IDLE" not in result["names"], result["names"]
