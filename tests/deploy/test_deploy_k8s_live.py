"""The Kubernetes pod's server, run here: the Deployment's container command with the
ConfigMap (and the optional Secret) as its environment, probed the way the kubelet would.

Translation (pod -> here): `/models` (the PVC mount) -> a tmp model repository; the
container ports 8000 / 50051 -> free ports on 127.0.0.1 (`VGIGA_HOST`); the Secret
`vgiga-control` -> a random token; `vgiga` -> this venv's entry point.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import time
from pathlib import Path

import grpc
from deployfiles import REPO, free_port, http_get, k8s_object, vgiga_executable
from grpc_health.v1 import health_pb2, health_pb2_grpc


def test_pod_command_and_config_serve_and_drain(tmp_path: Path) -> None:
    from vgiga.checkpoint import save_random_checkpoint

    dep = k8s_object("Deployment", "vgiga-server")
    pod = dep["spec"]["template"]["spec"]
    (ctr,) = pod["containers"]
    config = k8s_object("ConfigMap", ctr["envFrom"][0]["configMapRef"]["name"])["data"]
    ports = {p["name"]: p["containerPort"] for p in ctr["ports"]}
    local = {ports["http"]: free_port(), ports["grpc"]: free_port()}
    models = tmp_path / "models"
    save_random_checkpoint(models / "vgiga" / "1", "vgiga", seed=0)

    env = {k: str(v) for k, v in config.items()}
    assert env["VGIGA_MODELS"] == "/models"
    env["VGIGA_MODELS"] = str(models)
    env["VGIGA_HTTP_PORT"] = str(local[int(env["VGIGA_HTTP_PORT"])])
    env["VGIGA_GRPC_PORT"] = str(local[int(env["VGIGA_GRPC_PORT"])])
    (token_env,) = [e["name"] for e in ctr["env"] if "secretKeyRef" in e.get("valueFrom", {})]
    env.update({token_env: secrets.token_hex(8), "VGIGA_HOST": "127.0.0.1",
                "PATH": os.environ["PATH"], "HOME": str(tmp_path)})
    argv = [vgiga_executable() if a == "vgiga" else a for a in ctr["command"]]
    log = tmp_path / "server.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        def url(probe: str) -> str:
            get = ctr[probe]["httpGet"]
            return f"http://127.0.0.1:{local[ports[get['port']]]}{get['path']}"

        startup = ctr["startupProbe"]
        deadline = time.monotonic() + startup["periodSeconds"] * startup["failureThreshold"]
        while http_get(url("startupProbe"), startup["timeoutSeconds"])[0] != 200:
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.2)
        for probe in ("livenessProbe", "readinessProbe"):
            assert http_get(url(probe), ctr[probe]["timeoutSeconds"])[0] == 200, probe
        scrape = dep["spec"]["template"]["metadata"]["annotations"]
        status, body = http_get(f"http://127.0.0.1:{local[int(scrape['prometheus.io/port'])]}"
                                f"{scrape['prometheus.io/path']}")
        assert status == 200 and b"vgiga_requests_total" in body
        with grpc.insecure_channel(f"127.0.0.1:{local[ports['grpc']]}") as channel:
            health = health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(), timeout=10)
        assert health.status == health_pb2.HealthCheckResponse.SERVING

        # Termination as the kubelet does it: preStop sleep, then SIGTERM, then the rest
        # of terminationGracePeriodSeconds before SIGKILL.
        budget = pod["terminationGracePeriodSeconds"] - ctr["lifecycle"]["preStop"]["sleep"][
            "seconds"]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=budget) == 0, log.read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
