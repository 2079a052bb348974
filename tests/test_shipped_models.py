"""The shipped model repository (`models/`): every version loads, passes the server's
verification and finds grasps on the shipped test TSDFs; digests match the model cards;
and the default model, evaluated through a live server, clears clearly more of a table
than an untrained model of the same architecture on the same scenes."""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from vgiga_proto import grid

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
EXAMPLES = ROOT / "client" / "examples"
VERSIONS = sorted(p for p in MODELS.glob("*/*") if p.is_dir() and p.name.isdigit())
TSDFS = sorted(EXAMPLES.glob("tsdf_*_seed0.npy"))

sys.path.insert(0, str(ROOT / "tests" / "service"))
from serverproc import start_server, write_version  # noqa: E402


def test_repository_is_shipped_with_a_default() -> None:
    assert VERSIONS, "models/ ships no model version"
    default = (MODELS / "default").read_text().strip()
    assert (MODELS / default).is_dir(), f"models/default names {default!r}, not in models/"
    assert {p.parent.name for p in VERSIONS} >= {"giga", "vgiga", "vgiga-cvae"}
    total = sum(f.stat().st_size for f in MODELS.rglob("*") if f.is_file())
    assert total < 20 * 2**20, f"shipped models weigh {total / 2**20:.1f} MiB"


@pytest.mark.parametrize("version_dir", VERSIONS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_shipped_version_states_why_it_ships(version_dir: Path) -> None:
    """A version ships only with a reason on its card (both forms of the card)."""
    card = json.loads((version_dir / "model_card.json").read_text())
    reason = card.get("reason_to_ship")
    assert isinstance(reason, str) and len(reason.split()) >= 10, (
        f"{version_dir}/model_card.json has no reason_to_ship")
    md = (version_dir / "model_card.md").read_text()
    assert f"## Why it ships\n\n{reason}\n" in md, f"{version_dir}/model_card.md lacks the reason"


@pytest.mark.parametrize("version_dir", VERSIONS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_version_loads_verifies_and_detects(version_dir: Path) -> None:
    from vgiga.checkpoint import load_model_version
    from vgiga.grasps import DetectParams, TsdfVolume

    card = json.loads((version_dir / "model_card.json").read_text())
    sha = hashlib.sha256((version_dir / "model.safetensors").read_bytes()).hexdigest()
    assert card["sha256"] == sha
    m = load_model_version(version_dir)
    assert m.digest == sha
    m.verify()
    assert TSDFS, "no shipped test TSDF in client/examples/"
    is_default = version_dir.parent.name == (MODELS / "default").read_text().strip()
    for path in TSDFS:
        tsdf = np.load(path, allow_pickle=False)
        res = m.detect(TsdfVolume(tsdf), DetectParams(num_samples=4, max_grasps=8,
                                                      min_quality=0.0, seed=0))
        assert res.grasps, f"{version_dir} returns no grasp on {path.name}"
        q = [g.quality for g in res.grasps]
        assert q == sorted(q, reverse=True)
        if is_default:  # the default model is confident somewhere on every test scene
            assert q[0] >= 0.5, f"{version_dir}: best quality {q[0]:.2f} on {path.name}"
        for g in res.grasps:
            p = np.asarray(g.position)
            assert np.all(p > 0) and np.all(p < grid.SIZE)
            assert p[2] > grid.TABLE_HEIGHT
            assert abs(np.linalg.norm(g.orientation) - 1) < 1e-4


@pytest.mark.slow
def test_default_model_beats_an_untrained_one_on_the_same_scenes(tmp_path: Path) -> None:
    """GSR over the same pile and packed rounds: the shipped default model against a
    seeded random initialisation of the same architecture, both behind one server."""
    from vgiga_sim.evaluate import EvalConfig, run_evaluation

    default = (MODELS / "default").read_text().strip()
    latest = max(int(p.name) for p in (MODELS / default).iterdir() if p.name.isdigit())
    arch = json.loads((MODELS / default / str(latest) / "config.json").read_text())
    repo = tmp_path / "models"
    (repo / default).mkdir(parents=True)
    os.symlink(MODELS / default / str(latest), repo / default / "1")
    write_version(repo, "untrained", 1, seed=0, model=arch["model"])
    (repo / "default").write_text(default + "\n")
    server = start_server(repo, tmp_path / "server.log")
    try:
        gsr: dict[str, list[float]] = {default: [], "untrained": []}
        for kind in ("pile", "packed"):
            summary = run_evaluation(EvalConfig(
                server=server.url, out=str(tmp_path / kind), scene=kind, rounds=2,
                seeds=[0, 1], models=[default, "untrained"], workers=1, progress=False))
            for name in gsr:
                s = summary[name]
                gsr[name].append(100.0 * s["successes"] / max(s["attempts"], 1))
    finally:
        server.stop()
    trained, untrained = np.mean(gsr[default]), np.mean(gsr["untrained"])
    assert trained >= untrained + 25.0, (
        f"GSR of {default} {gsr[default]} vs untrained {gsr['untrained']} (pile, packed)")
