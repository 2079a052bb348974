"""`vgiga train` / `vgiga export`: run directory, seeded resume, export to a repository."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from vgiga.checkpoint import load_model_version
from vgiga_cli import main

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


def test_resume_refuses_changed_flags_and_takes_the_same_data_moved(tiny_dataset, tmp_path,
                                                                     capsys):
    import shutil

    out = tmp_path / "r"
    assert _train(tiny_dataset, out, "--epochs", "1") == 0
    saved = (out / "train_config.json").read_text()
    capsys.readouterr()
    assert _train(tiny_dataset, out, "--epochs", "2", "--resume", "--lr", "5") == 2
    assert "--lr 5.0 (the run has 0.0002)" in capsys.readouterr().err
    assert main(["train", "--dataset", str(tiny_dataset), "--model", "giga", "--out",
                 str(out), "--epochs", "2", "--resume"]) == 2
    assert "--model 'giga' (the run trains 'vgiga')" in capsys.readouterr().err
    # fewer epochs than done is refused; as many is a no-op that says so; neither
    # touches the run's config
    assert _train(tiny_dataset, out, "--epochs", "2", "--resume") == 0
    assert _train(tiny_dataset, out, "--epochs", "1", "--resume") == 2
    assert "the run is at epoch 2" in capsys.readouterr().err
    assert _train(tiny_dataset, out, "--epochs", "2", "--resume") == 0
    assert "already at epoch 2 of 2" in capsys.readouterr().out
    assert json.loads((out / "train_config.json").read_text())["epochs"] == 2
    # the same data in another place resumes; other data does not
    moved = tmp_path / "elsewhere" / "ds"
    shutil.copytree(tiny_dataset, moved)
    assert _train(moved, out, "--epochs", "3", "--resume") == 0
    with open(out / "metrics.csv") as f:
        assert [r["epoch"] for r in csv.DictReader(f)] == ["1", "2", "3"]
    other = tmp_path / "other" / "ds"
    shutil.copytree(tiny_dataset, other)
    manifest = json.loads((other / "manifest.json").read_text())
    (other / "manifest.json").write_text(json.dumps(dict(manifest, seed=99)))
    assert _train(other, out, "--epochs", "4", "--resume") == 2
    assert "not the data this run trained on" in capsys.readouterr().err
    assert json.loads(saved)["epochs"] == 1


@pytest.mark.parametrize("when", ["before", "after"])
def test_an_interrupt_between_epoch_files_loses_nothing(tiny_dataset, tmp_path, monkeypatch,
                                                        when):
    """last/ (the resume point) is written after the epoch's metrics row and best/: an
    interrupt before it reruns that epoch, one after it has lost nothing; either way the
    run ends as an uninterrupted one."""
    import vgiga.train as train_mod

    full, part = tmp_path / "full", tmp_path / "part"
    assert _train(tiny_dataset, full, "--epochs", "2") == 0
    real, calls = train_mod.export_model, []

    def interrupted(model, ckpt, target, *a, **kw):
        calls.append(target.name)
        epoch2_last = target.name == "last" and calls.count("last") == 2
        if epoch2_last and when == "before":
            raise KeyboardInterrupt  # Ctrl-C just before epoch 2's last/
        out = real(model, ckpt, target, *a, **kw)
        if epoch2_last:
            raise KeyboardInterrupt  # ... or just after it
        return out

    monkeypatch.setattr(train_mod, "export_model", interrupted)
    assert _train(tiny_dataset, part, "--epochs", "2") == 130
    monkeypatch.setattr(train_mod, "export_model", real)
    assert _train(tiny_dataset, part, "--epochs", "2", "--resume") == 0
    for which in ("best", "last"):
        a = load_file(str(full / which / "model.safetensors"))
        b = load_file(str(part / which / "model.safetensors"))
        assert all((a[k] == b[k]).all() for k in a), which
    with open(part / "metrics.csv") as f, open(full / "metrics.csv") as g:
        assert [r["val_acc"] for r in csv.DictReader(f)] == \
            [r["val_acc"] for r in csv.DictReader(g)]


def test_a_start_that_is_refused_writes_no_run_directory(tiny_dataset, tmp_path, capsys):
    import torch

    bad = ["--device", "tpu"] if torch.cuda.is_available() else ["--device", "cuda"]
    for flags, says in ((bad, "--device"), (["--device", "gpu"], "expected auto, cpu")):
        out = tmp_path / "never"
        assert _train(tiny_dataset, out, "--epochs", "1", *flags) == 2
        assert says in capsys.readouterr().err
        assert not out.exists()


def test_a_damaged_dataset_is_a_clear_error(tiny_dataset, tmp_path, capsys):
    import shutil

    def damaged(name: str) -> Path:
        d = tmp_path / name / "ds"
        shutil.copytree(tiny_dataset, d)
        return d

    bad_json = damaged("json")
    (bad_json / "manifest.json").write_text("{bad")
    scene = sorted((tiny_dataset / "scenes").glob("*.npz"))[0]
    cut = damaged("cut")
    (cut / "scenes" / scene.name).write_bytes(scene.read_bytes()[:5000])
    nosel = damaged("sel")
    (nosel / "splits").mkdir(exist_ok=True)
    (nosel / "splits" / "x.json").write_text(json.dumps({"format": "vgiga-selection"}))
    for ds, extra, says in ((bad_json, [], "not valid JSON"),
                            (cut, [], "not a readable scene file"),
                            (nosel, ["--selection", "x"], "'grasps' must be a list")):
        assert _train(ds, tmp_path / f"run-{ds.parent.name}", "--epochs", "1", *extra) == 2
        err = capsys.readouterr().err
        assert says in err and str(ds) in err and "Traceback" not in err


def test_a_selection_older_than_the_dataset_warns(tiny_dataset, tmp_path):
    import shutil

    from vgiga.dataset import read_dataset

    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds)
    first = sorted((ds / "scenes").glob("*.npz"))[0].stem
    (ds / "splits").mkdir(exist_ok=True)
    sel = {"format": "vgiga-selection", "lower_m": 0.02, "grasps": [[first, 0], [first, 1]]}
    (ds / "splits" / "x.json").write_text(json.dumps(sel))
    manifest = json.loads((ds / "manifest.json").read_text())
    manifest.pop("splits", None)
    (ds / "manifest.json").write_text(json.dumps(dict(manifest, splits={"scenes": 3})))
    with pytest.warns(UserWarning, match="made for 3 scenes, and .* now has 4 scenes"):
        read_dataset(ds, "x")
    (ds / "manifest.json").write_text(json.dumps(manifest))  # grown: the mark dropped
    with pytest.warns(UserWarning, match="before the dataset last grew"):
        read_dataset(ds, "x")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (ds / "manifest.json").write_text(json.dumps(dict(manifest, splits={"scenes": 4})))
        assert read_dataset(ds, "x").scene_ids == [first]
        sel.pop("lower_m")  # written by hand: no claim about coverage, no warning
        (ds / "manifest.json").write_text(json.dumps(manifest))
        (ds / "splits" / "x.json").write_text(json.dumps(sel))
        assert read_dataset(ds, "x").scene_ids == [first]


def test_export_refuses_a_name_the_server_would_not_serve(tiny_dataset, tmp_path, capsys):
    run = tmp_path / "run"
    assert _train(tiny_dataset, run, "--epochs", "1") == 0
    repo = tmp_path / "models"
    for name in ("../evil", "", ".hidden", "-x", "a/b"):
        assert main(["export", str(run), "--repo", str(repo), f"--name={name}",
                     "--version", "1"]) == 2
        assert "model name must be" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert main(["export", str(run), "--repo", str(tmp_path / "afile"), "--name", "vg",
                 "--version", "1"]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert not (tmp_path / "evil").exists() and not repo.exists()


@pytest.mark.parametrize("model", ["giga", "vgiga-cvae"])
def test_validation_scores_every_point_once(tiny_dataset, tmp_path, model):
    """Groups of 32 over scenes of 24 points: the loader fills each group with 8 repeats,
    which validation must not score (they weighed some points twice)."""
    import numpy as np
    import torch

    from vgiga.dataset import SceneGroupDataset, read_dataset, split_rows

    arrays = read_dataset(tiny_dataset)
    _, val_rows = split_rows(arrays, 0.25, 0)
    ds = SceneGroupDataset(arrays, val_rows, 32, 100, seed=1)
    real = np.concatenate([g[m] for g, m in zip(ds.groups, ds.real, strict=True)])
    assert sorted(real) == sorted(val_rows) and sum(len(g) for g in ds.groups) > len(real)
    assert ds[0]["real"].dtype == torch.bool
    out = tmp_path / "run"
    assert main(["train", "--dataset", str(tiny_dataset), "--model", model, "--out", str(out),
                 "--epochs", "1", "--batch-size", "2", "--grasps-per-item", "32",
                 "--val-fraction", "0.25", "--seed", "0", "--max-steps-per-epoch", "1",
                 *SMALL]) == 0
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {int(r["val_points"]) for r in rows} == {len(val_rows)}


def test_train_distils_the_encoder_from_a_teacher(tiny_dataset, tmp_path, capsys):
    """--teacher: the normalised plane distance to a frozen teacher encoder joins the
    loss (logged, falling), the cards name the teacher (no machine path), resume keeps
    it, and a teacher whose planes do not match is refused before anything is written."""
    from vgiga.checkpoint import save_random_checkpoint

    teacher = save_random_checkpoint(tmp_path / "models" / "big" / "1", "vgiga", seed=3,
                                     c_dim=8, unet_start_filters=16, hidden=16)
    out = tmp_path / "run"
    assert _train(tiny_dataset, out, "--epochs", "1", "--teacher", str(teacher),
                  "--lr", "3e-3") == 0
    assert _train(tiny_dataset, out, "--epochs", "4", "--resume") == 0
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    distill = [float(r["train_loss_distill"]) for r in rows]
    assert distill[-1] < 0.7 * distill[0], distill
    card = json.loads((out / "last" / "model_card.json").read_text())
    assert card["encoder_distilled_from"]["model"] == "big/1"
    assert card["encoder_distilled_from"]["sha256"] == load_model_version(teacher).digest
    assert card["train_config"]["teacher"] == "big/1"
    assert str(tmp_path) not in json.dumps(card)
    assert json.loads((out / "train_config.json").read_text())["teacher"] == str(teacher)

    capsys.readouterr()
    other = save_random_checkpoint(tmp_path / "models" / "wide" / "1", "vgiga", seed=3,
                                   c_dim=16, unet_start_filters=8, hidden=16)
    assert _train(tiny_dataset, tmp_path / "no", "--teacher", str(other)) == 2
    assert "planes have 16 channels, this run's model 8" in capsys.readouterr().err
    assert _train(tiny_dataset, tmp_path / "no", "--teacher", str(tmp_path / "none")) == 2
    assert "--teacher" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()


def test_train_init_encoder_copies_and_freezes_only_the_encoder(tiny_dataset, tmp_path,
                                                                 capsys):
    """--init-encoder takes the encoder of another model version (another registry model,
    other decoder shapes) and leaves the decoders fresh; --freeze-encoder keeps it bit for
    bit through training and resume while the decoders learn; the cards name the source;
    an encoder of other shapes, or a frozen encoder with nothing to start from, is refused
    before anything is written."""
    from vgiga.checkpoint import save_random_checkpoint

    src = save_random_checkpoint(tmp_path / "models" / "g" / "2", "giga", seed=5, c_dim=8,
                                 unet_start_filters=8, hidden=32, n_blocks=2)
    enc = {k: v for k, v in load_file(str(src / "model.safetensors")).items()
           if k.startswith("encoder.")}
    out = tmp_path / "run"
    assert _train(tiny_dataset, out, "--epochs", "1", "--init-encoder", str(src),
                  "--freeze-encoder", "--lr", "3e-3") == 0
    assert _train(tiny_dataset, out, "--epochs", "2", "--resume") == 0
    fresh = tmp_path / "fresh"
    assert _train(tiny_dataset, fresh, "--epochs", "1", "--lr", "3e-3") == 0
    last = load_file(str(out / "last" / "model.safetensors"))
    start = load_file(str(fresh / "last" / "model.safetensors"))
    assert all(torch.equal(last[k], v) for k, v in enc.items())
    moved = [k for k in last if not k.startswith("encoder.") and not torch.equal(
        last[k], start[k])]
    assert moved  # the decoders trained
    card = json.loads((out / "last" / "model_card.json").read_text())
    assert card["encoder_initialised_from"]["model"] == "g/2"
    assert card["encoder_initialised_from"]["sha256"] == load_model_version(src).digest
    assert card["train_config"]["init_encoder"] == "g/2"
    assert card["train_config"]["freeze_encoder"] is True
    md = (out / "last" / "model_card.md").read_text()
    assert "the encoder from `g/2`" in md and "kept fixed in training" in md
    assert str(tmp_path) not in json.dumps(card)
    # not frozen: the encoder starts from the source and then trains
    thawed = tmp_path / "thawed"
    assert _train(tiny_dataset, thawed, "--epochs", "1", "--init-encoder", str(src),
                  "--lr", "3e-3") == 0
    w = load_file(str(thawed / "last" / "model.safetensors"))
    assert any(not torch.equal(w[k], v) for k, v in enc.items())

    capsys.readouterr()
    wide = save_random_checkpoint(tmp_path / "models" / "w" / "1", "vgiga", seed=5,
                                  c_dim=8, unet_start_filters=16, hidden=16)
    assert _train(tiny_dataset, tmp_path / "no", "--init-encoder", str(wide)) == 2
    assert "unet_start_filters 16 (this run: 8)" in capsys.readouterr().err
    assert _train(tiny_dataset, tmp_path / "no", "--freeze-encoder") == 2
    assert "freeze_encoder needs init or init_encoder" in capsys.readouterr().err
    assert _train(tiny_dataset, tmp_path / "no", "--init-encoder", str(src), "--init",
                  str(wide)) == 2
    assert "exclude each other" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
    # resume refuses a flag the run did not have
    assert _train(tiny_dataset, fresh, "--epochs", "2", "--resume", "--freeze-encoder") == 2
    assert "--freeze-encoder" in capsys.readouterr().err
