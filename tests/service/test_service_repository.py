"""The model repository as an attacker or a careless deploy would fill it: hostile
configs, odd folder names, pickles without a suffix, unknown files; the load check's
deadline and memory bound; per-model locks; work dropped for callers that went away."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import pickle
import shutil
import threading
import time
import typing
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from serverproc import write_version

from vgiga.checkpoint import (
    CONFIG,
    MAX_PARAMETERS,
    WEIGHTS,
    CheckpointError,
    check_version_dir,
    load_model_version,
    meta_shapes,
    safetensors_header,
)
from vgiga.config import INFERENCE_RANGES, MODEL_RANGES, InferenceConfig, ModelConfig
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga_service.engine import InferenceEngine
from vgiga_service.errors import ServiceError
from vgiga_service.loadguard import LoadLimits, LoadRefusedError, check_in_child
from vgiga_service.metrics import ServiceMetrics
from vgiga_service.repository import LoadedVersion, ModelRepository

# The findings: each is a config.json edit of a good version (weights and card untouched,
# so the card's sha256 still matches) and the field the refusal must name.
HOSTILE = {
    "mask_dilation": ("inference", 10**9),
    "hidden": ("model_config", 16384),
    "unet_depth": ("model_config", 12),
}


def hostile_copy(src: Path, dst: Path, key: str) -> Path:
    """`src` copied to `dst` (through a hidden folder) with one hostile config value."""
    section, value = HOSTILE[key]
    tmp = dst.with_name(f".incoming-{dst.name}")
    shutil.copytree(src, tmp)
    cfg = json.loads((tmp / CONFIG).read_text())
    cfg[section][key] = value
    (tmp / CONFIG).write_text(json.dumps(cfg))
    tmp.rename(dst)
    return dst


# --- config ranges ------------------------------------------------------------------------


def test_every_numeric_config_value_has_a_range() -> None:
    for cls, ranges in ((ModelConfig, MODEL_RANGES), (InferenceConfig, INFERENCE_RANGES)):
        hints = typing.get_type_hints(cls)
        numeric = {f.name for f in dataclasses.fields(cls) if hints[f.name] in (int, float)}
        assert numeric == set(ranges), cls.__name__
        default = cls()
        for key, (lo, hi) in ranges.items():  # the defaults lie inside
            assert lo <= getattr(default, key) <= hi, key


@pytest.mark.parametrize("key", sorted(HOSTILE))
def test_a_hostile_config_value_is_refused_by_name_before_anything_is_built(
        tmp_path: Path, key: str) -> None:
    good = write_version(tmp_path, "vgiga", 1, seed=0)
    bad = hostile_copy(good, tmp_path / "vgiga" / "2", key)
    t0 = time.monotonic()
    with pytest.raises(CheckpointError, match=f"{key} must be in"):
        check_version_dir(bad, strict_files=True)
    assert time.monotonic() - t0 < 2.0


def test_nan_and_infinite_values_are_outside_every_range() -> None:
    with pytest.raises(ValueError, match="smoothing_sigma must be a finite number"):
        InferenceConfig(smoothing_sigma=float("nan")).validate()
    with pytest.raises(ValueError, match="quality_logit_bias must be a finite number"):
        InferenceConfig(quality_logit_bias=float("inf")).validate()


# --- the weights' header against a meta-device model ----------------------------------------


def test_header_shapes_are_compared_with_a_meta_model_and_the_size_limit_holds(
        tmp_path: Path) -> None:
    good = write_version(tmp_path, "vgiga", 1, seed=0)
    cfg = json.loads((good / CONFIG).read_text())
    shapes, n = meta_shapes(ModelConfig(**{k: v for k, v in cfg["model_config"].items()}))
    header = safetensors_header(good / WEIGHTS)
    assert {k: s for k, (_, s) in header.items()} == shapes
    assert json.loads((good / "model_card.json").read_text())["parameters"] == n

    # in range, but another shape than the weights: refused from the header
    tmp = tmp_path / "vgiga" / ".w"
    shutil.copytree(good, tmp)
    cfg["model_config"]["hidden"] = 64
    (tmp / CONFIG).write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError,
                       match=r"has shape \(32, 3\), the config needs \(64, 3\)"):
        check_version_dir(tmp, strict_files=True)

    # every value in range, yet a model far beyond the parameter limit: refused with the
    # number, from the meta model (~1.5e8 parameters would be 600 MB of float32)
    cfg["model_config"].update(c_dim=256, unet_start_filters=256, unet_depth=4)
    (tmp / CONFIG).write_text(json.dumps(cfg))
    t0 = time.monotonic()
    with pytest.raises(CheckpointError) as e:
        check_version_dir(tmp, strict_files=True)
    assert time.monotonic() - t0 < 5.0
    assert f"beyond the limit of {MAX_PARAMETERS:,}" in e.value.reason
    assert "model_config describes 1" in e.value.reason


def test_a_truncated_or_lying_safetensors_header_is_refused(tmp_path: Path) -> None:
    good = write_version(tmp_path, "vgiga", 1, seed=0)
    data = (good / WEIGHTS).read_bytes()
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(data[:-4])
    with pytest.raises(CheckpointError, match=r"describes \d+ bytes of data"):
        safetensors_header(bad)
    bad.write_bytes((10**12).to_bytes(8, "little") + data[8:])
    with pytest.raises(CheckpointError, match="header length 1000000000000"):
        safetensors_header(bad)


# --- files in a version folder -------------------------------------------------------------


@pytest.mark.parametrize(("name", "content", "message"), [
    ("weights", pickle.dumps({"w": [1, 2]}, protocol=4), "a pickle \\(protocol 4\\)"),
    ("model_card.md", pickle.dumps([1], protocol=2), "a pickle \\(protocol 2\\)"),
    ("extra", b"PK\x03\x04" + bytes(60), "a zip archive"),
    ("model.pt", b"not even a pickle", "pickle-format suffix"),
    ("README.txt", b"notes", "unknown entries \\['README.txt'\\]"),
])
def test_a_version_folder_holds_only_the_known_files(tmp_path: Path, name: str,
                                                     content: bytes, message: str) -> None:
    """A pickle is known by its content whatever its name; any other unknown file is
    refused in the repository too (a training run's folder may hold its resume state)."""
    good = write_version(tmp_path, "vgiga", 1, seed=0)
    (good / name).write_bytes(content)
    with pytest.raises(CheckpointError, match=message):
        check_version_dir(good, strict_files=True)
    if name == "README.txt":
        check_version_dir(good, strict_files=False)


# --- version folder names ------------------------------------------------------------------


def test_only_plain_positive_integers_are_versions(tmp_path: Path,
                                                   caplog: pytest.LogCaptureFixture) -> None:
    """`05` must not shadow `5` (which one won depended on the listing order), `²` is a
    digit to str.isdigit but no version; each is skipped with a warning naming it."""
    write_version(tmp_path, "vgiga", 5, seed=0)
    for odd in ("05", "²", "0", "5a", "-1"):
        (tmp_path / "vgiga" / odd).mkdir()
    repo = ModelRepository(tmp_path)
    with caplog.at_level(logging.WARNING, logger="vgiga.service.repository"):
        changes = repo.reload("vgiga")
    assert [(c.version, c.status) for c in changes] == [(5, "loaded")]
    warned = " ".join(r.getMessage() for r in caplog.records)
    for odd in ("05", "²", "0", "5a", "-1"):
        assert f"skipping the folder {odd!r}" in warned
    assert sorted(repo.skipped()["vgiga"]) == sorted(["05", "²", "0", "5a", "-1"])
    assert repo.resolve("vgiga", 5).path == tmp_path / "vgiga" / "5"


# --- the load check: deadline, memory, a crash ------------------------------------------------


def test_the_load_check_is_stopped_at_its_deadline(tmp_path: Path) -> None:
    good = write_version(tmp_path, "vgiga", 1, seed=0)
    t0 = time.monotonic()
    with pytest.raises(LoadRefusedError, match=r"did not finish within 0\.5 s"):
        check_in_child(good, LoadLimits(timeout_s=0.5, memory_mb=4096))
    assert time.monotonic() - t0 < 10.0


def test_the_load_check_runs_under_its_memory_bound(tmp_path: Path) -> None:
    """600 MiB of address space: torch imports, loading and the sanity detect do not fit;
    the child says so and the caller's memory is not touched."""
    good = write_version(tmp_path, "vgiga", 1, seed=0)
    with pytest.raises(LoadRefusedError, match="memory bound of 600 MiB"):
        check_in_child(good, LoadLimits(timeout_s=120, memory_mb=600))
    assert check_in_child(good, LoadLimits(timeout_s=120))["ok"] is True


# --- per-model locks --------------------------------------------------------------------------


def test_a_slow_reload_of_one_model_does_not_block_another(tmp_path: Path) -> None:
    write_version(tmp_path, "a", 1, seed=0)
    write_version(tmp_path, "b", 1, seed=1)
    (tmp_path / "default").write_text("b\n")
    entered, release = threading.Event(), threading.Event()

    def loader(path: Path) -> object:
        if path.parent.name == "a":  # a load that takes as long as its check's deadline
            entered.set()
            release.wait(60)
        return load_model_version(path, strict_files=True)

    repo = ModelRepository(tmp_path, loader=loader)
    slow = threading.Thread(target=repo.reload, args=("a",))
    slow.start()
    try:
        assert entered.wait(60)
        assert [c.status for c in repo.reload("b")] == ["loaded"]  # while a's lock is held
        assert repo.ready and "a" not in repo.loaded()
    finally:
        release.set()
        slow.join(60)
    assert sorted(repo.loaded()) == ["a", "b"]


def test_a_rejected_version_is_remembered_until_its_files_change(tmp_path: Path) -> None:
    good = write_version(tmp_path, "vgiga", 1, seed=0)
    hostile_copy(good, tmp_path / "vgiga" / "2", "hidden")
    calls: list[str] = []

    def loader(path: Path) -> object:
        calls.append(path.name)
        check_version_dir(path, strict_files=True)
        return load_model_version(path, strict_files=True)

    repo = ModelRepository(tmp_path, loader=loader, checkpoint_error=CheckpointError)
    first = repo.reload("vgiga")
    assert [c.status for c in first] == ["loaded", "rejected"]
    assert [(c.name, c.version) for c in repo.rejected()] == [("vgiga", 2)]
    assert repo.describe()["rejected"][0]["reason"].endswith("hidden must be in [1, 1024], "
                                                             "got 16384")
    again = repo.reload("vgiga")
    assert [c.status for c in again] == ["unchanged", "rejected"] and calls == ["1", "2"]
    shutil.rmtree(tmp_path / "vgiga" / "2")
    repo.reload("vgiga")
    assert repo.rejected() == []


# --- queued work of callers that went away -------------------------------------------------


class _GatedModel:
    """Blocks its first detect until `gate` is set (the worker is busy); counts calls."""

    def __init__(self) -> None:
        self.started, self.gate = threading.Event(), threading.Event()
        self.seeds: list[int] = []

    def detect(self, vol: TsdfVolume, params: DetectParams, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> str:
        self.started.set()
        self.gate.wait(30)
        self.seeds.append(params.seed)
        return f"r{params.seed}"

    def detect_batch(self, items: list, max_samples: int | None = None,
                     cancelled: Callable[[], bool] | None = None) -> list[str]:
        return [self.detect(v, p) for v, p in items]


@pytest.mark.parametrize("how", ["disconnect", "cancel"])
def test_queued_work_of_a_caller_that_went_away_is_never_computed(how: str) -> None:
    """`disconnect`: an HTTP client closed its connection (the `gone` watcher returns);
    `cancel`: a gRPC call cancelled (its handler task is cancelled). Either way the queued
    job is dropped, counted in vgiga_dropped_requests, and the model never sees it."""
    metrics = ServiceMetrics()
    engine = InferenceEngine(workers=1, max_batch=1, max_queue=8, metrics=metrics)
    engine.start()
    model = _GatedModel()
    entry = LoadedVersion("m", 1, model, Path("."), (), 0.0)
    vol = TsdfVolume(np.zeros((40, 40, 40), np.float32))

    async def scenario() -> None:
        busy = asyncio.ensure_future(engine.run(entry, vol, DetectParams(seed=1), None))
        assert await asyncio.to_thread(model.started.wait, 30)
        went_away = asyncio.Event()
        doomed = asyncio.ensure_future(engine.run(entry, vol, DetectParams(seed=2), None,
                                                  gone=went_away.wait))
        await asyncio.sleep(0)  # queued behind the busy one
        assert engine.pending == 2
        if how == "disconnect":
            went_away.set()
            with pytest.raises(ServiceError, match="closed the connection"):
                await doomed
        else:
            doomed.cancel()
            with pytest.raises(asyncio.CancelledError):
                await doomed
        model.gate.set()
        assert (await busy).result == "r1"
        after = asyncio.ensure_future(engine.run(entry, vol, DetectParams(seed=3), None))
        assert (await after).result == "r3"  # the worker went past the dropped job

    try:
        asyncio.run(scenario())
    finally:
        engine.stop()
    assert model.seeds == [1, 3]
    assert metrics.dropped.labels("cancelled")._value.get() == 1
