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
    # a version is written once: the same number again is refused, the files untouched
    before = (repo / "vg" / "3" / "model_card.json").read_bytes()
    capsys.readouterr()
    assert main(["export", str(full), "--repo", str(repo), "--name", "vg", "--version",
                 "3"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (repo / "vg" / "3" / "model_card.json").read_bytes() == before
    assert main(["export", str(full), "--repo", str(repo), "--name", "vg", "--version",
                 "3", "--replace"]) == 0
    assert load_model_version(repo / "vg" / "3").card["exported_from"] == f"{full.name}/best"
    for bad in ("v2", "0", "01", "\u00b2", "1 "):
        assert main(["export", str(full), "--repo", str(repo), "--name", "vg", "--version",
                     bad]) == 2
        assert "positive integer" in capsys.readouterr().err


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


def test_train_init_fine_tunes_from_a_model_version(tiny_dataset, tmp_path, capsys):
    base, tuned = tmp_path / "base", tmp_path / "tuned"
    assert _train(tiny_dataset, base, "--epochs", "1") == 0
    repo = tmp_path / "models"
    assert main(["export", str(base), "--repo", str(repo), "--name", "vg", "--version",
                 "1"]) == 0
    init = repo / "vg" / "1"
    # the architecture comes from the init's config: no --set needed (or allowed to clash)
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "vgiga", "--out",
                 str(tuned), "--batch-size", "8", "--max-steps-per-epoch", "2",
                 "--epochs", "1", "--lr", "1e-9", "--init", str(init)]) == 0
    with open(tuned / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["epoch"] for r in rows] == ["0", "1"] and rows[0]["steps"] == "0"
    assert rows[0]["val_acc"] != "" and rows[0].get("train_loss_all", "") == ""
    # epoch 0 is the init's weights, bit for bit; a near-zero lr barely moves them
    a = load_file(str(init / "model.safetensors"))
    b = load_file(str(tuned / "last" / "model.safetensors"))
    assert max(float((a[k] - b[k]).abs().max()) for k in a) < 1e-5
    m = load_model_version(tuned / "best")
    src = load_model_version(init)
    assert m.card["initialised_from"]["model"] == "vg/1"
    assert m.card["initialised_from"]["sha256"] == src.digest
    assert m.card["initialised_from"]["training_data"] == src.card["training_data"]
    assert m.card["train_config"]["init"] == "vg/1"
    assert str(tmp_path) not in json.dumps(m.card)
    if m.card["metrics"]["epoch"] == 0:
        assert m.digest == src.digest
    # resume keeps the provenance without re-reading the init directory
    import shutil
    shutil.rmtree(repo)
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "vgiga", "--out",
                 str(tuned), "--batch-size", "8", "--max-steps-per-epoch", "2",
                 "--epochs", "2", "--lr", "1e-9", "--init", str(init), "--resume"]) == 0
    assert load_model_version(tuned / "last").card["initialised_from"]["model"] == "vg/1"


def test_train_init_refuses_a_wrong_model_or_directory(tiny_dataset, tmp_path, capsys):
    base = tmp_path / "base"
    assert _train(tiny_dataset, base, "--epochs", "1") == 0
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "giga", "--out",
                 str(tmp_path / "g"), "--init", str(base / "best")]) == 2
    assert "holds a 'vgiga' model" in capsys.readouterr().err
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "vgiga", "--out",
                 str(tmp_path / "h"), "--init", str(tmp_path)]) == 2
    assert "not a model version directory" in capsys.readouterr().err
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "vgiga", "--out",
                 str(tmp_path / "i"), "--init", str(base / "best"), "--max-steps-per-epoch",
                 "1", "--set", "c_dim=16"]) == 2
    assert "do not fit" in capsys.readouterr().err
