"""`vgiga calibrate`: Platt scaling of the quality on the run's own validation split."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from vgiga.calibrate import apply_platt, calibration_figures, fit_platt
from vgiga.checkpoint import load_model_version
from vgiga.config import ConfigError
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.inference import calibrate_quality
from vgiga.synthetic import demo_tsdf, write_dataset
from vgiga_cli import main

SMALL = ["--set", "c_dim=8", "--set", "unet_start_filters=8", "--set", "hidden=16"]


def test_fit_platt_recovers_known_parameters():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 2, 20000)
    scores = 1 / (1 + np.exp(-x))
    labels = rng.random(x.size) < 1 / (1 + np.exp(-(0.5 * x + 1.2)))
    a, b = fit_platt(scores, labels)
    assert a == pytest.approx(0.5, abs=0.05) and b == pytest.approx(1.2, abs=0.08)
    before, after = (calibration_figures(scores, labels),
                     calibration_figures(apply_platt(scores, a, b), labels))
    assert after["log_loss"] < before["log_loss"] and after["brier"] < before["brier"]


def test_fit_platt_is_stable_on_a_conservative_saturated_score():
    # vgiga-cvae-like: the score reads ~e^-3 of the odds, and many scores are exactly 0
    # (a plain Newton iteration from (1, 0) diverged on such data)
    rng = np.random.default_rng(1)
    x = rng.normal(0, 2, 8000)
    labels = rng.random(x.size) < 1 / (1 + np.exp(-x))
    scores = 1 / (1 + np.exp(-(x - 3.0)))
    zero = rng.random(x.size) < 0.3
    scores[zero], labels[zero] = 0.0, False
    a, b = fit_platt(scores, labels)
    assert np.isfinite([a, b]).all() and 0.5 < a < 2.0 and 1.5 < b < 4.5
    after = calibration_figures(apply_platt(scores, a, b), labels)
    assert after["log_loss"] < calibration_figures(scores, labels)["log_loss"]
    assert after["recall"] > 0.7


def test_fit_platt_refuses_one_class_and_anti_ranking():
    with pytest.raises(ConfigError, match="both labels"):
        fit_platt(np.full(10, 0.3), np.zeros(10))
    s = np.linspace(0.05, 0.95, 200)
    with pytest.raises(ConfigError, match="needs > 0"):
        fit_platt(s, s < 0.5)


def test_calibrate_quality_is_monotone_and_identity_at_1_0():
    q = torch.linspace(0.001, 0.999, 101)
    assert torch.allclose(calibrate_quality(q, 1.0, 0.0), q, atol=1e-6)
    c = calibrate_quality(q, 2.0, 1.0)
    assert bool((c[1:] > c[:-1]).all())


def test_calibrate_writes_a_calibrated_version_with_the_same_weights(tiny_dataset, tmp_path,
                                                                     capsys):
    run = tmp_path / "run"
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "vgiga", "--out",
                 str(run), "--batch-size", "8", "--epochs", "6", "--lr", "1e-3",
                 "--val-fraction", "0.25", *SMALL]) == 0
    out = tmp_path / "models" / "vg" / "2"
    assert main(["calibrate", str(run / "best"), "--dataset", str(tiny_dataset), "--out",
                 str(out), "--num-samples", "4"]) == 0
    assert "wrote" in capsys.readouterr().out
    src, cal = load_model_version(run / "best"), load_model_version(out)
    assert cal.digest == src.digest  # same weights
    entry = cal.card["quality_calibration"]
    a, b = entry["scale"], entry["bias"]
    assert cal.checkpoint_config.inference.quality_logit_scale == a > 0
    assert cal.checkpoint_config.inference.quality_logit_bias == b
    assert entry["fit_on"]["dataset"] == tiny_dataset.name
    assert entry["fit_on"]["grasp_points"] > 0 and entry["calibrated_from"] == "run/best"
    assert entry["after"]["log_loss"] <= entry["before"]["log_loss"] + 1e-9
    assert str(tmp_path) not in json.dumps(cal.card)
    assert "Quality calibration" in (out / "model_card.md").read_text()
    # detect applies it: each raw sample quality maps through sigmoid(a logit(q) + b)
    vol = TsdfVolume(demo_tsdf())
    params = DetectParams(num_samples=4, min_quality=0.0, max_grasps=1024, seed=3)
    raw, idx = src.detector.raw_samples(vol, params)
    got, idx2 = cal.detector.raw_samples(vol, params)
    assert np.array_equal(idx, idx2)
    assert torch.allclose(got.quality, calibrate_quality(raw.quality, a, b), atol=1e-6)
    # a version is written once; the split is only defined on the model's own data
    assert main(["calibrate", str(run / "best"), "--dataset", str(tiny_dataset), "--out",
                 str(out)]) == 2
    assert "written once" in capsys.readouterr().err
    # ... known by its manifest (as recorded in the card), not by the folder's name:
    # the same data copied elsewhere under another name is the model's data ...
    moved = Path(shutil.copytree(tiny_dataset, tmp_path / "moved"))
    assert main(["calibrate", str(run / "best"), "--dataset", str(moved), "--out",
                 str(tmp_path / "models" / "vg" / "3"), "--num-samples", "4"]) == 0, \
        capsys.readouterr().err
    # ... and other data under the same name is not, refused before it is read
    impostor = write_dataset(tmp_path / "elsewhere" / tiny_dataset.name, scenes=5, seed=9,
                             grasps_per_scene=24, occ_points=2000)
    assert main(["calibrate", str(run / "best"), "--dataset", str(impostor), "--out",
                 str(tmp_path / "models" / "vg" / "4"), "--selection", "nope"]) == 2
    err = capsys.readouterr().err
    assert "holds other scenes" in err and "not found" not in err, err
    # --out must be a place the server serves from, checked before the fit runs
    (tmp_path / "afile").write_text("x")
    for bad, says in (("models/vg/latest", "positive integer"), ("models/vg/0", "positive "
                      "integer"), ("models/.vg/4", "model name"), ("afile/vg/1", "not a "
                      "directory")):
        assert main(["calibrate", str(run / "best"), "--dataset", str(tiny_dataset),
                     "--out", str(tmp_path / bad)]) == 2
        err = capsys.readouterr().err
        assert "REPO/NAME/VERSION" in err and says in err, err
        assert "calibrate:" not in err  # refused before the fit printed anything


def test_calibrate_fits_the_mesh_level_on_fresh_scenes(tiny_dataset, tmp_path, capsys):
    """--occupancy-dataset: the mesh level is the logit of the best IoU on the fresh
    scenes' samples, written to the config (detect meshes there) and the card."""
    from vgiga.occupancy import model_logits, occupancy_metrics

    run = tmp_path / "run"
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "giga", "--out",
                 str(run), "--epochs", "1", "--batch-size", "4", *SMALL]) == 0
    fresh = write_dataset(tmp_path / "fresh", scenes=3, seed=5, grasps_per_scene=8,
                          occ_points=2000)
    out = tmp_path / "models" / "g" / "1"
    assert main(["calibrate", str(run / "best"), "--dataset", str(tiny_dataset), "--out",
                 str(out), "--occupancy-dataset", str(fresh)]) == 0, capsys.readouterr().err
    v = load_model_version(out)
    entry = v.card["mesh_level"]
    level = v.checkpoint_config.inference.mesh_logit_level
    assert level == entry["logit"] != 0.0
    assert entry["fit_on"] == [{"dataset": "fresh", "scenes": 3}]
    assert "## Mesh level" in (out / "model_card.md").read_text()
    from vgiga.dataset import read_dataset

    a = read_dataset(fresh)
    lg = model_logits(v.model, a.tsdf, a.occ_points)
    labels = np.concatenate(a.occ_labels)
    best = occupancy_metrics(lg, labels)
    assert entry["after"]["iou"] == pytest.approx(best["best_iou"])
    assert entry["after"]["iou"] >= entry["before"]["iou"]
    # detect meshes at the fitted level: the same surface as the field minus the level
    res = v.detector.detect(TsdfVolume(a.tsdf[0].astype(np.float32)),
                            DetectParams(include_mesh=True, min_quality=0.0))
    with torch.inference_mode():
        planes = v.model.encode(torch.from_numpy(a.tsdf[0].astype(np.float32))[None])
    from vgiga.inference import occupancy_grid

    field = occupancy_grid(v.model, planes[:, 0], exact=True, level=level)
    assert (res.mesh is None) == (not (field.min() < 0 < field.max()))
