"""The client side: importing the SDK pulls in no torch; `vgiga detect` / `vgiga models`
print what the server answered; the curl, Node and C++ examples work against a live
server."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from serverproc import FAST, Server

from vgiga_client import Client, DeadlineExceeded, Grasp, InvalidRequest, Quaternion, Vec3

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "client" / "examples"


def _run(*cmd: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, **(env or {})))


@pytest.fixture(scope="module")
def npy(tsdf: np.ndarray, tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("tsdf") / "tsdf.npy"
    np.save(p, tsdf)
    return p


@pytest.fixture(scope="module")
def expected(server: Server, tsdf: np.ndarray) -> list[Grasp]:
    with Client(server.url) as c:
        return c.detect(tsdf, **FAST).grasps


def test_importing_the_client_does_not_import_torch() -> None:
    code = ("import sys, vgiga_client, vgiga_client.cli, vgiga_client.commands; "
            "bad = [m for m in ('torch', 'fastapi', 'pybullet', 'vgiga_service') "
            "if m in sys.modules]; print(bad)")
    r = _run(sys.executable, "-c", code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return _run(sys.executable, "-m", "vgiga_cli", *args)


def test_vgiga_detect_prints_the_ranked_grasps(server: Server, npy: Path,
                                               expected: list[Grasp]) -> None:
    opts = ["--max-grasps", str(FAST["max_grasps"]), "--num-samples", str(FAST["num_samples"]),
            "--min-quality", "0", "--seed", str(FAST["seed"])]
    for server_args in (["--server", server.url], ["--server", server.grpc, "--grpc"]):
        r = _cli("detect", str(npy), *server_args, "--json", *opts)
        assert r.returncode == 0, r.stderr
        grasps = json.loads(r.stdout)["grasps"]
        assert [(tuple(g["position"].values()), g["quality"]) for g in grasps] == \
            [(tuple(g.position), g.quality) for g in expected]
    r = _cli("detect", str(npy), "--server", server.url, *opts)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("model vgiga version 1")
    assert len(lines) == 2 + len(expected)
    assert f"{expected[0].quality:7.4f}" in lines[2]


def test_vgiga_detect_reports_errors(server: Server, npy: Path, tmp_path: Path) -> None:
    r = _cli("detect", str(npy), "--server", server.url, "--max-grasps", "0")
    assert r.returncode == 1 and "invalid_argument" in r.stderr and "max_grasps" in r.stderr
    r = _cli("detect", str(tmp_path / "missing.npy"), "--server", server.url)
    assert r.returncode == 1 and "no such file" in r.stderr


def test_vgiga_detect_reads_a_dataset_scene(server: Server, tsdf: np.ndarray,
                                            tmp_path: Path) -> None:
    np.savez_compressed(tmp_path / "scene.npz", tsdf=tsdf.astype(np.float16))
    r = _cli("detect", str(tmp_path / "scene.npz"), "--server", server.url, "--json",
             "--max-grasps", "2", "--min-quality", "0")
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["grasps"]) == 2


def test_vgiga_models(server: Server) -> None:
    r = _cli("models", "--server", server.url)
    assert r.returncode == 0, r.stderr
    assert "vgiga (default): latest version 1" in r.stdout and "giga:" in r.stdout
    r = _cli("models", "--server", server.grpc, "--json")
    d = json.loads(r.stdout)
    assert d["default_model"] == "vgiga" and {m["name"] for m in d["models"]} == {"vgiga", "giga"}


def test_curl_example(server: Server, npy: Path, expected: list[Grasp]) -> None:
    if shutil.which("curl") is None:
        pytest.skip("curl is not installed")
    query = "&".join(f"{k}={v}" for k, v in FAST.items())
    r = _run("sh", str(EXAMPLES / "curl.sh"), str(npy),
             env={"SERVER": server.url, "QUERY": query})
    assert r.returncode == 0, r.stderr
    grasps = json.loads(r.stdout)["grasps"]
    assert [g["quality"] for g in grasps] == [g.quality for g in expected]


def test_node_example(server: Server, npy: Path, expected: list[Grasp]) -> None:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    args = [node, str(EXAMPLES / "detect.js"), "--server", server.url, "--max-grasps",
            str(FAST["max_grasps"]), "--num-samples", str(FAST["num_samples"]), "--min-quality",
            "0", "--seed", str(FAST["seed"])]
    r = _run(*args, "--json", str(npy))
    assert r.returncode == 0, r.stderr
    body = json.loads(r.stdout)
    assert [(g["pose"]["position"]["x"], g["quality"]) for g in body["grasps"]] == \
        [(g.position.x, g.quality) for g in expected]
    r = _run(*args, str(npy))
    assert r.returncode == 0 and r.stdout.startswith("model vgiga version 1")
    assert len(r.stdout.splitlines()) == 1 + len(expected)
    r = _run(node, str(EXAMPLES / "detect.js"), "--server", server.url, "--max-grasps", "0",
             str(npy))
    assert r.returncode == 1 and "max_grasps" in r.stderr


def test_cpp_example(server: Server, npy: Path, tsdf: np.ndarray, expected: list[Grasp],
                     tmp_path: Path) -> None:
    """The C++ example builds warning-free and gets the SDK's grasps from a .npy or a raw
    grid file; an error answer is its exit 1 with the server's message."""
    cxx = shutil.which("g++") or shutil.which("clang++")
    if cxx is None:
        pytest.skip("no C++ compiler")
    exe = tmp_path / "detect"
    build = _run(cxx, "-std=c++17", "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                 str(EXAMPLES / "detect.cpp"))
    assert build.returncode == 0, build.stderr
    raw = tmp_path / "tsdf.f32"
    raw.write_bytes(tsdf.astype("<f4").tobytes())
    query = "&".join(f"{k}={v}" for k, v in FAST.items())
    for grid in (npy, raw):
        r = _run(str(exe), "--server", server.url, "--query", query, "--request-id", "cpp-1",
                 "--timeout-ms", "60000", str(grid))
        assert r.returncode == 0, r.stderr
        body = json.loads(r.stdout)
        assert body["request_id"] == "cpp-1"
        assert [(g["pose"]["position"]["x"], g["quality"]) for g in body["grasps"]] == \
            [(g.position.x, g.quality) for g in expected]
    r = _run(str(exe), "--server", server.url, "--query", "max_grasps=0", str(npy))
    assert r.returncode == 1 and "max_grasps" in r.stderr, r.stderr
    raw.write_bytes(b"x" * 100)
    r = _run(str(exe), "--server", server.url, str(raw))
    assert r.returncode == 1 and "100 bytes of grid, expected 256000" in r.stderr


def test_typed_results(server: Server, tsdf: np.ndarray) -> None:
    with Client(server.grpc) as c:
        c.wait_ready(timeout=30)
        assert c.ready()
        resp = c.detect(tsdf, **FAST)
    g = resp.grasps[0]
    assert isinstance(g.position, Vec3) and isinstance(g.orientation, Quaternion)
    m = g.matrix()
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(m[:3, 3], g.position)
    with pytest.raises(InvalidRequest):
        Client(server.url).detect(np.zeros((40, 40, 40), dtype=np.int32))
    with pytest.raises(ValueError, match="gRPC"):
        Client(server.url, transport="grpc")


def _three_clients(server: Server) -> list[Client]:
    return [Client(server.url), Client(server.url, encoding="json"), Client(server.grpc)]


def test_numpy_values_give_the_same_answer_on_every_transport(server: Server,
                                                              tsdf: np.ndarray) -> None:
    fields = dict(seed=np.int64(7), max_grasps=np.int64(4), num_samples=np.int32(2),
                  min_quality=np.float32(0.0), include_mesh=np.bool_(False),
                  origin=np.array([0.1, -0.2, 0.05]), voxel_size=np.float32(0.0075))
    answers = []
    for c in _three_clients(server):
        with c:
            answers.append(c.detect(tsdf, **fields).grasps)
    assert len(answers[0]) == 4
    assert answers[1] == answers[0] and answers[2] == answers[0]  # exactly, float32 voxel too
    assert answers[0][0].position.x > 0.1  # the origin was applied


@pytest.mark.parametrize(("fields", "blamed"), [
    ({"max_grasps": 5.0}, "max_grasps"), ({"max_grasps": "5"}, "max_grasps"),
    ({"max_grasps": True}, "max_grasps"), ({"version": "1"}, "version"),
    ({"include_mesh": "yes"}, "include_mesh"), ({"include_mesh": 1}, "include_mesh"),
    ({"model": 5}, "model"), ({"voxel_size": "0.01"}, "voxel_size"),
    ({"origin": (0, 0)}, "origin"), ({"origin": "0,0,0"}, "origin"), ({"origin": 5}, "origin"),
    ({"seed": 2**63}, "seed"),
])
def test_a_wrong_type_is_invalid_request_naming_the_field_on_every_transport(
        fields: dict, blamed: str, server: Server, tsdf: np.ndarray) -> None:
    messages = set()
    for c in _three_clients(server):
        with c, pytest.raises(InvalidRequest) as e:
            c.detect(tsdf, **fields)
        assert e.value.field == blamed
        messages.add(str(e.value))
    assert len(messages) == 1 and messages.pop().startswith(f"{blamed}: must be")


def test_deadlines_and_client_settings_are_the_same_on_every_transport(
        server: Server, tsdf: np.ndarray) -> None:
    for c in _three_clients(server):
        with c:
            for timeout in (0, -1.0, float("nan")):
                with pytest.raises(DeadlineExceeded, match="deadline passed before"):
                    c.detect(tsdf, **FAST, timeout=timeout)
            with pytest.raises(DeadlineExceeded):  # 1 ns: sent, and over at once
                c.detect(tsdf, **FAST, timeout=1e-9)
            assert c.detect(tsdf, **FAST).grasps  # the client's own default deadline
        with pytest.raises(ValueError, match="this Client is closed"):
            c.detect(tsdf, **FAST)
    with pytest.raises(ValueError, match="retries must be an integer >= 0"):
        Client(server.url, retries=-1)
    with pytest.raises(ValueError, match="gRPC URL but transport='rest'"):
        Client(server.grpc, transport="rest")
    with pytest.raises(ValueError, match="unknown scheme 'ftp'"):
        Client("ftp://localhost:1")


def test_vgiga_detect_names_a_file_it_cannot_read(server: Server, tmp_path: Path) -> None:
    (tmp_path / "empty.npy").write_bytes(b"")
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04x")
    (tmp_path / "text.npy").write_text("not a grid\n")
    for name, says in (("empty.npy", "not a readable"), ("bad.npz", "not a readable"),
                       ("text.npy", "not a readable"), (".", "a directory")):
        r = _cli("detect", str(tmp_path / name), "--server", server.url)
        assert r.returncode == 1, r.stderr
        assert str(tmp_path / name) in r.stderr and says in r.stderr, r.stderr
        assert "Traceback" not in r.stderr


def test_a_reader_that_leaves_early_is_no_traceback(server: Server) -> None:
    p = subprocess.Popen([sys.executable, "-m", "vgiga_cli", "models", "--server", server.url],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()  # as `| head -0` does
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 1
    assert "Traceback" not in err and "BrokenPipe" not in err
