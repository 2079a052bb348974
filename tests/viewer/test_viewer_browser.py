"""The viewer page in headless Chromium against a real `vgiga serve` on the shipped models.

Each test drives the page as a user would (a link, a file, a button) and checks both ends:
what the server answered (the page keeps the response) and what got drawn (the number of
grippers in the 3D scene, and canvas pixels that change with what is shown). Every test
also checks that the page logged no console error and requested nothing outside the
server (the `page` fixture). Screenshots go to docs/images/ when VGIGA_SCREENSHOTS=1.
"""

from __future__ import annotations

import gzip
import json
import math
import os
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from browserlib import REPO, PageLog

from vgiga_service.viewer import EXAMPLES

TIMEOUT_MS = 120_000


def wait_done(pg: Any, log: PageLog) -> dict:
    """Wait until the page finished what it was doing; fail with its error if any."""
    pg.wait_for_function("() => ['ready', 'idle', 'error'].includes(window.vgigaViewer?.status)",
                         timeout=TIMEOUT_MS)
    st = pg.evaluate("() => ({status: vgigaViewer.status, error: vgigaViewer.error})")
    assert st["status"] != "error", st["error"]
    assert not log.errors, log.errors
    return st


def open_viewer(pg: Any, log: PageLog, server: Any, query: str) -> None:
    """Open /viewer with `query` and wait until what the link asks for is done."""
    pg.goto(f"{server.url}/viewer{query}")
    wait_done(pg, log)


def drawn(pg: Any) -> list[dict]:
    """Per view: grippers drawn, grasps in its response, share of non-background pixels."""
    return pg.evaluate("""() => vgigaViewer.views.map((v) => ({
        grippers: v.grippersDrawn, grasps: v.response ? v.response.grasps.length : null,
        coverage: v.coverage(), title: v.titleEl.textContent,
        version: v.response ? v.response.model.version : null}))""")


def coverage_with(pg: Any, box: str, on: bool) -> float:
    """Canvas coverage of view 0 with one 'Show' checkbox set."""
    if pg.is_checked(f"#{box}") != on:
        pg.click(f"#{box}")
    return pg.evaluate("() => vgigaViewer.views[0].coverage()")


def image_with(pg: Any, box: str, on: bool) -> str:
    """View 0's picture (a PNG data URL) with one 'Show' checkbox set."""
    if pg.is_checked(f"#{box}") != on:
        pg.click(f"#{box}")
    return pg.evaluate("() => { const v = vgigaViewer.views[0]; v.render(); "
                       "return v.canvas.toDataURL(); }")


def screenshot(pg: Any, name: str, tmp_path: Path) -> Path:
    """A small palette PNG of the page; into docs/images/ with VGIGA_SCREENSHOTS=1."""
    from PIL import Image

    raw = tmp_path / f"{name}.raw.png"
    pg.screenshot(path=str(raw))
    img = Image.open(raw).convert("RGB").quantize(colors=96)
    dest = (REPO / "docs" / "images" if os.environ.get("VGIGA_SCREENSHOTS") == "1"
            else tmp_path)
    out = dest / f"{name}.png"
    tmp = out.with_suffix(".png.tmp")
    img.save(tmp, format="PNG", optimize=True)
    tmp.replace(out)
    return out


def server_detect(url: str, body: bytes, media: str, **params: Any) -> dict:
    r = httpx.post(f"{url}/detect", content=body, headers={"Content-Type": media},
                   params={k: str(v).lower() if isinstance(v, bool) else str(v)
                           for k, v in params.items()}, timeout=60)
    assert r.status_code == 200, r.text
    return r.json()


def same_grasps(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(
        math.isclose(x["quality"], y["quality"], abs_tol=1e-6)
        and x["center"] == y["center"] and x["sample"] == y["sample"]
        for x, y in zip(a, b, strict=True))


def test_example_link_detects_and_draws(page: tuple[Any, PageLog], viewer_server: Any,
                                        tmp_path: Path) -> None:
    pg, log = page
    open_viewer(pg, log, viewer_server, "?example=pile")
    resp = pg.evaluate("() => vgigaViewer.lastResponse")
    (v,) = drawn(pg)
    assert len(resp["grasps"]) > 0, "the default model found no grasp on the pile example"
    assert v["grippers"] == v["grasps"] == len(resp["grasps"])
    assert v["coverage"] > 0.05, "the canvas is blank"
    # The grippers, the surface and the workspace each change the picture.
    with_all = coverage_with(pg, "show-grasps", True)
    without_grasps = coverage_with(pg, "show-grasps", False)
    assert with_all > without_grasps
    coverage_with(pg, "show-grasps", True)
    assert image_with(pg, "show-surface", False) != image_with(pg, "show-surface", True)
    assert image_with(pg, "show-workspace", False) != image_with(pg, "show-workspace", True)
    # The ranked list has a row per grasp; the shown timing is the server's.
    assert pg.locator(".view tbody tr").count() == len(resp["grasps"])
    timing = pg.inner_text(".view .timing")
    assert f"server {resp['timing_ms']['total']:.1f} ms" in timing
    # What the page sent is what the example file holds, with the page's fields.
    req = pg.evaluate("() => vgigaViewer.lastRequest")
    want = server_detect(viewer_server.url, gzip.decompress((EXAMPLES / "pile.npy.gz")
                                                            .read_bytes()),
                         "application/x-npy", **{k: v for k, v in req.items() if k != "tsdf"})
    assert same_grasps(resp["grasps"], want["grasps"])
    screenshot(pg, "viewer-example-pile", tmp_path)


@pytest.mark.parametrize("name", ["packed", "packed-6views"])
def test_other_examples_open(page: tuple[Any, PageLog], viewer_server: Any, name: str,
                             tmp_path: Path) -> None:
    pg, log = page
    listed = httpx.get(f"{viewer_server.url}/viewer/examples").json()["examples"]
    entry = next(e for e in listed if e["name"] == name)
    open_viewer(pg, log, viewer_server, f"?example={name}&include_mesh=1&max_grasps=16")
    (v,) = drawn(pg)
    assert v["grippers"] == v["grasps"] > 0
    req = pg.evaluate("() => vgigaViewer.lastRequest")
    assert req["max_grasps"] == 16 and req["include_mesh"] is True
    # The example's cameras are drawn: hiding them changes the picture.
    on = image_with(pg, "show-cameras", True)
    assert image_with(pg, "show-cameras", False) != on, f"{len(entry['cameras'])} cameras"
    # The occupancy mesh, when the model made one, changes the picture too.
    if pg.evaluate("() => !!vgigaViewer.lastResponse.mesh"):
        assert image_with(pg, "show-mesh", False) != image_with(pg, "show-mesh", True)
    if name == "packed-6views":
        screenshot(pg, "viewer-example-packed-6views", tmp_path)


def test_request_fields_come_from_the_page(page: tuple[Any, PageLog], viewer_server: Any
                                           ) -> None:
    pg, log = page
    open_viewer(pg, log, viewer_server, "?example=packed")
    pg.select_option("#model", "giga")
    assert pg.locator("#version option").all_inner_texts() == ["latest (4)", "4"]
    pg.select_option("#version", "4")
    for field, value in (("num_samples", "3"), ("temperature", "0.5"), ("min_quality", "0.7"),
                         ("max_grasps", "5"), ("seed", "9")):
        pg.fill(f"#{field}", value)
    pg.check("#include_mesh")
    n = pg.evaluate("() => vgigaViewer.detects")
    pg.click("#detect")
    pg.wait_for_function(f"() => vgigaViewer.detects > {n} && vgigaViewer.status !== 'busy'",
                         timeout=TIMEOUT_MS)
    wait_done(pg, log)
    req = pg.evaluate("() => vgigaViewer.lastRequest")
    assert {k: req[k] for k in ("model", "version", "num_samples", "temperature",
                                "min_quality", "max_grasps", "seed", "include_mesh")} == {
        "model": "giga", "version": 4, "num_samples": 3, "temperature": 0.5,
        "min_quality": 0.7, "max_grasps": 5, "seed": 9, "include_mesh": True}
    resp = pg.evaluate("() => vgigaViewer.lastResponse")
    assert resp["model"]["name"] == "giga" and 0 < len(resp["grasps"]) <= 5
    assert all(g["quality"] >= 0.7 for g in resp["grasps"])
    (v,) = drawn(pg)
    assert v["grippers"] == len(resp["grasps"]) and "giga v4" in v["title"]
    direct = httpx.post(f"{viewer_server.url}/detect", json=req, timeout=60).json()
    assert same_grasps(direct["grasps"], resp["grasps"])
    # A field out of range is refused on the page, naming it; nothing is sent.
    pg.fill("#num_samples", "65")
    pg.click("#detect")
    pg.wait_for_function("() => vgigaViewer.status === 'error'", timeout=TIMEOUT_MS)
    assert "num_samples: must be an integer in 1..64, got 65" in pg.inner_text("#status")
    assert pg.evaluate("() => vgigaViewer.detects") == n + 1
    assert not log.errors


def test_unknown_example_says_so(page: tuple[Any, PageLog], viewer_server: Any) -> None:
    pg, log = page
    pg.goto(f"{viewer_server.url}/viewer?example=nope")
    pg.wait_for_function("() => vgigaViewer.status === 'error'", timeout=TIMEOUT_MS)
    assert 'no example "nope" (known: pile, packed, packed-6views)' in pg.inner_text("#status")
    assert not log.errors


def test_picking_a_grasp_highlights_it(page: tuple[Any, PageLog], viewer_server: Any) -> None:
    pg, log = page
    open_viewer(pg, log, viewer_server, "?example=packed&max_grasps=8")
    before = pg.evaluate("() => vgigaViewer.views[0].canvas.toDataURL()")
    pg.locator(".view tbody tr").nth(2).click()
    assert pg.evaluate("() => vgigaViewer.views[0].picked") == 2
    assert "picked" in (pg.locator(".view tbody tr").nth(2).get_attribute("class") or "")
    g = pg.evaluate("() => vgigaViewer.lastResponse.grasps[2]")
    info = pg.inner_text(".view .picked-info")
    assert f"grasp 3: quality {g['quality']:.3f}" in info
    assert f"{g['pose']['position']['x']:.4f}" in info
    after = pg.evaluate("() => vgigaViewer.views[0].canvas.toDataURL()")
    assert after != before, "the highlight drew nothing"
    # A click on a gripper in 3D picks a grasp too (the one in front at that pixel).
    x, y = pg.evaluate("() => vgigaViewer.views[0].fingerOnScreen(5)")
    box = pg.locator(".view canvas").first.bounding_box()
    pg.mouse.click(box["x"] + x, box["y"] + y)
    picked = pg.evaluate("() => vgigaViewer.views[0].picked")
    assert picked != 2 and picked >= 0
    assert "picked" in (pg.locator(".view tbody tr").nth(picked).get_attribute("class") or "")
    assert not log.errors


def test_upload_npy_and_raw_file(page: tuple[Any, PageLog], viewer_server: Any,
                                 tmp_path: Path) -> None:
    pg, log = page
    grid = np.load(__import__("io").BytesIO(gzip.decompress(
        (EXAMPLES / "packed.npy.gz").read_bytes())))
    npy = tmp_path / "scene.npy"
    np.save(npy, grid.astype(">f4"))  # big-endian on purpose: the page must swap it
    raw = tmp_path / "scene.bin"
    raw.write_bytes(grid.astype("<f4").tobytes())
    open_viewer(pg, log, viewer_server, "")
    pg.fill("#max_grasps", "12")
    pg.fill("#seed", "5")
    for path in (npy, raw):
        n = pg.evaluate("() => vgigaViewer.detects")
        pg.set_input_files("#upload", str(path))
        pg.wait_for_function(f"() => vgigaViewer.detects > {n} && vgigaViewer.status !== 'busy'",
                             timeout=TIMEOUT_MS)
        wait_done(pg, log)
        resp = pg.evaluate("() => vgigaViewer.lastResponse")
        want = server_detect(viewer_server.url, raw.read_bytes(), "application/octet-stream",
                             max_grasps=12, seed=5)
        assert same_grasps(resp["grasps"], want["grasps"]) and resp["grasps"]
        (v,) = drawn(pg)
        assert v["grippers"] == len(resp["grasps"]) and v["coverage"] > 0.05
        assert path.name in pg.inner_text("#volume-info")
    screenshot(pg, "viewer-upload", tmp_path)
    # A file that is not a TSDF: a clear message on the page, no console error.
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"\0" * 1000)
    pg.set_input_files("#upload", str(bad))
    pg.wait_for_function("() => vgigaViewer.status === 'error'", timeout=TIMEOUT_MS)
    assert "256000 raw float32 bytes" in pg.inner_text("#status")
    assert not log.errors


def test_two_versions_side_by_side(page: tuple[Any, PageLog], viewer_server: Any,
                                   tmp_path: Path) -> None:
    pg, log = page
    open_viewer(pg, log, viewer_server, "?example=packed")
    pg.select_option("#model", "vgiga-cvae")
    pg.select_option("#version", "5")
    pg.select_option("#model-b", "vgiga-cvae")
    pg.select_option("#version-b", "4")
    pg.click("#compare")
    pg.wait_for_function("() => vgigaViewer.mode === 'compare' && vgigaViewer.status !== 'busy'",
                         timeout=TIMEOUT_MS)
    wait_done(pg, log)
    a, b = drawn(pg)
    assert (a["version"], b["version"]) == (5, 4)
    assert a["grippers"] == a["grasps"] > 0 and b["grippers"] == b["grasps"] > 0
    assert a["coverage"] > 0.05 and b["coverage"] > 0.05
    assert "v5" in a["title"] and "v4" in b["title"]
    # Below them, how each version's grasps spread.
    rows = pg.locator("#sweep-table tbody tr")
    assert rows.count() == 2
    assert rows.nth(1).locator("td").nth(1).inner_text() == str(b["grasps"])
    assert rows.nth(0).locator("td").first.inner_text() == "A: vgiga-cvae v5"
    # Orbiting one view moves the other.
    box = pg.locator(".view canvas").first.bounding_box()
    pg.mouse.move(box["x"] + 200, box["y"] + 200)
    pg.mouse.down()
    pg.mouse.move(box["x"] + 260, box["y"] + 210, steps=5)
    pg.mouse.up()
    cams = pg.evaluate("() => vgigaViewer.views.map((v) => v.camera.position.toArray())")
    assert np.allclose(cams[0], cams[1])
    screenshot(pg, "viewer-compare", tmp_path)


def _spread(grasps: list[dict]) -> dict:
    """The page's spread figures, recomputed here from the responses it kept."""
    p = np.array([[g["pose"]["position"][a] for a in "xyz"] for g in grasps])
    q = np.array([[g["pose"]["orientation"][a] for a in "xyzw"] for g in grasps])
    x, y, z, w = q.T
    approach = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)
    mean_dir = approach.sum(0) / np.linalg.norm(approach.sum(0))
    return {"position_spread_mm": 1000 * np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean()),
            "approach_spread_deg": np.degrees(np.arccos(np.clip(approach @ mean_dir, -1, 1))
                                              ).mean(),
            "distinct_centres": len({tuple(g["center"]) for g in grasps})}


def test_temperature_sweep(page: tuple[Any, PageLog], viewer_server: Any,
                           tmp_path: Path) -> None:
    pg, log = page
    open_viewer(pg, log, viewer_server, "?example=pile&model=vgiga-cvae&version=4")
    pg.fill("#sweep-temps", "0, 1, 2.5")
    pg.click("#sweep")
    pg.wait_for_function("() => vgigaViewer.mode === 'sweep' && vgigaViewer.status !== 'busy'",
                         timeout=TIMEOUT_MS)
    wait_done(pg, log)
    views = drawn(pg)
    assert len(views) == 3
    for v in views:
        assert v["grippers"] == v["grasps"] > 0 and v["coverage"] > 0.03
    sweep = pg.evaluate("() => vgigaViewer.sweep")
    assert [s["temperature"] for s in sweep] == [0, 1, 2.5]
    responses = pg.evaluate("() => vgigaViewer.views.map((v) => v.response.grasps)")
    for s, grasps in zip(sweep, responses, strict=True):
        want = _spread(grasps)
        assert s["grasps"] == len(grasps)
        assert s["distinct_centres"] == want["distinct_centres"]
        assert math.isclose(s["position_spread_mm"], want["position_spread_mm"], rel_tol=1e-4)
        assert math.isclose(s["approach_spread_deg"], want["approach_spread_deg"],
                            rel_tol=1e-3, abs_tol=1e-3)
    # The chart: one line per spread figure, a point per temperature.
    lines = pg.evaluate("""() => [...document.querySelectorAll('#sweep-table polyline')]
        .map((p) => [p.dataset.series, p.getAttribute('points').split(' ').length])""")
    assert sorted(lines) == sorted([[k, 3] for k in ("distinct_centres", "position_spread_mm",
                                                     "approach_spread_deg", "grasps")])
    rows = pg.locator("#sweep-table tbody tr")
    assert rows.count() == 3
    assert rows.nth(1).locator("td").first.inner_text() == "1"
    screenshot(pg, "viewer-sweep", tmp_path)


def test_downloaded_request_replays(page: tuple[Any, PageLog], viewer_server: Any) -> None:
    pg, log = page
    open_viewer(pg, log, viewer_server, "?example=packed&max_grasps=6&seed=11")
    files = {}
    for which in ("request", "response"):
        with pg.expect_download() as dl:
            pg.click(f"#download-{which}")
        files[which] = json.loads(Path(dl.value.path()).read_text())
        assert dl.value.suggested_filename == f"{which}.json"
    assert files["request"]["max_grasps"] == 6 and files["request"]["seed"] == 11
    # The downloaded request, sent as it is (curl --data @request.json), gives the
    # downloaded response.
    r = httpx.post(f"{viewer_server.url}/detect", json=files["request"], timeout=60)
    assert r.status_code == 200, r.text
    assert same_grasps(r.json()["grasps"], files["response"]["grasps"])
    assert r.json()["model"] == files["response"]["model"]
    assert not log.errors


def test_evaluation_rounds_step_through(page: tuple[Any, PageLog], viewer_server: Any,
                                        tmp_path: Path) -> None:
    """`vgiga evaluate` writes a round file per round beside report.md; the page opens it
    and steps through what each detect saw, returned and executed."""
    import subprocess
    import sys

    from vgiga_sim.viewer_rounds import grid_from_entry

    out = tmp_path / "eval"
    subprocess.run([sys.executable, "-m", "vgiga_cli", "evaluate", "--server",
                    viewer_server.url, "--scene", "packed", "--num-objects", "2", "--rounds",
                    "1", "--seeds", "0", "--figure-steps", "0", "--no-progress", "--out",
                    str(out)], check=True, capture_output=True, timeout=600)
    assert (out / "report.md").is_file()
    (path,) = sorted((out / "viewer").glob("*/*.json"))
    doc = json.loads(path.read_text())
    rec = json.loads(next((out / "rounds").glob("*/0-0.json")).read_text())
    (rnd,) = doc["rounds"]
    executed = [s for s in rnd["steps"] if s["executed"] is not None]
    assert len(executed) == rec["attempts"] > 0
    for s, r in zip(executed, rec["steps"], strict=True):
        # The executed grasp is the one the round record says was executed.
        g = s["grasps"][s["executed"]]
        assert math.isclose(g["quality"], r["quality"], rel_tol=1e-6)
        assert s["outcome"] == ("success" if r["success"] else r["outcome"])
        assert grid_from_entry(s["tsdf"]).shape == (40, 40, 40)
    pg, log = page
    open_viewer(pg, log, viewer_server, "")
    pg.set_input_files("#rounds-file", str(path))
    pg.wait_for_function("() => vgigaViewer.mode === 'rounds' && vgigaViewer.status !== 'busy'",
                         timeout=TIMEOUT_MS)
    wait_done(pg, log)
    assert pg.locator("#round-step option").count() == len(rnd["steps"])
    for n, s in enumerate(rnd["steps"]):
        if n:
            pg.click("#round-next")
            pg.wait_for_function(f"() => vgigaViewer.rounds.at === {n} && "
                                 "vgigaViewer.status !== 'busy'", timeout=TIMEOUT_MS)
            wait_done(pg, log)
        (v,) = drawn(pg)
        assert v["grippers"] == len(s["grasps"]) and v["coverage"] > 0.03
        want = -1 if s["executed"] is None else s["executed"]
        assert pg.evaluate("() => vgigaViewer.views[0].picked") == want
        assert s["outcome"] in pg.inner_text("#round-info")
        observed = int((grid_from_entry(s["tsdf"]) > 0).sum())
        assert pg.evaluate("() => vgigaViewer.volume.observed") == observed
    screenshot(pg, "viewer-rounds", tmp_path)


def test_depth_views_fused_and_drawn(page: tuple[Any, PageLog], viewer_server: Any,
                                     tmp_path: Path) -> None:
    """The recorded depth example (client/examples/depth/): the page sends the PNG with
    its camera and workspace poses, the server fuses it; grasps, camera and the fused
    surface are drawn in the poses' frame, and the answer is the server's own for the
    same views."""
    folder = REPO / "client" / "examples" / "depth"
    files = sorted(str(p) for p in folder.iterdir() if p.suffix in (".png", ".json"))
    pg, log = page
    open_viewer(pg, log, viewer_server, "?max_grasps=8")
    n = pg.evaluate("() => vgigaViewer.detects")
    pg.set_input_files("#depth-files", files)
    pg.wait_for_function(f"() => vgigaViewer.detects > {n} && vgigaViewer.status !== 'busy'",
                         timeout=TIMEOUT_MS)
    wait_done(pg, log)
    req = pg.evaluate("() => vgigaViewer.lastRequest")
    resp = pg.evaluate("() => vgigaViewer.lastResponse")
    assert req["include_tsdf"] is True and len(req["views"]) == 1 and "tsdf" not in req
    assert resp["frame"] == "base" and resp["grasps"]
    (v,) = drawn(pg)
    assert v["grippers"] == len(resp["grasps"]) and v["coverage"] > 0.05
    # The fused grid the server sent back is the one drawn.
    observed = int((np.frombuffer(__import__("base64").b64decode(resp["tsdf"]["data"]),
                                  "<f4") > 0).sum())
    assert pg.evaluate("() => vgigaViewer.volume.observed") == observed > 0
    on = image_with(pg, "show-cameras", True)
    assert image_with(pg, "show-cameras", False) != on
    image_with(pg, "show-cameras", True)
    direct = httpx.post(f"{viewer_server.url}/detect", json=req, timeout=60)
    assert direct.status_code == 200, direct.text
    assert same_grasps(direct.json()["grasps"], resp["grasps"])
    # A second detect on the same views (a sweep) sends no include_tsdf: the grid is known.
    pg.fill("#sweep-temps", "0.5, 1")
    pg.click("#sweep")
    pg.wait_for_function("() => vgigaViewer.mode === 'sweep' && vgigaViewer.status !== 'busy'",
                         timeout=TIMEOUT_MS)
    wait_done(pg, log)
    assert pg.evaluate("() => vgigaViewer.lastRequest.include_tsdf") is False
    assert all(v["grippers"] == v["grasps"] for v in drawn(pg))
    screenshot(pg, "viewer-depth", tmp_path)
