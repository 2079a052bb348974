"""Hot swap: a new version loads, warms and verifies before it takes traffic, under
concurrent load, with no request lost and every response naming (and matching the digest
of) the version that made it; bad checkpoints are refused with the reason and the serving
version keeps answering; SIGHUP rescans; SIGTERM drains."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from serverproc import FAST, Server, metric, start_server, write_version

from vgiga_client import Client, VgigaError
from vgiga_proto import vgiga_pb2, vgiga_pb2_grpc

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def digest(version_dir: Path) -> str:
    return hashlib.sha256((version_dir / "model.safetensors").read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def swap_repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("swap-models")
    write_version(root, "vgiga", 1, seed=0)
    return root


@pytest.fixture(scope="module")
def server(swap_repo: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    # Settings from the environment, as a deployment gives them.
    s = start_server(swap_repo, tmp_path_factory.mktemp("log") / "server.log",
                     env={"VGIGA_CONTROL_TOKEN": TOKEN, "VGIGA_WORKERS": "1"})
    yield s
    s.stop()


class Load:
    """Client threads on every transport that detect until stopped, recording each answer
    (start time, version, digest) or failure."""

    def __init__(self, server: Server, tsdf: np.ndarray) -> None:
        self.stop = threading.Event()
        self.answers: list[tuple[float, int, str]] = []
        self.failures: list[str] = []
        self.lock = threading.Lock()
        clients = [Client(server.url), Client(server.url, encoding="json"), Client(server.grpc)]
        self.threads = [threading.Thread(target=self._loop, args=(c, tsdf), daemon=True)
                        for c in clients]

    def _loop(self, client: Client, tsdf: np.ndarray) -> None:
        with client:
            while not self.stop.is_set():
                t = time.monotonic()
                try:
                    r = client.detect(tsdf, **FAST)
                except VgigaError as exc:
                    with self.lock:
                        self.failures.append(f"{type(exc).__name__}: {exc}")
                    continue
                with self.lock:
                    self.answers.append((t, r.model.version, r.model.digest))

    def wait_for(self, enough: Callable[[list], bool], timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if enough(self.answers):
                    return
            time.sleep(0.05)
        raise AssertionError(f"load did not get there in {timeout} s: {self.answers[-5:]}")

    def __enter__(self) -> Load:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(60)


def wait_engine_holds(server: Server, n: int, busy: threading.Thread,
                      timeout: float = 60.0) -> None:
    """Wait until the server's engine holds at least `n` requests (queued or running, as
    `vgiga_queued_requests` on /metrics reports it): a request counts there only once its
    model version is resolved. Fails if `busy` (the request awaited) ends first."""
    end = time.monotonic() + timeout
    with httpx.Client(base_url=server.url, timeout=30) as c:
        while metric(c.get("/metrics").text, "vgiga_queued_requests") < n:
            assert busy.is_alive(), "the request ended before it was seen in the engine"
            assert time.monotonic() < end, f"the engine never held {n} requests"
            time.sleep(0.01)


def reload(server: Server, headers: dict | None = None) -> httpx.Response:
    return httpx.post(f"{server.url}/models/vgiga/reload", timeout=120,
                      headers=AUTH if headers is None else headers)


def test_hot_swap_under_load_loses_no_request(server: Server, swap_repo: Path,
                                             tsdf: np.ndarray) -> None:
    digests = {1: digest(swap_repo / "vgiga" / "1")}
    slow: dict = {}

    def slow_request() -> None:
        with Client(server.url) as c:
            slow["resp"] = c.detect(tsdf, num_samples=48, max_grasps=2, min_quality=0.0)

    with Load(server, tsdf) as load:
        load.wait_for(lambda answers: len(answers) >= 3)  # version 1 answers under load
        digests[2] = digest(write_version(swap_repo, "vgiga", 2, seed=1))
        in_flight = threading.Thread(target=slow_request)
        in_flight.start()
        # it has reached the engine, so resolved its version: the three load threads
        # hold at most one request each there, the fourth is this one
        wait_engine_holds(server, 4, in_flight)
        r = reload(server)
        swapped_at = time.monotonic()
        assert r.status_code == 200, r.text
        assert {"version": 2, "status": "loaded"} in r.json()["changes"]
        load.wait_for(lambda answers: sum(v == 2 for _, v, _ in answers) >= 6)
    in_flight.join(60)

    assert load.failures == []
    assert {v for _, v, _ in load.answers} == {1, 2}
    assert all(d == digests[v] for _, v, d in load.answers)
    assert all(v == 2 for t, v, _ in load.answers if t > swapped_at)
    assert slow["resp"].model.version == 1  # started before the swap, finished on version 1
    with Client(server.grpc) as c:
        assert c.detect(tsdf, version=1, **FAST).model.digest == digests[1]
        assert c.models().models[0].latest_version == 2


def _corrupt(d: Path) -> None:
    w = d / "model.safetensors"
    w.write_bytes(os.urandom(w.stat().st_size))


def _wrong_shapes(d: Path) -> None:
    from safetensors.torch import load_file, save_file

    tensors = load_file(str(d / "model.safetensors"))
    key = sorted(k for k, t in tensors.items() if t.ndim >= 1)[0]
    t = tensors[key]
    tensors[key] = t.new_zeros((t.shape[0] + 1, *t.shape[1:]))
    save_file(tensors, str(d / "model.safetensors"))
    card = json.loads((d / "model_card.json").read_text())
    card["sha256"] = digest(d)  # consistent card, so the shape check itself must refuse it
    (d / "model_card.json").write_text(json.dumps(card))


def _missing_file(d: Path) -> None:
    (d / "model.safetensors").unlink()


def _pickle(d: Path) -> None:
    (d / "model.safetensors").unlink()
    (d / "model.pt").write_bytes(pickle.dumps({"weights": [1, 2, 3]}))


def _other_models(d: Path) -> None:
    card = json.loads((d / "model_card.json").read_text())
    card["name"] = "giga"  # a version of another model, copied into this one's folder
    (d / "model_card.json").write_text(json.dumps(card))


def _no_card(d: Path) -> None:
    (d / "model_card.json").unlink()


BAD: dict[str, tuple[Callable[[Path], None], str]] = {
    "another model's": (_other_models, "says it is a version of model 'giga'"),
    "no card": (_no_card, "missing model_card.json"),
    "corrupt": (_corrupt, "model.safetensors"),
    "wrong shapes": (_wrong_shapes, "shape"),
    "missing file": (_missing_file, "missing model.safetensors"),
    "pickle": (_pickle, "pickle"),
}


@pytest.mark.parametrize("flavour", list(BAD))
def test_bad_checkpoint_is_refused_and_serving_continues(
        flavour: str, server: Server, swap_repo: Path, tsdf: np.ndarray) -> None:
    mutate, reason = BAD[flavour]
    model_dir = swap_repo / "vgiga"
    staging = model_dir / ".staging-3"
    shutil.copytree(model_dir / "2", staging)
    mutate(staging)
    os.replace(staging, model_dir / "3")
    try:
        with Load(server, tsdf) as load:
            load.wait_for(lambda answers: len(answers) >= 2)
            r = reload(server)
            n = len(load.answers)
            load.wait_for(lambda answers: len(answers) >= n + 3)
        assert r.status_code == 409, r.text
        body = r.json()
        assert body["error"]["code"] == "checkpoint_rejected"
        assert reason in body["error"]["message"]
        assert {"version": 3, "status": "rejected"}.items() <= body["changes"][-1].items()
        assert reason in body["changes"][-1]["reason"]
        assert body["model"]["latest_version"] == 2
        assert load.failures == [] and load.answers
        assert all(v == 2 for _, v, _ in load.answers)
        with grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch:
            with pytest.raises(grpc.RpcError) as e:
                vgiga_pb2_grpc.GraspDetectionStub(ch).ReloadModel(
                    vgiga_pb2.ReloadModelRequest(name="vgiga"), timeout=120,
                    metadata=[("authorization", f"Bearer {TOKEN}")])
            assert e.value.code() == grpc.StatusCode.FAILED_PRECONDITION
            assert reason in e.value.details()
    finally:
        shutil.rmtree(model_dir / "3")


def test_control_needs_the_token(server: Server) -> None:
    assert reload(server, {"Authorization": "Bearer wrong"}).status_code == 401
    assert reload(server, {}).status_code == 401
    with grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch:
        with pytest.raises(grpc.RpcError) as e:
            vgiga_pb2_grpc.GraspDetectionStub(ch).ReloadModel(
                vgiga_pb2.ReloadModelRequest(name="vgiga"), timeout=30)
        assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
        ok = vgiga_pb2_grpc.GraspDetectionStub(ch).ReloadModel(
            vgiga_pb2.ReloadModelRequest(name="vgiga"), timeout=120,
            metadata=[("authorization", f"Bearer {TOKEN}")])
        assert {c.status for c in ok.changes} == {"unchanged"}
    r = httpx.post(f"{server.url}/models/nope/reload", headers=AUTH, timeout=30)
    assert r.status_code == 404


def test_sighup_rescans_the_repository(server: Server, swap_repo: Path,
                                       tsdf: np.ndarray) -> None:
    d4 = digest(write_version(swap_repo, "vgiga", 4, seed=4))
    server.signal(signal.SIGHUP)
    end = time.monotonic() + 60
    with Client(server.url) as c:
        while c.model("vgiga").latest_version != 4:
            assert time.monotonic() < end, "SIGHUP did not load version 4"
            time.sleep(0.1)
        resp = c.detect(tsdf, **FAST)
    assert (resp.model.version, resp.model.digest) == (4, d4)


def test_a_partial_reload_says_what_it_applied(server: Server, swap_repo: Path) -> None:
    """One version rejected, another loaded: the 409 must not claim nothing changed."""
    model_dir = swap_repo / "vgiga"
    (model_dir / "7").mkdir()
    (model_dir / "7" / "config.json").write_text("{}")
    write_version(swap_repo, "vgiga", 5, seed=5)
    try:
        r = reload(server)
        assert r.status_code == 409, r.text
        message = r.json()["error"]["message"]
        assert "version 7: " in message and "missing model.safetensors" in message
        assert "the other changes were applied (version 5 loaded)" in message, message
        assert "unchanged" not in message
        assert r.json()["model"]["latest_version"] == 5
    finally:
        shutil.rmtree(model_dir / "7")
        shutil.rmtree(model_dir / "5")
    r = reload(server)
    assert r.status_code == 200 and {"version": 5, "status": "removed"} in [
        {k: c[k] for k in ("version", "status")} for c in r.json()["changes"]]


def _health(server: Server) -> set[int]:
    with grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch:
        stub = health_pb2_grpc.HealthStub(ch)
        return {stub.Check(health_pb2.HealthCheckRequest(service=name), timeout=10).status
                for name in ("", "vgiga.v1.GraspDetection", "inference.GRPCInferenceService")}


def test_readiness_and_grpc_health_follow_a_control_reload(tmp_path: Path) -> None:
    """A load balancer that health-checks gRPC must see what /readyz sees after a reload
    through the API, both ways (it used to change only at start, SIGHUP and drain); and a
    default model that is not in the repository yet means not ready, not a crash."""
    repo = tmp_path / "models"
    write_version(repo, "vgiga", 1, seed=0)
    parked = tmp_path / "parked"
    os.replace(repo / "vgiga", parked)
    (repo / "giga").mkdir()
    write_version(repo, "giga", 1, seed=0, model="giga")
    (repo / "default").write_text("vgiga\n")
    s = start_server(repo, tmp_path / "server.log", env={"VGIGA_CONTROL_TOKEN": TOKEN})
    serving, not_serving = ({health_pb2.HealthCheckResponse.SERVING},
                            {health_pb2.HealthCheckResponse.NOT_SERVING})
    try:
        r = httpx.get(f"{s.url}/readyz", timeout=10)
        assert r.status_code == 503 and "'vgiga' is not in the repository" in r.json()["reason"]
        assert _health(s) == not_serving
        os.replace(parked, repo / "vgiga")
        r = httpx.post(f"{s.url}/models/vgiga/reload", headers=AUTH, timeout=120)
        assert r.status_code == 200, r.text
        assert httpx.get(f"{s.url}/readyz", timeout=10).status_code == 200
        assert _health(s) == serving
        os.replace(repo / "vgiga", parked)
        r = httpx.post(f"{s.url}/models/vgiga/reload", headers=AUTH, timeout=120)
        assert r.status_code == 200, r.text
        assert httpx.get(f"{s.url}/readyz", timeout=10).status_code == 503
        assert _health(s) == not_serving
    finally:
        s.stop()


def test_sigterm_drains_requests_in_flight(server: Server, tsdf: np.ndarray) -> None:
    result: dict = {}

    def slow_request() -> None:
        with Client(server.url) as c:
            result["resp"] = c.detect(tsdf, num_samples=48, max_grasps=2, min_quality=0.0)

    t = threading.Thread(target=slow_request)
    t.start()
    wait_engine_holds(server, 1, t)  # in flight: past the draining check, in the engine
    server.signal(signal.SIGTERM)
    t.join(60)
    assert result["resp"].model.version == 4
    assert server.proc.wait(30) == 0
    with pytest.raises(httpx.TransportError):
        httpx.get(f"{server.url}/healthz", timeout=5)
