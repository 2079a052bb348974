"""Checkpoints: round trip, and every broken version directory fails with a reason."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from vgiga.checkpoint import (
    CheckpointError,
    load_model_version,
    save_random_checkpoint,
    sha256_file,
)
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.models import known_models
from vgiga.synthetic import demo_tsdf


@pytest.fixture(scope="module")
def random_version(tmp_path_factory) -> Path:
    return save_random_checkpoint(tmp_path_factory.mktemp("repo") / "vgiga" / "1", "vgiga", 4)


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "m" / "2"
    shutil.copytree(src, dst)
    return dst


@pytest.mark.parametrize("name", known_models())
def test_save_load_gives_identical_outputs(name, tmp_path):
    path = save_random_checkpoint(tmp_path / name / "3", name, seed=11)
    a = load_model_version(path)
    b = load_model_version(path)
    assert (a.name, a.version, a.digest) == (name, "3", sha256_file(path / "model.safetensors"))
    assert a.card["sha256"] == a.digest and a.config["model"] == name
    assert set(p.name for p in path.iterdir()) == {
        "model.safetensors", "config.json", "model_card.json", "model_card.md"}
    x = torch.from_numpy(demo_tsdf())[None]
    with torch.inference_mode():
        assert torch.equal(a.model.encode(x), b.model.encode(x))
    params = DetectParams(num_samples=6, min_quality=0.0, seed=2)
    (sa, ia), (sb, ib) = (m.detector.raw_samples(TsdfVolume(demo_tsdf()), params)
                          for m in (a, b))
    assert (ia == ib).all() and torch.equal(sa.quality, sb.quality)
    assert torch.equal(sa.rotation, sb.rotation)
    assert (sa.width is None) == (name == "vgiga")
    assert sa.width is None or torch.equal(sa.width, sb.width)
    ra, rb = a.detect(TsdfVolume(demo_tsdf()), params), b.detect(TsdfVolume(demo_tsdf()), params)
    assert ra.grasps == rb.grasps
    a.verify()
    # same seed, same weights: the random checkpoint itself is reproducible
    again = save_random_checkpoint(tmp_path / name / "4", name, seed=11)
    assert sha256_file(again / "model.safetensors") == a.digest
    assert a.predicts_width == (name != "vgiga") and a.stochastic == (name != "giga")


@pytest.mark.quick
def test_missing_files(random_version, tmp_path):
    with pytest.raises(CheckpointError, match="not a directory"):
        load_model_version(tmp_path / "nope")
    for fname in ("model.safetensors", "config.json", "model_card.json"):
        d = _copy(random_version, tmp_path / fname)
        (d / fname).unlink()
        with pytest.raises(CheckpointError, match=f"missing {fname}"):
            load_model_version(d)
    # a card without the digest: a damaged weights file would load unchecked
    d = _copy(random_version, tmp_path / "nodigest")
    card = json.loads((d / "model_card.json").read_text())
    del card["sha256"]
    (d / "model_card.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match="has no sha256"):
        load_model_version(d)


@pytest.mark.quick
def test_corrupt_safetensors(random_version, tmp_path):
    d = _copy(random_version, tmp_path)
    raw = (d / "model.safetensors").read_bytes()
    (d / "model.safetensors").write_bytes(raw[: len(raw) // 2])
    _set_digest(d)  # a card that matches: the parser itself must catch it
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_model_version(d)


@pytest.mark.quick
def test_digest_mismatch(random_version, tmp_path):
    d = _copy(random_version, tmp_path)
    t = load_file(str(d / "model.safetensors"))
    key = next(iter(t))
    t[key] = t[key] + 1.0
    save_file(t, str(d / "model.safetensors"))
    with pytest.raises(CheckpointError, match="sha256"):
        load_model_version(d)


def _rewrite_weights(d: Path, change) -> None:
    t = load_file(str(d / "model.safetensors"))
    change(t)
    save_file(t, str(d / "model.safetensors"))
    _set_digest(d)


def _set_digest(d: Path) -> None:
    card = json.loads((d / "model_card.json").read_text())
    card["sha256"] = sha256_file(d / "model.safetensors")
    (d / "model_card.json").write_text(json.dumps(card))


def test_wrong_shapes_missing_and_unexpected_tensors(random_version, tmp_path):
    d = _copy(random_version, tmp_path / "a")
    _rewrite_weights(d, lambda t: t.__setitem__("occ_decoder.fc_out.weight", torch.zeros(2, 32)))
    with pytest.raises(CheckpointError, match="has shape"):
        load_model_version(d)
    d = _copy(random_version, tmp_path / "b")
    _rewrite_weights(d, lambda t: t.pop("occ_decoder.fc_out.bias"))
    with pytest.raises(CheckpointError, match="missing"):
        load_model_version(d)
    d = _copy(random_version, tmp_path / "c")
    _rewrite_weights(d, lambda t: t.__setitem__("extra.weight", torch.zeros(1)))
    with pytest.raises(CheckpointError, match="unexpected"):
        load_model_version(d)
    d = _copy(random_version, tmp_path / "d")
    _rewrite_weights(d, lambda t: t["occ_decoder.fc_out.bias"].fill_(float("nan")))
    with pytest.raises(CheckpointError, match="not finite"):
        load_model_version(d)


def test_config_errors(random_version, tmp_path):
    cases = {
        "unknown key": lambda c: c["model_config"].update(latent=3),
        "unknown key(s) ['extra']": lambda c: c.update(extra=1),
        "known models": lambda c: c.update(model="vgn"),
        "format": lambda c: c.update(format_version=99),
        "the config needs": lambda c: c["model_config"].update(latent_dim=32),
    }
    for i, (msg, change) in enumerate(cases.items()):
        d = _copy(random_version, tmp_path / str(i))
        cfg = json.loads((d / "config.json").read_text())
        change(cfg)
        (d / "config.json").write_text(json.dumps(cfg))
        with pytest.raises(CheckpointError, match=re.escape(msg)):
            load_model_version(d)
    d = _copy(random_version, tmp_path / "json")
    (d / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_model_version(d)


@pytest.mark.quick
def test_refuses_pickle_files(random_version, tmp_path):
    d = _copy(random_version, tmp_path)
    torch.save({"w": torch.zeros(1)}, d / "model.pt")
    with pytest.raises(CheckpointError, match="pickle"):
        load_model_version(d)


def test_verify_catches_a_broken_model(random_version, tmp_path):
    d = _copy(random_version, tmp_path)
    m = load_model_version(d)
    with torch.no_grad():
        m.model.grasp_decoder.fc_out.bias.fill_(float("inf"))
    with pytest.raises(CheckpointError, match="non-finite"):
        m.verify()


def test_weights_are_float32_and_finite(random_version):
    t = load_file(str(random_version / "model.safetensors"))
    assert all(v.dtype == torch.float32 and torch.isfinite(v).all() for v in t.values())
    assert np.isclose(sum(v.numel() for v in t.values()),
                      load_model_version(random_version).card["parameters"])
