"""The deploy files size the replicas' Ray pools and the cluster-wide job cap consistently.

Each API replica starts its own ``GRASPBANDIT_RAY_NUM_ACTORS`` sampler actors
on the shared Ray cluster, each reserving ``GRASPBANDIT_RAY_ACTOR_CPUS``: every
replica that runs at once must fit (else the last one's pool never starts).
``GRASPBANDIT_MAX_CLUSTER_JOBS`` must be a valid setting that binds: at least
the replicas' running slots, below what the replicas would admit on their own.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from graspbandit.service.settings import Settings

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def _settings(env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> Settings:
    """The Settings a replica with this environment builds (a secret's value aside)."""
    for name, value in env.items():
        if name.startswith("GRASPBANDIT_") and name not in ("GRASPBANDIT_DB",):
            monkeypatch.setenv(name, value)
    monkeypatch.delenv("GRASPBANDIT_DB", raising=False)
    return Settings(db=":memory:")


def _check(s: Settings, replicas_at_once: int, steady: int, ray_cpus: float) -> None:
    assert s.pool.num_actors is not None, "RAY_NUM_ACTORS unset: a replica takes every CPU"
    need = replicas_at_once * s.pool.num_actors * s.pool.actor_cpus
    assert need <= ray_cpus, f"{replicas_at_once} pools need {need} CPUs of {ray_cpus}"
    cap = s.max_cluster_jobs
    assert cap > 0, "GRASPBANDIT_MAX_CLUSTER_JOBS unset"
    assert steady * s.max_running_jobs <= cap, "the cap leaves running slots idle"
    assert cap < steady * (s.max_running_jobs + s.max_queued_jobs), "the cap never binds"


def test_compose_replicas_fit_the_ray_cpus_and_share_one_cap(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    services = yaml.safe_load((DEPLOY / "compose.yaml").read_text())["services"]
    apis = [services["api"], services["api-2"]]
    envs = [api["environment"] for api in apis]
    names = ("GRASPBANDIT_MAX_CLUSTER_JOBS", "GRASPBANDIT_RAY_NUM_ACTORS")
    assert all(envs[0][n] == envs[1][n] for n in names)  # one cluster, one cap

    def cpus(command: list[str]) -> float:
        flag = next(a for a in command if a.startswith("--num-cpus="))
        return float(flag.split("=", 1)[1])

    workers = services["ray-worker"].get("deploy", {}).get("replicas", 1)
    ray_cpus = cpus(services["ray-head"]["command"]) + workers * cpus(
        services["ray-worker"]["command"]
    )
    _check(_settings(envs[0], monkeypatch), len(apis), len(apis), ray_cpus)


def _quantity(cpu: str | int | float) -> float:
    text = str(cpu)
    return float(text[:-1]) / 1000 if text.endswith("m") else float(text)


def test_kubernetes_replicas_and_a_surge_fit_the_raycluster_and_share_one_cap(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    docs = []
    for path in sorted((DEPLOY / "k8s").glob("*.yaml")):
        docs.extend(d for d in yaml.safe_load_all(path.read_text()) if d)
    dep = next(d for d in docs if d["kind"] == "Deployment")
    cluster = next(d for d in docs if d["kind"] == "RayCluster")
    head = cluster["spec"]["headGroupSpec"]
    ray_cpus = float(head["rayStartParams"]["num-cpus"])
    for group in cluster["spec"]["workerGroupSpecs"]:
        if "num-cpus" in group.get("rayStartParams", {}):
            per = float(group["rayStartParams"]["num-cpus"])
        else:  # Ray takes the container's CPU limit
            per = _quantity(
                group["template"]["spec"]["containers"][0]["resources"]["limits"]["cpu"]
            )
        ray_cpus += group["replicas"] * per
    spec = dep["spec"]
    surge = spec["strategy"]["rollingUpdate"].get("maxSurge", 0)
    assert isinstance(surge, int), "maxSurge as a count: the pools are sized per replica"
    container = spec["template"]["spec"]["containers"][0]
    env = {e["name"]: e["value"] for e in container["env"] if "value" in e}
    s = _settings(env, monkeypatch)
    _check(s, spec["replicas"] + surge, spec["replicas"], ray_cpus)


def test_the_capacity_check_refuses_a_pool_that_does_not_fit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    env = {
        "GRASPBANDIT_RAY_NUM_ACTORS": "3",
        "GRASPBANDIT_MAX_RUNNING_JOBS": "4",
        "GRASPBANDIT_MAX_CLUSTER_JOBS": "16",
    }
    s = _settings(env, monkeypatch)
    _check(s, 2, 2, 6.0)
    with pytest.raises(AssertionError, match="CPUs"):
        _check(s, 3, 2, 6.0)
    with pytest.raises(AssertionError, match="idle"):
        _check(s, 2, 5, 100.0)
    monkeypatch.delenv("GRASPBANDIT_RAY_NUM_ACTORS")
    with pytest.raises(AssertionError, match="every CPU"):
        _check(_settings({}, monkeypatch), 2, 2, 6.0)
