"""The deployment files: Kubernetes manifests valid against the Kubernetes schemas, and every
file (manifests, docker-compose.yml) in agreement with the code it runs.

The schemas are kubernetes-validate's (bundled, offline); KEDA's ScaledObject is a custom
resource with no schema there, so its fields are checked against the farm's own stream and
group names instead.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from services import keys
from services.jobs import Priority
from services.settings import Settings

REPO = Path(__file__).resolve().parents[1]
K8S = REPO / "deploy" / "k8s"
KUBERNETES_VERSION = "1.30.0"
SETTINGS_ENV = {f"PSSFARM_{name.upper()}" for name in Settings.model_fields}
CLI_COMMANDS = {"api", "compositor", "worker"}


def manifests() -> list[tuple[str, dict]]:
    docs = []
    for path in sorted(K8S.glob("*.yaml")):
        docs += [(path.name, doc) for doc in yaml.safe_load_all(path.read_text()) if doc]
    return docs


def containers(doc: dict) -> list[dict]:
    if doc["kind"] not in ("Deployment", "StatefulSet"):
        return []
    return doc["spec"]["template"]["spec"]["containers"]


def test_every_kubernetes_manifest_is_valid_against_the_schemas():
    kubernetes_validate = pytest.importorskip("kubernetes_validate", reason="pip install kubernetes-validate "
                                                                            "(the test extra)")
    checked = 0
    for name, doc in manifests():
        if doc["kind"] in ("Kustomization", "ScaledObject"):
            continue  # not in the Kubernetes schemas (kustomize's file; KEDA's custom resource)
        kubernetes_validate.validate(doc, KUBERNETES_VERSION, strict=True)  # raises on any bad field
        checked += 1
    assert checked == 9  # the secret, two services, the StatefulSet, the claim, four Deployments
    # ... and a wrong field would be caught.
    bad = next(doc for _, doc in manifests() if doc["kind"] == "Deployment")
    bad = {**bad, "spec": {**bad["spec"], "replica": 2}}
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(bad, KUBERNETES_VERSION, strict=True)


def test_the_kustomization_lists_every_manifest_but_the_secret_example():
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    files = {p.name for p in K8S.glob("*.yaml")} - {"kustomization.yaml", "secret.example.yaml"}
    assert set(kustomization["resources"]) == files


def test_the_containers_run_farm_commands_with_farm_settings():
    secret_keys = {"api-token", "redis-password"}
    seen = set()
    for name, doc in manifests():
        for container in containers(doc):
            if container["image"].startswith("redis"):
                args = container["args"]
                assert "noeviction" in args and args[args.index("--appendonly") + 1] == "yes", name
                continue
            assert container["args"][0] in CLI_COMMANDS, name
            seen.add(container["args"][0])
            env = {e["name"]: e for e in container["env"]}
            farm_env = {n for n in env if n.startswith("PSSFARM_")}
            assert farm_env <= SETTINGS_ENV, (name, farm_env - SETTINGS_ENV)
            assert env["PSSFARM_REDIS_URL"]["value"].startswith("redis://:$(REDIS_PASSWORD)@pssfarm-redis:6379/")
            for entry in env.values():
                ref = entry.get("valueFrom", {}).get("secretKeyRef")
                if ref:
                    assert ref["name"] == "pssfarm-secrets" and ref["key"] in secret_keys, name
    assert seen == CLI_COMMANDS
    gpu = next(doc for _, doc in manifests() if doc.get("metadata", {}).get("name") == "pssfarm-worker-gpu")
    gpu_container = containers(gpu)[0]
    assert gpu["spec"]["replicas"] == 0  # off unless asked for
    assert gpu_container["resources"]["limits"]["nvidia.com/gpu"] == 1
    assert {"name": "PSSFARM_VARIANT", "value": "cuda_ad_rgb"} in gpu_container["env"]


def test_keda_scales_the_workers_on_every_task_lane():
    scaled = next(doc for _, doc in manifests() if doc["kind"] == "ScaledObject")
    assert scaled["apiVersion"] == "keda.sh/v1alpha1"
    target = next(doc for _, doc in manifests() if doc["kind"] == "Deployment"
                  and doc["metadata"]["name"] == scaled["spec"]["scaleTargetRef"]["name"])
    assert containers(target)[0]["args"][0] == "worker"
    worker_env = {e["name"] for e in containers(target)[0]["env"]}
    streams = set()
    for trigger in scaled["spec"]["triggers"]:
        meta = trigger["metadata"]
        assert trigger["type"] == "redis-streams"
        assert meta["consumerGroup"] == keys.WORKER_GROUP
        assert meta["passwordFromEnv"] in worker_env  # KEDA reads it from the target's container
        assert int(meta["lagCount"]) >= 1
        streams.add(meta["stream"])
    assert streams == {keys.TASK_STREAM.format(lane=lane.value) for lane in Priority}
    assert scaled["spec"]["minReplicaCount"] == 0


def test_docker_compose_runs_farm_commands_and_a_gpu_worker_only_when_asked():
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    services = compose["services"]
    for name, service in services.items():
        if name == "redis":
            assert "noeviction" in service["command"]
            continue
        assert service["command"][0] in CLI_COMMANDS, name
        farm_env = {k for k in service["environment"] if k.startswith("PSSFARM_")}
        assert farm_env <= SETTINGS_ENV, (name, farm_env - SETTINGS_ENV)
        for port in service.get("ports", []):
            assert port.startswith("127.0.0.1:"), (name, port)  # published on loopback only
    gpu = services["worker-gpu"]
    assert gpu["profiles"] == ["gpu"] and gpu["environment"]["PSSFARM_VARIANT"] == "cuda_ad_rgb"
    device = gpu["deploy"]["resources"]["reservations"]["devices"][0]
    assert device["driver"] == "nvidia" and device["capabilities"] == ["gpu"]
    assert "profiles" not in services["worker"]  # the CPU worker runs by default
