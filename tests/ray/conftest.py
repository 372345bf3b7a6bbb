"""One Ray cluster per test run, one sampler pool on it, one job's arms.

The cluster is a real head node started with :class:`ray.cluster_utils.Cluster`
so the multi-node tests can add and remove worker nodes (extra raylets) on this
machine without starting a second cluster. Ray takes seconds to start: every
fixture here is session-scoped.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np
import pytest
import ray  # a dev dependency: a broken install must fail this suite, not skip it
from ray.cluster_utils import Cluster

from graspbandit.api.grasps import random_grasps
from graspbandit.workers.evaluator import GraspEvaluator
from graspbandit.workers.gpis import GPIS
from graspbandit.workers.mass import mass_properties
from graspbandit.workers.pool import JobSpec, PoolSettings, SamplerPool

HEAD_CPUS = 2
MIB = 2**20


@pytest.fixture(scope="session", autouse=True)
def one_blas_thread() -> Iterator[None]:
    """One BLAS thread in this process (the actors get theirs from the pool's settings).

    Two cores shared by the driver, two actors and other jobs: BLAS threads
    oversubscribe them and make small solves an order of magnitude slower.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a dev dependency
        yield
        return
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[object]:
    """A one-node Ray cluster (2 CPUs, 200 MiB object store, no dashboard)."""
    cluster = Cluster(
        initialize_head=True,
        head_node_args={
            "num_cpus": HEAD_CPUS,
            "include_dashboard": False,
            "object_store_memory": 200 * MIB,
        },
    )
    ray.init(address=cluster.address, logging_level=logging.WARNING, log_to_driver=False)
    yield cluster
    ray.shutdown()
    cluster.shutdown()


@pytest.fixture(scope="session")
def pool(ray_cluster: object) -> Iterator[SamplerPool]:
    """The shared pool: one actor per head CPU; job state dropped as each job ends."""
    p = SamplerPool(PoolSettings(num_actors=HEAD_CPUS, call_timeout_s=30.0, retain_s=0.0))
    yield p
    p.close()


@pytest.fixture(scope="session")
def evaluator(ellipse_gpis: GPIS) -> GraspEvaluator:
    """48 random two-finger grasp plans on the half-occluded ellipse."""
    mp = mass_properties(ellipse_gpis)
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, 48, np.random.default_rng(11))
    return GraspEvaluator(
        ellipse_gpis, list(plans), center_of_mass=mp.center_of_mass, torque_scale=mp.torque_scale
    )


@pytest.fixture(scope="session")
def spec(evaluator: GraspEvaluator) -> JobSpec:
    """The job spec of ``evaluator``: 12 blocks of 4 arms, pieces of at most 4096 samples."""
    return JobSpec.from_evaluator(evaluator, block_arms=4, piece_samples=4096)
