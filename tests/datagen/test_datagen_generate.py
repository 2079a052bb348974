"""A tiny real generation (PyBullet, Open3D, spawned workers): the files match
docs/dataset_format.md, both labels occur, the dataset does not depend on the number of
workers or on Ray, an interrupted run resumes to the same dataset, a killed worker's scene
is retried, and a broken user mesh stops the run before anything is written."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vgiga_cli import main
from vgiga_sim.datagen import YAW_COUNT, GenerateConfig
from vgiga_sim.datagen_clean import select
from vgiga_sim.datagen_runner import DatasetError, generate
from vgiga_sim.gripper import Outcome
from vgiga_sim.scenes import SceneSpec

ROOT = Path(__file__).resolve().parents[2]
G, M = 24, 2000  # grasp points and occupancy samples per scene: small but real
CONFIG = GenerateConfig("pile", None, master_seed=0, num_scenes=2, grasps_per_scene=G,
                        occ_points=M)
CLI = ["--grasps-per-scene", str(G), "--occ-points", str(M), "--seed", "0"]


def load(root: Path) -> dict[str, tuple[dict[str, np.ndarray], str]]:
    out = {}
    for npz in sorted((root / "scenes").glob("*.npz")):
        with np.load(npz) as d:
            out[npz.stem] = ({k: d[k] for k in d.files}, npz.with_suffix(".json").read_text())
    return out


def assert_same(a: dict, b: dict, ids: list[str] | None = None) -> None:
    ids = ids or sorted(a)
    assert ids and set(ids) <= set(a) and set(ids) <= set(b)
    for sid in ids:
        (arrays_a, spec_a), (arrays_b, spec_b) = a[sid], b[sid]
        assert spec_a == spec_b, sid
        assert arrays_a.keys() == arrays_b.keys()
        for key in arrays_a:
            np.testing.assert_array_equal(arrays_a[key], arrays_b[key], err_msg=f"{sid} {key}")


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("w1") / "data"
    generate(CONFIG, root, workers=1, progress=False)
    return root


def documented_keys() -> dict[str, tuple[str, tuple[str, ...]]]:
    """The npz table of docs/dataset_format.md: key -> (dtype, shape symbols)."""
    text = (ROOT / "docs" / "dataset_format.md").read_text()
    section = text.split("## `scenes/<scene_id>.npz`")[1].split("\n## ")[0]
    rows = {}
    for m in re.finditer(r"^\| `(\w+)` \| (\w+) \(([^)]*)\) \|", section, re.M):
        rows[m.group(1)] = (m.group(2), tuple(s.strip() for s in m.group(3).split(",")
                                              if s.strip()))
    return rows


def test_files_match_the_documented_format(one_worker):
    data = load(one_worker)
    assert sorted(data) == ["000000-0000000", "000000-0000001"]
    doc = documented_keys()
    assert {"tsdf", "occ_points", "occ_labels", "yaw_outcome", "label", "quat"} <= set(doc)
    dims = {"M": M, "G": G, "K": YAW_COUNT, "V": 6, "O": 1}
    for arrays, spec_json in data.values():
        assert set(arrays) == set(doc)
        for key, (dtype, shape) in doc.items():
            assert arrays[key].dtype == np.dtype(dtype), key
            assert arrays[key].shape == tuple(dims.get(s) or int(s) for s in shape), key
        assert arrays["tsdf"].min() >= 0.0 and arrays["tsdf"].max() <= 1.0
        assert (arrays["tsdf"] > 0).mean() > 0.01
        assert set(np.unique(arrays["yaw_outcome"])) <= {int(o) for o in Outcome}
        won = arrays["yaw_outcome"] == Outcome.SUCCESS
        np.testing.assert_array_equal(arrays["label"], won.any(axis=1))
        assert np.all(arrays["yaw_width"][~won] == np.float16(0.08))
        np.testing.assert_allclose(np.linalg.norm(arrays["quat"], axis=1), 1.0, atol=1e-6)
        spec = SceneSpec.from_json(spec_json)
        assert spec.kind == "pile" and spec.object_set == "pile/train" and spec.objects
        assert 0 < arrays["occ_labels"].mean() < 0.5
    manifest = json.loads((one_worker / "manifest.json").read_text())
    labels = np.concatenate([a["label"] for a, _ in data.values()])
    assert manifest["format"] == "vgiga-dataset" and manifest["complete"]
    assert manifest["scenes"] == 2 and manifest["grasp_points"] == 2 * G
    assert manifest["positives"] == labels.sum() > 0  # labels of both classes
    assert manifest["negatives"] == (labels == 0).sum() > 0
    assert manifest["trials"] == 2 * G * YAW_COUNT
    assert manifest["object_set"] == "pile/train" and manifest["master_seed"] == 0
    assert manifest["bytes"] == sum(p.stat().st_size for p in (one_worker / "scenes").iterdir())


def test_the_stored_spec_reproduces_the_labels(one_worker):
    # What the benchmark's dense ground truth relies on: rebuild a scene from its json
    # and label any grasp point with the same machinery, in any order.
    from vgiga_sim import datagen
    from vgiga_sim.world import World

    sid = "000000-0000001"
    arrays, spec_json = load(one_worker)[sid]
    with World() as world:
        scene = datagen.prepare_scene(world, SceneSpec.from_json(spec_json))
        for g in (5, 0, G - 1):
            sweep = datagen.label_grasp_point(scene, arrays["grasp_pos"][g],
                                              arrays["grasp_base_quat"][g])
            np.testing.assert_array_equal(sweep.outcomes, arrays["yaw_outcome"][g])
            np.testing.assert_array_equal(sweep.widths.astype(np.float16),
                                          arrays["yaw_width"][g])
        scene.release()


def test_two_workers_make_the_same_dataset_as_one(one_worker, tmp_path):
    generate(CONFIG, tmp_path / "w2", workers=2, progress=False)
    assert_same(load(one_worker), load(tmp_path / "w2"))


def test_an_existing_dataset_needs_resume_and_the_same_config(one_worker):
    with pytest.raises(DatasetError, match="--resume"):
        generate(CONFIG, one_worker, workers=1, progress=False)
    other = GenerateConfig("pile", None, master_seed=1, num_scenes=2, grasps_per_scene=G,
                           occ_points=M)
    with pytest.raises(DatasetError, match="master_seed"):
        generate(other, one_worker, workers=1, resume=True, progress=False)


def _default_sigint() -> None:
    # A shell starts background jobs with SIGINT ignored, and children inherit that:
    # give the CLI the disposition a terminal user's command has, or Ctrl-C is a no-op.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_cli(args: list[str], quiet: bool = True) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "vgiga_cli", "generate", *args, *CLI]
                            + (["--quiet"] if quiet else []),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)


def wait_for_scene(root: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not list((root / "scenes").glob("*.npz")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no scene finished in time"
        time.sleep(0.2)


def wait_gone(pids: list[int], timeout: float) -> list[int]:
    """Poll until no process of `pids` exists (or `timeout` s); the ones still there."""
    deadline = time.monotonic() + timeout
    while True:
        alive = []
        for pid in pids:
            try:
                os.kill(pid, 0)
                alive.append(pid)
            except ProcessLookupError:
                pass
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.05)


def worker_pids(parent: int) -> list[int]:
    """Spawned worker processes of `parent` (not multiprocessing's resource tracker)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat.parent / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"spawn_main" in cmdline:
            pids.append(int(stat.parent.name))
    return sorted(pids)


@pytest.fixture(scope="module")
def resumed(one_worker, tmp_path_factory) -> Path:
    """Three scenes: interrupted (Ctrl-C) after the first one, then resumed."""
    root = tmp_path_factory.mktemp("resume") / "data"
    proc = run_cli(["--grasps", str(3 * G), "--workers", "1", "--out", str(root)])
    wait_for_scene(root, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    manifest = json.loads((root / "manifest.json").read_text())
    finished = len(list((root / "scenes").glob("*.npz")))
    assert 1 <= finished < 3 and not manifest["complete"]
    # the rebuild command names the dataset folder, not where it lay on this machine
    assert manifest["command"].endswith("--out data") and str(root) not in manifest["command"]
    assert manifest["scenes"] == finished and manifest["grasp_points"] == finished * G
    assert not [p for p in (root / "scenes").iterdir() if p.name.startswith(".")]
    config = GenerateConfig("pile", None, master_seed=0, num_scenes=3, grasps_per_scene=G,
                            occ_points=M)
    data = generate(config, root, workers=1, resume=True, progress=False)
    assert data.counts["scenes"] == 3
    return root


def test_an_interrupted_run_resumes_to_the_same_dataset(one_worker, resumed):
    assert_same(load(one_worker), load(resumed), ["000000-0000000", "000000-0000001"])
    manifest = json.loads((resumed / "manifest.json").read_text())
    assert manifest["complete"] and manifest["scenes"] == 3


def test_a_killed_worker_is_reported_and_its_scene_retried(resumed, tmp_path):
    root = tmp_path / "crash"
    proc = run_cli(["--grasps", str(3 * G), "--workers", "2", "--out", str(root)], quiet=False)
    wait_for_scene(root, proc)
    workers = worker_pids(proc.pid)
    assert len(workers) == 2
    # Both: the one that just finished may be idle, the other is surely mid-scene.
    for pid in workers:
        os.kill(pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    assert "died" in err and "retrying" in err
    assert re.search(r"\d+/72 \[[\d:]+<[\d:]+, +[\d.]+grasp/s", err)  # progress: rate, ETA
    assert_same(load(resumed), load(root))


def test_sigterm_stops_a_run_as_cleanly_as_ctrl_c(tmp_path):
    """Containers and `kill` send SIGTERM: workers end with the run, finished scenes and a
    true manifest stay, the lock goes, and the message says how to go on."""
    root = tmp_path / "term"
    proc = run_cli(["--grasps", str(3 * G), "--workers", "2", "--out", str(root)])
    wait_for_scene(root, proc)
    workers = worker_pids(proc.pid)
    assert workers
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated; finished work is kept: rerun the same command with --resume" in err
    assert "Traceback" not in err
    assert wait_gone(workers, timeout=30) == [], "workers outlived the run"
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["scenes"] == len(list((root / "scenes").glob("*.npz"))) >= 1
    assert not (root / ".generate.lock").exists()


def test_resume_names_what_is_wrong_with_the_folder(one_worker, tmp_path):
    import shutil

    def copy(name: str) -> Path:
        return Path(shutil.copytree(one_worker, tmp_path / name))

    cases = []
    d = copy("notjson")
    (d / "manifest.json").write_text("{nope")
    cases.append((d, CONFIG, "manifest.json is not valid JSON"))
    d = copy("merged")
    (d / "manifest.json").write_text(json.dumps({"format": "vgiga-dataset", "scenes": 2}))
    cases.append((d, CONFIG, "has no config; a merged dataset cannot be continued"))
    d = copy("truncated")
    npz = sorted((d / "scenes").glob("*.npz"))[0]
    npz.write_bytes(npz.read_bytes()[:100])
    cases.append((d, CONFIG, f"{npz.name}: not a readable scene file"))
    d = copy("nospec")
    sorted((d / "scenes").glob("*.json"))[0].unlink()
    cases.append((d, CONFIG, "its scene spec 000000-0000000.json is missing"))
    fewer = GenerateConfig("pile", None, master_seed=0, num_scenes=1, grasps_per_scene=G,
                           occ_points=M)
    cases.append((copy("fewer"), fewer, "was asked for 2 scenes of 24 grasp points; --grasps "
                                        "may grow, not shrink"))
    for root, config, says in cases:
        with pytest.raises(DatasetError, match=re.escape(says)):
            generate(config, root, workers=1, resume=True, progress=False)


def test_balance_selects_clean_points_and_equal_classes(resumed):
    counts = select(resumed, seed=3)
    data = load(resumed)
    clean = json.loads((resumed / "splits" / "clean.json").read_text())
    balanced = json.loads((resumed / "splits" / "balanced.json").read_text())
    for sid, g in clean["grasps"]:
        assert np.all((data[sid][0]["grasp_pos"][g] >= 0.02)
                      & (data[sid][0]["grasp_pos"][g] <= 0.28))
    labels = [data[sid][0]["label"][g] for sid, g in balanced["grasps"]]
    assert sum(labels) == len(labels) - sum(labels) == counts["balanced"]["positives"] > 0
    assert {tuple(p) for p in balanced["grasps"]} <= {tuple(p) for p in clean["grasps"]}
    assert select(resumed, seed=3) == counts  # seeded: the same selection again
    assert json.loads((resumed / "manifest.json").read_text())["balanced"] is True


def test_ray_makes_the_same_dataset(one_worker, tmp_path):
    pytest.importorskip("ray")
    generate(CONFIG, tmp_path / "ray", workers=2, ray_address="local", progress=False)
    assert_same(load(one_worker), load(tmp_path / "ray"))


@pytest.mark.parametrize(("args", "message"), [
    (["--scene", "heap"], "unknown scene kind 'heap'; known: packed, pile"),
    (["--objects", "no/such/set"], "unknown object set 'no/such/set'"),
    (["--noise", "loud"], "unknown noise 'loud'"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--occ-points", "0"], "--occ-points must be >= 1, got 0"),
])
def test_bad_options_get_clear_errors(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert main(["generate", "--grasps", "4", "--out", str(out), "--quiet", *args]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_broken_user_mesh_is_named_and_nothing_is_written(box_obj, tmp_path, capsys):
    good = box_obj("good", (0.03, 0.04, 0.05))
    broken = good.parent / "broken.obj"
    broken.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")  # flat
    out = tmp_path / "out"
    code = main(["generate", "--objects", str(good.parent), "--grasps", "4", "--out",
                 str(out), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert str(broken) in err and "no volume" in err
    assert not out.exists()
