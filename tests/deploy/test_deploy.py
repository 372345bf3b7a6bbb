"""The deploy files parse, match their schemas and run what they say they run."""

from __future__ import annotations

import json
import os
import re
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import kubernetes_validate
import pytest
import yaml

from graspbandit.service.settings import Settings
from graspbandit.workers.pool.settings import PoolSettings

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
K8S_VERSION = "1.32"


def _k8s_documents() -> list[dict]:
    docs = []
    for path in sorted((DEPLOY / "k8s").glob("*.yaml")):
        docs.extend(d for d in yaml.safe_load_all(path.read_text()) if d)
    return docs


def _dockerfile_json(instruction: str) -> list[str]:
    text = (DEPLOY / "Dockerfile").read_text()
    text = re.sub(r"\\\n", " ", text)  # join continued lines
    lines = [ln for ln in text.splitlines() if ln.startswith(instruction + " ")]
    assert lines, f"Dockerfile has no {instruction}"
    raw = lines[-1][len(instruction) + 1 :].strip()
    if instruction == "HEALTHCHECK":
        raw = raw.split(" CMD ", 1)[1].strip()
    return json.loads(raw)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_standard_kubernetes_objects_match_the_kubernetes_schemas() -> None:
    kinds = []
    for doc in _k8s_documents():
        if doc["apiVersion"].startswith("ray.io/"):
            continue
        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)
        kinds.append(doc["kind"])
    assert {"Deployment", "Service", "Secret", "PodDisruptionBudget", "StatefulSet"} <= set(kinds)


def test_raycluster_matches_its_schema_and_its_pod_templates_are_valid() -> None:
    schema = json.loads((DEPLOY / "k8s" / "schema" / "raycluster.schema.json").read_text())
    clusters = [d for d in _k8s_documents() if d["kind"] == "RayCluster"]
    assert len(clusters) == 1
    cluster = clusters[0]
    jsonschema.validate(cluster, schema)
    spec = cluster["spec"]
    templates = [spec["headGroupSpec"]["template"]]
    for group in spec["workerGroupSpecs"]:
        assert group["minReplicas"] <= group["replicas"] <= group["maxReplicas"]
        templates.append(group["template"])
    for template in templates:
        # A PodTemplate object wraps a PodTemplateSpec: validate it with the real schema.
        kubernetes_validate.validate(
            {
                "apiVersion": "v1",
                "kind": "PodTemplate",
                "metadata": {"name": "check"},
                "template": template,
            },
            K8S_VERSION,
            strict=True,
        )
        mounts = {
            m["mountPath"]
            for c in template["spec"]["containers"]
            for m in c.get("volumeMounts", [])
        }
        assert "/dev/shm" in mounts  # Ray's object store needs shared memory


def test_raycluster_schema_rejects_a_broken_cluster() -> None:
    schema = json.loads((DEPLOY / "k8s" / "schema" / "raycluster.schema.json").read_text())
    cluster = next(d for d in _k8s_documents() if d["kind"] == "RayCluster")
    broken = json.loads(json.dumps(cluster))
    broken["spec"]["workerGroupSpecs"][0].pop("groupName")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)
    broken = json.loads(json.dumps(cluster))
    broken["spec"]["headGroupSpec"]["rayStartParams"]["num-cpus"] = 1  # must be a string
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)


def test_api_deployment_has_probes_secrets_and_joins_ray_as_a_node() -> None:
    dep = next(d for d in _k8s_documents() if d["kind"] == "Deployment")
    container = dep["spec"]["template"]["spec"]["containers"][0]
    assert container["livenessProbe"]["httpGet"]["path"] == "/healthz"
    assert container["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert container["resources"]["requests"] and container["resources"]["limits"]
    env = {e["name"]: e for e in container["env"]}
    assert env["GRASPBANDIT_RAY_ADDRESS"]["value"] == "auto"
    secret_ref = env["GRASPBANDIT_API_KEYS"]["valueFrom"]["secretKeyRef"]
    secrets = {d["metadata"]["name"]: d for d in _k8s_documents() if d["kind"] == "Secret"}
    assert secret_ref["key"] in secrets[secret_ref["name"]]["stringData"]
    cluster = next(d for d in _k8s_documents() if d["kind"] == "RayCluster")
    # KubeRay names the head service <cluster>-head-svc.
    assert f"{cluster['metadata']['name']}-head-svc:6379" in " ".join(container["args"])


def test_api_replicas_roll_keep_one_up_and_share_the_database_from_a_secret() -> None:
    docs = _k8s_documents()
    dep = next(d for d in docs if d["kind"] == "Deployment")
    spec = dep["spec"]
    assert spec["replicas"] == 2
    assert spec["strategy"]["type"] == "RollingUpdate"
    assert spec["strategy"]["rollingUpdate"]["maxUnavailable"] == 0
    labels = spec["template"]["metadata"]["labels"]
    pdb = next(d for d in docs if d["kind"] == "PodDisruptionBudget")
    assert pdb["spec"]["selector"]["matchLabels"].items() <= labels.items()
    assert 1 <= pdb["spec"]["minAvailable"] < spec["replicas"]
    container = spec["template"]["spec"]["containers"][0]
    env = {e["name"]: e for e in container["env"]}
    ref = env["GRASPBANDIT_DB"]["valueFrom"]["secretKeyRef"]
    secrets = {d["metadata"]["name"]: d for d in docs if d["kind"] == "Secret"}
    url = secrets[ref["name"]]["stringData"][ref["key"]]
    assert url.startswith("postgresql://")
    # the URL names the PostgreSQL Service of postgres.yaml, with its Secret's password
    services = {d["metadata"]["name"] for d in docs if d["kind"] == "Service"}
    host = url.split("@", 1)[1].split(":", 1)[0]
    assert host in services
    assert (
        url.split("://", 1)[1].split("@")[0].split(":")[1]
        == (secrets["graspbandit-postgres"]["stringData"]["password"])
    )
    # every replica has its own lease owner name: the pod's
    assert env["GRASPBANDIT_REPLICA_ID"]["valueFrom"]["fieldRef"]["fieldPath"] == "metadata.name"
    assert "volumeMounts" not in container or all(
        m["mountPath"] == "/dev/shm" for m in container["volumeMounts"]
    )  # no SQLite volume: the replicas are stateless
    # a draining replica leaves the Service before it stops serving
    drain = float(env["GRASPBANDIT_DRAIN_S"]["value"])
    probe = container["readinessProbe"]
    assert probe["httpGet"]["path"] == "/readyz"
    assert probe["periodSeconds"] * probe["failureThreshold"] < drain
    assert spec["template"]["spec"]["terminationGracePeriodSeconds"] > drain + 10


def test_compose_file_has_postgres_head_worker_and_two_api_replicas() -> None:
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    services = compose["services"]
    assert {"postgres", "ray-head", "ray-worker", "api", "api-2"} <= set(services)
    one, two = services["api"]["environment"], services["api-2"]["environment"]
    assert one["GRASPBANDIT_DB"] == two["GRASPBANDIT_DB"]
    assert (
        one["GRASPBANDIT_DB"].startswith("postgresql://")
        and "@postgres:5432/" in (one["GRASPBANDIT_DB"])
    )
    assert one["GRASPBANDIT_REPLICA_ID"] != two["GRASPBANDIT_REPLICA_ID"]
    assert services["api"]["ports"] != services["api-2"]["ports"]
    for api in ("api", "api-2"):
        assert services[api]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert "--head" in services["ray-head"]["command"]
    assert "--address=ray-head:6379" in services["ray-worker"]["command"]
    api = services["api"]
    assert api["environment"]["GRASPBANDIT_RAY_ADDRESS"] == "auto"
    assert "ray-head:6379" in api["command"][0]
    for name in services:
        assert services[name]["shm_size"]  # YAML anchors carry shm_size to every node


def test_every_graspbandit_variable_in_the_deploy_files_is_a_setting() -> None:
    fields = {f"GRASPBANDIT_{name.upper()}" for name in Settings.model_fields}
    fields |= {f"GRASPBANDIT_RAY_{name.upper()}" for name in PoolSettings.model_fields}
    used = set()
    for path in DEPLOY.rglob("*"):
        if path.is_file() and path.suffix in {"", ".yaml", ".md"}:
            used |= set(re.findall(r"GRASPBANDIT_[A-Z_]+[A-Z]", path.read_text()))
    assert used, "no settings found in deploy/"
    unknown = used - fields
    assert not unknown, f"deploy files use unknown settings: {sorted(unknown)}"


def test_image_entrypoint_refuses_an_open_bind_without_keys(tmp_path: Path) -> None:
    entry, cmd = _dockerfile_json("ENTRYPOINT"), _dockerfile_json("CMD")
    env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPBANDIT_")}
    env |= {"GRASPBANDIT_DB": str(tmp_path / "db.sqlite"), "GRASPBANDIT_SAMPLER": "local"}
    exe = str(Path(sys.executable).with_name(entry[0]))
    proc = subprocess.run([exe, *cmd], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert "key" in (proc.stderr + proc.stdout).lower()


@pytest.mark.timeout(120)
def test_image_entrypoint_serves_and_its_health_check_passes(tmp_path: Path) -> None:
    entry, cmd = _dockerfile_json("ENTRYPOINT"), _dockerfile_json("CMD")
    port = _free_port()
    # The image's command, bound to loopback on a free port (tests never open other interfaces).
    args = [a if a != "0.0.0.0" else "127.0.0.1" for a in cmd]
    args[args.index("--port") + 1] = str(port)
    env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPBANDIT_")}
    env |= {
        "GRASPBANDIT_DB": str(tmp_path / "db.sqlite"),
        "GRASPBANDIT_SAMPLER": "local",
        "GRASPBANDIT_API_KEYS": "deploy-test-key-123",
    }
    exe = str(Path(sys.executable).with_name(entry[0]))
    server = subprocess.Popen(
        [exe, *args, "--sampler", "local"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        check = _dockerfile_json("HEALTHCHECK")
        assert check[0] == "python"
        probe = [sys.executable, *check[1:]]
        probe[-1] = probe[-1].replace("127.0.0.1:8000", f"127.0.0.1:{port}")
        deadline = time.monotonic() + 90
        while True:
            rc = subprocess.run(probe, capture_output=True, timeout=30).returncode
            if rc == 0:
                break
            assert server.poll() is None, server.stdout.read().decode()
            assert time.monotonic() < deadline, "health check never passed"
            time.sleep(0.5)
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
    assert shlex.join(cmd).startswith("serve")
