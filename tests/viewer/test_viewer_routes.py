"""The viewer's HTTP routes on a real server: the page, its assets, the examples, the
switch that turns it off, and the vendored three.js with its licence."""

from __future__ import annotations

import gzip
import io
import json
import re
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from browserlib import REPO

from vgiga_service.settings import Settings
from vgiga_service.viewer import ASSETS, EXAMPLES

sys.path.insert(0, str(REPO / "tests" / "service"))
from serverproc import start_server, write_version


def test_page_assets_and_examples_are_served(viewer_server) -> None:
    url = viewer_server.url
    page = httpx.get(f"{url}/viewer")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in page.headers["content-security-policy"]
    # Every asset the page names is served from this server.
    for ref in re.findall(r'(?:src|href)="([^"]+)"', page.text):
        if ref.startswith("data:"):
            continue
        assert "//" not in ref, f"the page names an outside URL {ref}"
        r = httpx.get(f"{url}/{ref}")
        assert r.status_code == 200, ref
    slash = httpx.get(f"{url}/viewer/?example=pile", follow_redirects=True)
    assert slash.url.path == "/viewer" and slash.url.query == b"example=pile"
    js = httpx.get(f"{url}/viewer/assets/viewer.js").text
    assert re.search(r'from "\./vendor/three\.min\.js"', js)
    assert httpx.get(f"{url}/viewer/assets/vendor/three.min.js").status_code == 200
    assert httpx.get(f"{url}/viewer/assets/nope.js").status_code == 404

    listed = httpx.get(f"{url}/viewer/examples").json()["examples"]
    names = [e["name"] for e in listed]
    assert {"pile", "packed"} <= set(names)
    for e in listed:
        assert e["command"].startswith(f"vgiga scene --kind {e['kind']} --seed {e['seed']}")
        for accept in ("gzip", "identity"):
            r = httpx.get(f"{url}/viewer/examples/{e['name']}.npy",
                          headers={"Accept-Encoding": accept})
            assert r.status_code == 200 and r.headers["content-type"] == "application/x-npy"
            grid = np.load(io.BytesIO(r.content), allow_pickle=False)
            assert grid.shape == (40, 40, 40) and grid.dtype == np.float32
            assert int((grid > 0).sum()) == e["observed_voxels"]
        # The example is a valid detect request as it is.
        d = httpx.post(f"{url}/detect", content=r.content,
                       headers={"Content-Type": "application/x-npy"}, timeout=60)
        assert d.status_code == 200, d.text
    missing = httpx.get(f"{url}/viewer/examples/nope.npy")
    assert missing.status_code == 404
    assert "known: " in missing.json()["error"]["message"]


@pytest.mark.quick
def test_examples_are_small_and_lossless() -> None:
    index = json.loads((EXAMPLES / "index.json").read_text())
    for e in index["examples"]:
        packed = (EXAMPLES / e["file"]).read_bytes()
        assert len(packed) < 100_000, f"{e['file']} is {len(packed)} bytes"
        grid = np.load(io.BytesIO(gzip.decompress(packed)), allow_pickle=False)
        assert grid.dtype == np.float32 and grid.min() >= 0 and grid.max() <= 1


@pytest.mark.quick
def test_vendored_three_is_pinned_with_its_licence() -> None:
    vendor = ASSETS / "vendor"
    version = (vendor / "THREE_VERSION").read_text().strip()
    script = (REPO / "scripts" / "refresh_three.sh").read_text()
    assert f"THREE_VERSION={version}\n" in script
    assert (vendor / "three.min.js").read_text().startswith(f"/* three.js {version} ")
    assert "MIT License" in (vendor / "LICENSE-three.txt").read_text()
    assert (vendor / "three.min.js").stat().st_size < 800_000
    # Every three.js name the page imports is one the bundle was built to export.
    js = (ASSETS / "viewer.js").read_text()
    imported = re.search(r"import \{([^}]*)\} from \"\./vendor/three\.min\.js\"", js)
    entry = (REPO / "scripts" / "three_entry.js").read_text()
    exported = set(re.findall(r"\b[A-Z]\w+\b", entry))
    names = {n.strip() for n in imported.group(1).split(",") if n.strip()}
    assert names <= exported, sorted(names - exported)


def test_viewer_switch_setting() -> None:
    assert Settings.from_env({}).viewer is True
    assert Settings.from_env({"VGIGA_VIEWER": "0"}).viewer is False
    assert Settings.from_env({"VGIGA_VIEWER": "on"}).viewer is True
    with pytest.raises(ValueError, match="VGIGA_VIEWER='maybe' is not a switch"):
        Settings.from_env({"VGIGA_VIEWER": "maybe"})
    out = subprocess.run([sys.executable, "-m", "vgiga_cli", "serve", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "--no-viewer" in out


@pytest.mark.parametrize("how", ["env", "flag"])
def test_viewer_off(tmp_path: Path, how: str) -> None:
    repo = tmp_path / "models"
    write_version(repo, "vgiga", 1, seed=0)
    args, env = (("--no-viewer",), None) if how == "flag" else ((), {"VGIGA_VIEWER": "0"})
    s = start_server(repo, tmp_path / "server.log", "--grpc-port", "-1", *args, env=env)
    try:
        for path in ("/viewer", "/viewer/examples", "/viewer/assets/viewer.js"):
            r = httpx.get(f"{s.url}{path}")
            assert r.status_code == 404, path
        assert httpx.get(f"{s.url}/readyz").status_code == 200
    finally:
        s.stop()
