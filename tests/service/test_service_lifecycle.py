"""A real server over a repository with every bad folder of the findings on disk: it
opens its ports at once, comes up ready on the good versions, reports the bad ones, and
a hostile version deployed while it runs is refused in seconds without touching its
memory while another model reloads. Also: OIP not-found answers, the control API's
Bearer scheme, TLS on both ports, and start-up failures that name what is wrong."""

from __future__ import annotations

import datetime
import ipaddress
import os
import pickle
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from serverproc import FAST, Server, demo_grid, metric, start_server, write_version
from test_service_repository import hostile_copy

from vgiga_client import Client
from vgiga_proto import oip_pb2, oip_pb2_grpc

TOKEN = "lifecycle-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
BAD_FOLDERS = ("05", "²")


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS")


@pytest.fixture(scope="module")
def bad_repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """vgiga/1 good; vgiga/2-4 the hostile configs; vgiga/6 a pickle named `weights`;
    folders `05` (a copy of version 1's files) and `²`; giga/1 good."""
    root = tmp_path_factory.mktemp("models")
    good = write_version(root, "vgiga", 1, seed=0)
    for version, key in ((2, "mask_dilation"), (3, "hidden"), (4, "unet_depth")):
        hostile_copy(good, root / "vgiga" / str(version), key)
    shutil.copytree(good, root / "vgiga" / "6")
    (root / "vgiga" / "6" / "weights").write_bytes(pickle.dumps({"w": 1}, protocol=4))
    shutil.copytree(good, root / "vgiga" / "05")
    (root / "vgiga" / "²").mkdir()
    write_version(root, "giga", 1, seed=0, model="giga")
    (root / "default").write_text("vgiga\n")
    return root


@pytest.fixture(scope="module")
def bad_server(bad_repo: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start_server(bad_repo, tmp_path_factory.mktemp("log") / "server.log",
                     "--log-level", "info", env={"VGIGA_CONTROL_TOKEN": TOKEN})
    yield s
    s.stop()


def test_a_server_with_every_bad_folder_on_disk_comes_up_ready_on_the_good_versions(
        bad_server: Server, tsdf: object) -> None:
    events = [line for line in bad_server.lines if line.startswith("{")]
    assert '"event": "listening"' in events[0] and '"ready": false' in events[0]
    assert any('"event": "ready"' in e for e in events[1:])  # after the ports opened
    c = httpx.Client(base_url=bad_server.url, timeout=60)
    assert c.get("/readyz").json()["status"] == "ready"
    models = c.get("/models").json()
    served = {m["name"]: [v["version"] for v in m["versions"]] for m in models["models"]}
    assert served == {"vgiga": [1], "giga": [1]}
    rejected = {r["version"]: r["reason"] for r in models["rejected"]}
    assert sorted(rejected) == [2, 3, 4, 6]
    assert "mask_dilation must be in [0, 40], got 1000000000" in rejected[2]
    assert "hidden must be in [1, 1024], got 16384" in rejected[3]
    assert "unet_depth must be in [1, 4], got 12" in rejected[4]
    assert "'weights' (a pickle (protocol 4))" in rejected[6]
    assert sorted(f["folder"] for f in models["skipped_folders"]) == sorted(BAD_FOLDERS)
    log = bad_server.log.read_text()
    for folder in BAD_FOLDERS:
        assert f"skipping the folder {folder!r}" in log
    assert "model vgiga version 3 at" in log and "rejected: " in log
    metrics = c.get("/metrics").text
    for v in (2, 3, 4, 6):
        assert f'vgiga_model_version_rejected{{model="vgiga",version="{v}"}} 1.0' in metrics
    with Client(bad_server.url) as sdk:
        assert sdk.detect(tsdf, version=1, **FAST).model.version == 1
        assert sdk.detect(tsdf, model="giga", **FAST).model.name == "giga"


def test_oip_ready_and_metadata_of_an_unknown_model_or_version_are_not_found(
        bad_server: Server) -> None:
    c = httpx.Client(base_url=bad_server.url, timeout=30)
    for path in ("/v2/models/nope/ready", "/v2/models/nope", "/v2/models/vgiga/versions/2/ready",
                 "/v2/models/vgiga/versions/2", "/v2/models/vgiga/versions/99/ready"):
        r = c.get(path)
        assert r.status_code == 404, (path, r.text)
        assert "error" in r.json()
    assert c.get("/v2/models/vgiga/versions/1/ready").json() == {"name": "vgiga", "ready": True}
    with grpc.insecure_channel(f"127.0.0.1:{bad_server.grpc_port}") as ch:
        stub = oip_pb2_grpc.GRPCInferenceServiceStub(ch)
        assert stub.ModelReady(oip_pb2.ModelReadyRequest(name="vgiga", version="1"),
                               timeout=30).ready
        for call, req in ((stub.ModelReady, oip_pb2.ModelReadyRequest(name="nope")),
                          (stub.ModelReady, oip_pb2.ModelReadyRequest(name="vgiga",
                                                                      version="3")),
                          (stub.ModelMetadata, oip_pb2.ModelMetadataRequest(name="nope"))):
            with pytest.raises(grpc.RpcError) as e:
                call(req, timeout=30)
            assert e.value.code() is grpc.StatusCode.NOT_FOUND, e.value.details()


@pytest.mark.parametrize("header", [TOKEN, f"Token {TOKEN}", f"Basic {TOKEN}", "Bearer",
                                    f"Bearer{TOKEN}", f"Bearer {TOKEN}x"])
def test_the_control_token_needs_the_bearer_scheme(bad_server: Server, header: str) -> None:
    r = httpx.post(f"{bad_server.url}/models/giga/reload", headers={"Authorization": header},
                   timeout=30)
    assert r.status_code == 401, r.text
    with grpc.insecure_channel(f"127.0.0.1:{bad_server.grpc_port}") as ch:
        from vgiga_proto import vgiga_pb2, vgiga_pb2_grpc

        stub = vgiga_pb2_grpc.GraspDetectionStub(ch)
        with pytest.raises(grpc.RpcError) as e:
            stub.ReloadModel(vgiga_pb2.ReloadModelRequest(name="giga"), timeout=30,
                             metadata=(("authorization", header),))
        assert e.value.code() is grpc.StatusCode.UNAUTHENTICATED


def test_a_hostile_version_is_refused_in_seconds_while_another_model_reloads(
        bad_server: Server, bad_repo: Path, tsdf: object) -> None:
    """Deployed while the server runs: refused within seconds, the server's memory within
    300 MB of its level before, version 1 serving throughout, and giga's new version
    loading at the same time (each model has its own lock)."""
    c = httpx.Client(base_url=bad_server.url, timeout=120)
    before = _rss_kb(bad_server.proc.pid)
    peak = [before]
    done = threading.Event()

    def sample() -> None:
        while not done.wait(0.02):
            peak[0] = max(peak[0], _rss_kb(bad_server.proc.pid))

    sampler = threading.Thread(target=sample)
    sampler.start()
    giga_reply: dict = {}

    def reload_giga() -> None:
        giga_reply["r"] = c.post("/models/giga/reload", headers=AUTH)

    try:
        for version, key in ((7, "mask_dilation"), (8, "hidden"), (9, "unet_depth")):
            hostile_copy(bad_repo / "vgiga" / "1", bad_repo / "vgiga" / str(version), key)
            if version == 7:
                write_version(bad_repo, "giga", 2, seed=3, model="giga")
                other = threading.Thread(target=reload_giga)
                other.start()
            t0 = time.monotonic()
            r = c.post("/models/vgiga/reload", headers=AUTH)
            took = time.monotonic() - t0
            assert r.status_code == 409, r.text
            assert f"version {version}: " in r.json()["error"]["message"]
            assert f"{key} must be in" in r.json()["error"]["message"]
            assert took < 10.0, took
            with Client(bad_server.url) as sdk:
                assert sdk.detect(tsdf, version=1, **FAST).model.version == 1
        other.join(240)
    finally:
        done.set()
        sampler.join()
    assert giga_reply["r"].status_code == 200, giga_reply["r"].text
    assert [v["version"] for v in c.get("/models/giga").json()["versions"]] == [1, 2]
    assert (peak[0] - before) / 1024 < 300, (before, peak[0])
    assert c.get("/readyz").status_code == 200


# --- callers that go away -------------------------------------------------------------


def test_requests_whose_callers_went_away_are_dropped_unseen(bad_server: Server) -> None:
    """While the worker is busy with a long detect, three requests queue behind it: an HTTP
    client that closes its connection, a gRPC call cancelled, a gRPC call whose deadline
    passes. None is computed: the dropped-work counter rises by three and the encoder
    runs one batch (the busy request) in all that time."""
    from vgiga_proto import vgiga_pb2, vgiga_pb2_grpc

    c = httpx.Client(base_url=bad_server.url, timeout=120)
    dropped = 'vgiga_dropped_requests_total{reason="cancelled"}'
    before = c.get("/metrics").text
    grid = np.ones((40, 40, 40), np.float32)  # every voxel a grasp centre: a long detect
    busy_done = threading.Event()

    def busy() -> None:
        with Client(bad_server.url, timeout=300) as sdk:
            sdk.detect(grid, num_samples=24, max_grasps=1, min_quality=0.0, seed=1)
        busy_done.set()

    worker = threading.Thread(target=busy)
    worker.start()

    def queued() -> float:
        return metric(c.get("/metrics").text, "vgiga_queued_requests")

    while queued() < 1:  # the busy request has reached the engine
        assert not busy_done.wait(0.02)
    small = demo_grid()
    body = small.tobytes()
    sock = socket.create_connection(("127.0.0.1", bad_server.http_port))
    sock.sendall(b"POST /detect?num_samples=1&seed=2 HTTP/1.1\r\nHost: x\r\n"
                 b"Content-Type: application/octet-stream\r\n"
                 + f"Content-Length: {len(body)}\r\n\r\n".encode() + body)
    ch = grpc.insecure_channel(f"127.0.0.1:{bad_server.grpc_port}")
    stub = vgiga_pb2_grpc.GraspDetectionStub(ch)
    req = vgiga_pb2.DetectRequest(tsdf=vgiga_pb2.Tsdf(shape=[40, 40, 40], dtype="float32",
                                                      data=body), num_samples=1, seed=3)
    cancelled = stub.Detect.future(req, timeout=300)
    expiring = stub.Detect.future(req, timeout=0.5)
    while queued() < 4:
        assert not busy_done.wait(0.02), "the busy request ended before the others queued"
    sock.close()
    cancelled.cancel()
    with pytest.raises(grpc.RpcError) as e:
        expiring.result()
    assert e.value.code() is grpc.StatusCode.DEADLINE_EXCEEDED
    assert not busy_done.is_set(), "the busy request ended before the deadline passed"
    worker.join(300)
    ch.close()
    after = c.get("/metrics").text
    assert metric(after, dropped) - metric(before, dropped) == 3
    batches = "vgiga_batch_size_count"
    assert metric(after, batches) - metric(before, batches) == 1


# --- TLS --------------------------------------------------------------------------------


def _self_signed(where: Path) -> tuple[Path, Path]:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([
                x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    cert_path, key_path = where / "server.crt", where / "server.key"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    os.chmod(key_path, 0o600)
    return cert_path, key_path


def test_tls_on_both_ports_from_a_certificate_and_key(repo: Path, tmp_path: Path) -> None:
    import ssl

    cert, key = _self_signed(tmp_path)
    s = start_server(repo, tmp_path / "server.log", "--tls-cert", str(cert), "--tls-key",
                     str(key), wait_for="ready")
    try:
        trust = ssl.create_default_context(cafile=str(cert))
        r = httpx.get(f"https://127.0.0.1:{s.http_port}/readyz", verify=trust, timeout=30)
        assert r.json()["status"] == "ready"
        with pytest.raises(httpx.TransportError):  # plaintext is not served
            httpx.get(f"http://127.0.0.1:{s.http_port}/healthz", timeout=10)
        creds = grpc.ssl_channel_credentials(root_certificates=cert.read_bytes())
        with grpc.secure_channel(f"localhost:{s.grpc_port}", creds) as ch:
            stub = oip_pb2_grpc.GRPCInferenceServiceStub(ch)
            assert stub.ServerReady(oip_pb2.ServerReadyRequest(), timeout=30).ready
        with grpc.insecure_channel(f"127.0.0.1:{s.grpc_port}") as ch:
            stub = oip_pb2_grpc.GRPCInferenceServiceStub(ch)
            with pytest.raises(grpc.RpcError) as e:
                stub.ServerLive(oip_pb2.ServerLiveRequest(), timeout=5)
            assert e.value.code() in (grpc.StatusCode.UNAVAILABLE,
                                      grpc.StatusCode.DEADLINE_EXCEEDED)
    finally:
        s.stop()


# --- start-up failures ------------------------------------------------------------------


@pytest.mark.parametrize(("args", "code", "message"), [
    (["--grpc-port", "{busy}"], 1, "the gRPC server cannot listen on 127.0.0.1:{busy}"),
    (["--http-port", "{busy}"], 1, "the HTTP server cannot listen on 127.0.0.1:{busy}"),
    (["--models", "{tmp}/a-file"], 2, "{tmp}/a-file is not a directory"),
    (["--tls-cert", "{tmp}/a-file"], 2, "--tls-cert / VGIGA_TLS_CERT and --tls-key"),
    (["--tls-cert", "{tmp}/a-file", "--tls-key", "{tmp}/none"], 2,
     "--tls-key / VGIGA_TLS_KEY: {tmp}/none is not a readable file"),
])
def test_start_up_failures_are_loud_and_name_what_is_wrong(
        args: list[str], code: int, message: str, tmp_path: Path) -> None:
    (tmp_path / "a-file").write_text("x")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        argv = [a.format(tmp=tmp_path, busy=port) for a in args]
        r = subprocess.run([sys.executable, "-m", "vgiga_cli", "serve", "--host", "127.0.0.1",
                            "--http-port", "0", "--models", str(tmp_path), *argv],
                           capture_output=True, text=True, timeout=120)
    finally:
        busy.close()
    assert r.returncode == code, r.stderr
    assert message.format(tmp=tmp_path, busy=port) in r.stderr
    assert "Traceback" not in r.stderr

