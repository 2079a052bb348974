"""`vgiga train` / `vgiga export`: run directory, seeded resume, export to a repository."""

from __future__ import annotations

import csv
import json

import pytest
from safetensors.torch import load_file

from vgiga.checkpoint import load_model_version
from vgiga.cli import main

SMALL = ["--set", "c_dim=8", "--set", "unet_start_filters=8", "--set", "hidden=16"]


def _train(ds, out, *extra):
    return main(["train", "--dataset", str(ds), "--model", "vgiga", "--out", str(out),
                 "--batch-size", "8", "--max-steps-per-epoch", "2", *SMALL, *extra])


def test_train_resume_equals_uninterrupted_and_exports(tiny_dataset, tmp_path, capsys):
    full, part = tmp_path / "full", tmp_path / "part"
    assert _train(tiny_dataset, full, "--epochs", "2") == 0
    assert _train(tiny_dataset, part, "--epochs", "1") == 0
    assert _train(tiny_dataset, part, "--epochs", "2", "--resume") == 0
    a = load_file(str(full / "last" / "model.safetensors"))
    b = load_file(str(part / "last" / "model.safetensors"))
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)
    with open(part / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["epoch"] for r in rows] == ["1", "2"]
    for key in ("train_loss_all", "train_loss_kl", "val_acc", "val_precision", "val_recall"):
        assert key in rows[0]
    with open(full / "metrics.csv") as f:
        assert [r["val_acc"] for r in csv.DictReader(f)] == [r["val_acc"] for r in rows]
    assert (part / "curves.png").read_bytes()[:4] == b"\x89PNG"
    cfg = json.loads((part / "train_config.json").read_text())
    assert cfg["lr"] == 2e-4 and cfg["model"]["c_dim"] == 8 and cfg["seed"] == 0

    repo = tmp_path / "models"
    assert main(["export", str(part), "--repo", str(repo), "--name", "vg", "--version",
                 "3", "--which", "last"]) == 0
    m = load_model_version(repo / "vg" / "3")
    assert (m.name, m.version) == ("vg", "3")
    assert m.card["training_data"]["manifest"]["format"] == "vgiga-dataset"
    # the card ships: folder names, no paths of the machine that trained it
    assert m.card["training_data"]["dataset"] == tiny_dataset.name
    assert m.card["train_config"]["dataset"] == tiny_dataset.name
    assert str(tiny_dataset.parent) not in json.dumps(m.card)
    assert m.card["exported_from"] == f"{part.name}/last"
    assert m.card["metrics"]["epoch"] == 2 and "val_acc" in m.card["metrics"]
    assert m.card["departures_from_paper"] and m.card["sha256"] == m.digest
    assert "optimizer.safetensors" not in {p.name for p in (repo / "vg" / "3").iterdir()}
    m.verify()


def test_train_refuses_to_overwrite_and_mismatched_resume(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "r"
    assert _train(tiny_dataset, out, "--epochs", "1") == 0
    assert _train(tiny_dataset, out, "--epochs", "1") == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "nope", "--out",
                 str(tmp_path / "x")]) == 2
    assert "known models" in capsys.readouterr().err
    assert main(["train", "--dataset", str(tmp_path), "--model", "giga", "--out",
                 str(tmp_path / "y")]) == 2
    assert "manifest" in capsys.readouterr().err
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "giga", "--out",
                 str(tmp_path / "z"), "--set", "latnt=3"]) == 2
    assert "unknown key" in capsys.readouterr().err


def test_export_of_a_missing_run_fails_cleanly(tmp_path, capsys):
    assert main(["export", str(tmp_path), "--repo", str(tmp_path / "m"), "--name", "a",
                 "--version", "1"]) == 2
    assert "not a directory" in capsys.readouterr().err


@pytest.mark.parametrize("model", ["giga", "vgiga-cvae"])
def test_other_models_train_through_the_cli(tiny_dataset, tmp_path, model):
    assert main(["train", "--dataset", str(tiny_dataset), "--model", model, "--out",
                 str(tmp_path / model), "--epochs", "1", "--batch-size", "2", "--augment",
                 "--grasps-per-item", "3", "--max-steps-per-epoch", "2", *SMALL]) == 0
    load_model_version(tmp_path / model / "last").verify()
