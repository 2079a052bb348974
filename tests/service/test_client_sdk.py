"""The client side: importing the SDK pulls in no torch; `vgiga detect` / `vgiga models`
print what the server answered; the curl and Node examples work against a live server."""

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

from vgiga_client import Client, Grasp, InvalidRequest, Quaternion, Vec3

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
    return _run(sys.executable, "-m", "vgiga.cli", *args)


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
