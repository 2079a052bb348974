"""Checkpoints and the model-repository layout (docs/model_core.md, 'Checkpoint format').

A model version directory `models/<name>/<version>/` holds:

- `model.safetensors`: the weights (float32); never a pickle, and loading refuses a
  directory that contains pickle-format files (by suffix and by content); in the model
  repository, any file besides these four is refused (`VERSION_FILES`);
- `config.json`: {"format": "vgiga-model", "format_version": 1, "model": <registry
  name>, "model_config": ModelConfig, "inference": InferenceConfig}; unknown keys fail,
  and so does a value outside its range (`vgiga.config`, docs/model_core.md);
- `model_card.json` / `model_card.md`: training data manifest, metrics, the sha256 of
  `model.safetensors`, departures from the paper.

`load_model_version` returns a `ModelVersion` whose `detect` / `detect_batch` are the
inference pipeline of `vgiga.inference`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

import vgiga
from vgiga.config import ConfigError, InferenceConfig, ModelConfig, from_dict, to_dict
from vgiga.grasps import MODEL_NAME, DetectParams, DetectResult, TsdfVolume
from vgiga.inference import Detector
from vgiga.models import (
    ENCODER_NOTES,
    GraspModel,
    UnknownModelError,
    build_model,
    default_config,
    model_class,
    shape_departures,
)

FORMAT = "vgiga-model"
FORMAT_VERSION = 1
WEIGHTS = "model.safetensors"
CONFIG = "config.json"
CARD_JSON = "model_card.json"
CARD_MD = "model_card.md"
PICKLE_SUFFIXES = {".pt", ".pth", ".pkl", ".pickle", ".ckpt", ".bin", ".joblib"}


class CheckpointError(RuntimeError):
    """A model version directory cannot be loaded or does not behave; `reason` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class CheckpointConfig:
    """What `config.json` holds (besides the format tag)."""

    model: ModelConfig
    inference: InferenceConfig = field(default_factory=InferenceConfig)

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "model": self.model.name,
                "model_config": to_dict(self.model), "inference": to_dict(self.inference)}

    @classmethod
    def from_json(cls, data: Any) -> CheckpointConfig:
        if not isinstance(data, dict):
            raise ConfigError("expected a JSON object")
        known = {"format", "format_version", "model", "model_config", "inference"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown key(s) {unknown}; known: {sorted(known)}")
        if data.get("format") != FORMAT or data.get("format_version") != FORMAT_VERSION:
            raise ConfigError(f"format must be {FORMAT!r} version {FORMAT_VERSION},"
                              f" got {data.get('format')!r} {data.get('format_version')!r}")
        name = data.get("model")
        model_class(str(name))  # unknown model name -> UnknownModelError with the known list
        mcfg = from_dict(ModelConfig, data.get("model_config", {}))
        if mcfg.name != name:
            raise ConfigError(f"model {name!r} but model_config.name {mcfg.name!r}")
        return cls(mcfg, from_dict(InferenceConfig, data.get("inference", {})))


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def count_parameters(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def _state_tensors(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().to("cpu", torch.float32).contiguous()
            for k, v in model.state_dict().items()}


PROVENANCE = (("initialised_from", "all weights from"),
              ("encoder_initialised_from", "the encoder from"),
              ("encoder_distilled_from", "the encoder distilled from"))


def provenance_lines(card: dict[str, Any], depth: int = 0) -> list[str]:
    """Markdown lines for where a card's weights came from, following `initialised_from`
    back (each source's own sources one level deeper)."""
    ind = "  " * depth
    out = []
    if (card.get("train_config") or {}).get("freeze_encoder"):
        out.append(f"{ind}- the encoder was kept fixed in training (freeze_encoder)")
    for key, label in PROVENANCE:
        src = card.get(key)
        if isinstance(src, dict):
            out.append(f"{ind}- {label} `{src.get('model')}` (sha256 `{src.get('sha256')}`)")
            if key == "initialised_from" and depth < 8:
                out += provenance_lines(src, depth + 1)
    return out


def render_card_md(card: dict[str, Any]) -> str:
    """Human-readable model card from the card dict."""
    lines = [f"# Model card: {card.get('name', '?')} version {card.get('version', '?')}", ""]
    lines += [f"- registry model: `{card.get('model')}`",
              f"- sha256 of model.safetensors: `{card.get('sha256')}`",
              f"- parameters: {card.get('parameters')}",
              f"- predicts width: {card.get('predicts_width')}",
              f"- stochastic: {card.get('stochastic')}",
              f"- code version: {card.get('code_version')}", ""]
    if card.get("reason_to_ship"):  # why this version is in the shipped repository
        lines += ["## Why it ships", "", str(card["reason_to_ship"]), ""]
    if card.get("departures_from_paper"):
        lines += ["## Departures from the paper / GIGA", ""]
        lines += [f"- {d}" for d in card["departures_from_paper"]] + [""]
    prov = provenance_lines(card)
    if prov:
        lines += ["## Provenance", "", *prov, ""]
    if card.get("val_acc_definition"):
        lines += ["## Validation accuracy", "", str(card["val_acc_definition"]), ""]
    if card.get("metrics"):
        lines += ["## Metrics", "", "```json", json.dumps(card["metrics"], indent=2), "```", ""]
    if card.get("quality_calibration"):
        lines += ["## Quality calibration", "", "```json",
                  json.dumps(card["quality_calibration"], indent=2), "```", ""]
    if card.get("mesh_level"):  # the occupancy level include_mesh meshes
        lines += ["## Mesh level", "", "```json", json.dumps(card["mesh_level"], indent=2),
                  "```", ""]
    if card.get("training_data"):
        lines += ["## Training data", "", "```json",
                  json.dumps(card["training_data"], indent=2), "```", ""]
    if card.get("notes"):
        lines += ["## Notes", ""] + [f"- {n}" for n in card["notes"]] + [""]
    return "\n".join(lines)


def export_model(model: GraspModel, config: CheckpointConfig, out_dir: Path,
                 card: dict[str, Any] | None = None,
                 extra_writer: Callable[[Path], None] | None = None) -> Path:
    """Write a model version directory at `out_dir` (atomically: a temporary sibling
    directory renamed into place; an existing `out_dir` is replaced). `card` entries are
    added to the model card; `extra_writer(tmp_dir)` may add files (the trainer's resume
    state). Returns out_dir."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        # no metadata: safetensors writes its keys in hash order, and the same weights
        # must give the same file (and digest)
        save_file(_state_tensors(model), str(tmp / WEIGHTS))
        digest = sha256_file(tmp / WEIGHTS)
        (tmp / CONFIG).write_text(json.dumps(config.to_json(), indent=2) + "\n")
        cls = type(model)
        full = {
            "name": out_dir.parent.name, "version": out_dir.name, "model": config.model.name,
            "sha256": digest, "parameters": count_parameters(model),
            "predicts_width": config.model.predict_width, "stochastic": cls.stochastic,
            "code_version": vgiga.__version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "departures_from_paper": [*ENCODER_NOTES, *cls.departures,
                                      *shape_departures(config.model)],
            "val_acc_definition": cls.val_acc_definition,
        }
        full.update(card or {})
        full["sha256"] = digest
        (tmp / CARD_JSON).write_text(json.dumps(full, indent=2) + "\n")
        (tmp / CARD_MD).write_text(render_card_md(full))
        if extra_writer is not None:
            extra_writer(tmp)
        os.chmod(tmp, 0o755)
        for f in tmp.iterdir():
            os.chmod(f, 0o644)
        if out_dir.exists():
            old = out_dir.with_name(f".{out_dir.name}.old.{os.getpid()}")
            os.replace(out_dir, old)
            os.replace(tmp, out_dir)
            shutil.rmtree(old)
        else:
            os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def save_random_checkpoint(out_dir: Path, model_name: str = "vgiga", seed: int = 0,
                           **model_overrides: Any) -> Path:
    """A randomly initialised (seeded) model exported as a real version directory."""
    cfg = default_config(model_name, **model_overrides)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = build_model(cfg)
    return export_model(model, CheckpointConfig(cfg), Path(out_dir),
                        {"notes": [f"randomly initialised (seed {seed}); not trained"],
                         "metrics": {}, "training_data": None})


@dataclass
class ModelVersion:
    """A loaded, ready-to-serve model version (see module docstring)."""

    name: str
    version: str
    digest: str
    config: dict[str, Any]
    card: dict[str, Any]
    path: Path
    model: GraspModel
    checkpoint_config: CheckpointConfig
    detector: Detector = dataclasses.field(repr=False)

    @property
    def predicts_width(self) -> bool:
        return self.model.predicts_width

    @property
    def stochastic(self) -> bool:
        return type(self.model).stochastic

    def detect(self, vol: TsdfVolume, params: DetectParams, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> DetectResult:
        """Ranked grasps for one TSDF (positions in the caller's frame, metres)."""
        return self.detector.detect_batch([(vol, params)], max_samples, cancelled)[0]

    def detect_batch(self, items: Sequence[tuple[TsdfVolume, DetectParams]],
                     max_samples: int | None = None,
                     cancelled: Callable[[], bool] | None = None) -> list[DetectResult]:
        """The encoder runs once on the stacked batch; each result equals its detect().
        `max_samples`, `cancelled`: see `vgiga.inference.Detector.detect_batch`."""
        return self.detector.detect_batch(items, max_samples, cancelled)

    def verify(self) -> None:
        """Warm-up + sanity detect on the built-in TSDF; raises CheckpointError."""
        from vgiga.synthetic import demo_tsdf

        vol = TsdfVolume(demo_tsdf())
        params = DetectParams(num_samples=4, max_grasps=16, min_quality=0.0, seed=0,
                              include_mesh=False)
        try:
            raw, _ = self.detector.raw_samples(vol, params)
            res = self.detect(vol, params)
        except Exception as exc:  # surfaced as a load failure, with the cause
            raise CheckpointError(f"{self.path}: sanity detect failed: {exc!r}") from exc
        heads = [raw.quality, raw.rotation] + ([] if raw.width is None else [raw.width])
        if raw.quality.numel() == 0 or not all(torch.isfinite(t).all() for t in heads):
            raise CheckpointError(f"{self.path}: sanity detect gave no or non-finite outputs")
        if (raw.width is None) == self.predicts_width:
            raise CheckpointError(f"{self.path}: width presence disagrees with the config")
        for g in res.grasps:
            vals = [*g.position, *g.orientation, g.quality] + ([] if g.width is None
                                                              else [g.width])
            if not np.all(np.isfinite(vals)):
                raise CheckpointError(f"{self.path}: sanity detect gave non-finite values")
            if abs(np.linalg.norm(g.orientation) - 1.0) > 1e-4 or not 0 <= g.quality <= 1:
                raise CheckpointError(f"{self.path}: sanity detect gave an invalid grasp {g}")


# The files a model-repository version folder may hold; anything else is refused there.
VERSION_FILES = frozenset({WEIGHTS, CONFIG, CARD_JSON, CARD_MD})
# A model of this family is ~0.2-0.6 M parameters; 20 M (80 MB of float32) leaves room for
# far larger ones while refusing a config that would take the server's memory.
MAX_PARAMETERS = 20_000_000
MAX_HEADER_BYTES = 16 * 1024 * 1024  # a safetensors header of this family is ~10 KB
_SAFETENSORS_DTYPES = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4, "I16": 2,
                       "I8": 1, "U8": 1, "BOOL": 1}


def pickle_kind(head: bytes) -> str | None:
    """What pickle-based format a file's first bytes show, else None: a pickle of protocol
    2-5 starts with 0x80 and its protocol byte, torch.save's zip archive with 'PK\x03\x04'
    (also an empty or spanned zip), numpy's .npy may hold an object-array pickle."""
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return f"a pickle (protocol {head[1]})"
    if head[:4] in (b"PK\x03\x04", b"PK\x05\x06", b"PK\x07\x08"):
        return "a zip archive (torch.save's format, pickle inside)"
    if head[:6] == b"\x93NUMPY":
        return "a numpy .npy file (may hold a pickle)"
    return None


def check_version_files(path: Path, strict: bool) -> None:
    """Refuse pickle-format files, by suffix and by content. `strict` (a model-repository
    version folder): refuse every entry that is not one of VERSION_FILES, whatever its
    name; a training run's checkpoint folder also holds its resume state."""
    entries = sorted(path.iterdir(), key=lambda p: p.name)
    bad = []
    for p in entries:
        if p.suffix.lower() in PICKLE_SUFFIXES:
            bad.append(f"{p.name!r} (pickle-format suffix)")
            continue
        if p.is_file():
            try:
                with open(p, "rb") as f:
                    kind = pickle_kind(f.read(8))
            except OSError as exc:
                raise CheckpointError(f"{p}: cannot be read ({exc.strerror})") from exc
            if kind:
                bad.append(f"{p.name!r} ({kind})")
    if bad:
        raise CheckpointError(f"{path}: refusing to load a directory with pickle-format "
                              f"files {', '.join(bad)}; weights must be {WEIGHTS} only")
    if strict:
        unknown = [p.name + ("/" if p.is_dir() else "") for p in entries
                   if p.name not in VERSION_FILES or not p.is_file()]
        if unknown:
            raise CheckpointError(f"{path}: unknown entries {unknown}; a version folder "
                                  f"holds only {sorted(VERSION_FILES)}")


def _unreadable(path: Path, why: str) -> CheckpointError:
    return CheckpointError(f"{path}: not a readable safetensors file ({why})")


def safetensors_header(path: Path) -> dict[str, tuple[str, tuple[int, ...]]]:
    """Name -> (dtype, shape) of every tensor in a safetensors file, from its JSON header
    alone (8-byte little-endian header length, then the header); nothing is allocated
    for the tensors. Offsets must tile the data section exactly."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(8)
        if len(head) != 8:
            raise _unreadable(path, "shorter than 8 bytes")
        n = int.from_bytes(head, "little")
        if not 2 <= n <= min(MAX_HEADER_BYTES, size - 8):
            raise _unreadable(path, f"header length {n}, file size {size}, header limit "
                              f"{MAX_HEADER_BYTES}")
        raw = f.read(n)
    try:
        header = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _unreadable(path, f"the header is not JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise _unreadable(path, "the header is not a JSON object")
    out: dict[str, tuple[str, tuple[int, ...]]] = {}
    spans = []
    for name, info in header.items():
        if name == "__metadata__":
            continue
        try:
            dtype, shape, (start, end) = info["dtype"], info["shape"], info["data_offsets"]
            shape = tuple(int(d) for d in shape)
            ok = (dtype in _SAFETENSORS_DTYPES and all(d >= 0 for d in shape)
                  and isinstance(start, int) and isinstance(end, int)
                  and end - start == math.prod(shape) * _SAFETENSORS_DTYPES[dtype])
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            raise _unreadable(path, f"header entry {name!r} is malformed: {str(info)[:200]}")
        out[name] = (dtype, shape)
        spans.append((start, end))
    spans.sort()
    pos = 0
    for start, end in spans:
        if start != pos:
            raise _unreadable(path, "data offsets overlap or leave gaps")
        pos = end
    if pos != size - 8 - n:
        raise _unreadable(path, f"the header describes {pos} bytes of data, the file holds "
                          f"{size - 8 - n}")
    return out


def meta_shapes(cfg: ModelConfig) -> tuple[dict[str, tuple[int, ...]], int]:
    """The state-dict shapes and the parameter count of the model `cfg` describes, built
    on torch's meta device (no memory for the weights)."""
    with torch.device("meta"):
        model = build_model(cfg)
    shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    return shapes, count_parameters(model)


def check_weights_header(path: Path, cfg: ModelConfig) -> int:
    """Compare `path`'s safetensors header with the shapes `cfg` needs, before any tensor
    is allocated; refuse a model beyond MAX_PARAMETERS. Returns the parameter count."""
    expected, n_params = meta_shapes(cfg)
    if n_params > MAX_PARAMETERS:
        raise CheckpointError(f"{path}: model_config describes {n_params:,} parameters, "
                              f"beyond the limit of {MAX_PARAMETERS:,}")
    found = safetensors_header(path)
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    if missing or unexpected:
        raise CheckpointError(f"{path}: weights do not match model "
                              f"{cfg.name!r}: missing {missing[:5]}"
                              f"{'...' if len(missing) > 5 else ''}, unexpected "
                              f"{unexpected[:5]}{'...' if len(unexpected) > 5 else ''}")
    for k, shape in expected.items():
        dtype, got = found[k]
        if got != shape:
            raise CheckpointError(f"{path}: {k} has shape {got}, the config needs {shape}")
        if dtype not in ("F32", "F64", "F16", "BF16"):
            raise CheckpointError(f"{path}: {k} is {dtype}, not floating point")
    return n_params


def check_version_dir(path: Path, strict_files: bool = False
                      ) -> tuple[dict[str, Any], CheckpointConfig, dict[str, Any], str]:
    """Every check of a version folder that needs neither its tensors nor a model in
    memory; returns (config.json, its CheckpointConfig, the card, the weights' sha256).

    In this order, each before anything larger is read or built: the folder's files
    (`strict_files`: only VERSION_FILES, as the model repository requires), the config's
    values and ranges, the card, the weights' shapes from the safetensors header against
    a meta-device model and the parameter limit, the weights' digest against the card."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"{path}: not a directory")
    check_version_files(path, strict_files)
    for fname in (WEIGHTS, CONFIG):
        if not (path / fname).is_file():
            raise CheckpointError(f"{path}: missing {fname}")
    try:
        raw = json.loads((path / CONFIG).read_text())
        ckpt_cfg = CheckpointConfig.from_json(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path / CONFIG}: not valid JSON ({exc})") from exc
    except (ConfigError, UnknownModelError) as exc:
        raise CheckpointError(f"{path / CONFIG}: {exc}") from exc
    # The card is part of a version (weights + config + card) and carries the
    # weights' digest: without it a damaged weights file would load unchecked.
    if not (path / CARD_JSON).is_file():
        raise CheckpointError(f"{path}: missing {CARD_JSON} (the model card, with the sha256 "
                              "of the weights; `vgiga export` writes it)")
    try:
        card = json.loads((path / CARD_JSON).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path / CARD_JSON}: not valid JSON ({exc})") from exc
    if not isinstance(card, dict) or not isinstance(card.get("sha256"), str):
        raise CheckpointError(f"{path / CARD_JSON}: has no sha256 of {WEIGHTS}, so the "
                              "weights cannot be checked")
    check_weights_header(path / WEIGHTS, ckpt_cfg.model)
    digest = sha256_file(path / WEIGHTS)
    if card["sha256"] != digest:
        raise CheckpointError(f"{path}: sha256 of {WEIGHTS} is {digest} but the model card "
                              f"says {card['sha256']} (file changed or corrupt)")
    return raw, ckpt_cfg, card, digest


def load_model_version(path: Path, strict_files: bool = False) -> ModelVersion:
    """Load `models/<name>/<version>/`; raises CheckpointError(reason) on any problem.
    `check_version_dir` runs first; only then are the weights read and the model built."""
    path = Path(path)
    raw, ckpt_cfg, card, digest = check_version_dir(path, strict_files)
    try:
        tensors = load_file(str(path / WEIGHTS))
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{path / WEIGHTS}: not a readable safetensors file ({exc})"
                              ) from exc
    model = build_model(ckpt_cfg.model)
    expected = model.state_dict()
    for k, v in expected.items():  # the header matched these shapes and names
        if tuple(tensors[k].shape) != tuple(v.shape) or set(tensors) != set(expected):
            raise CheckpointError(f"{path / WEIGHTS}: changed while it was read")
        if not tensors[k].is_floating_point() or not torch.isfinite(tensors[k]).all():
            raise CheckpointError(f"{path / WEIGHTS}: {k} is not finite floating point")
    model.load_state_dict({k: t.to(torch.float32) for k, t in tensors.items()}, strict=True)
    model.eval()
    if ckpt_cfg.inference.num_threads > 0:
        torch.set_num_threads(ckpt_cfg.inference.num_threads)
    return ModelVersion(
        name=path.parent.name, version=path.name, digest=digest, config=raw, card=card,
        path=path, model=model, checkpoint_config=ckpt_cfg,
        detector=Detector(model, ckpt_cfg.inference),
    )


VERSION_NAME = re.compile(r"[1-9][0-9]*")  # the model repository's version folders


def version_target(repo: Path, name: str, version: str) -> Path:
    """`repo/name/version` after checking that the server would serve it there: a model
    name of 1-64 letters, digits, '.', '_' or '-' (not starting with '.' or '-'), a
    positive integer version, and a repository that is (or can become) a directory.
    Raises CheckpointError before anything is computed or written."""
    if MODEL_NAME.fullmatch(name) is None:
        raise CheckpointError(f"model name must be 1-64 letters, digits, '.', '_' or '-', "
                              f"starting with a letter or digit (what the server serves), "
                              f"got {name!r}")
    if VERSION_NAME.fullmatch(version) is None:
        raise CheckpointError(f"version must be a positive integer (the model repository's "
                              f"version folders are 1, 2, ...), got {version!r}")
    target = Path(repo) / name / version
    for parent in target.parents:  # the first one that exists must be a directory
        if parent.exists():
            if not parent.is_dir():
                raise CheckpointError(f"{parent} is not a directory: cannot write {target}")
            break
    return target


def export_run(run_dir: Path, repo: Path, name: str, version: str, which: str = "best",
               replace: bool = False) -> Path:
    """Copy a training run's `best` or `last` checkpoint to `repo/name/version` (the
    model-repository layout), validating it by loading it first. An existing version is
    refused unless `replace`: a server answers for a version by number, and clients pin
    it, so what a number names changes only on purpose."""
    target = version_target(Path(repo), name, version)
    if target.exists() and not replace:
        raise CheckpointError(f"{target} already exists; a model version is written once "
                              "(export as a new version, or pass --replace to overwrite it)")
    src = Path(run_dir) / which
    loaded = load_model_version(src)
    card = {k: v for k, v in loaded.card.items() if k not in ("name", "version", "sha256")}
    # the run folder's name, not this machine's path: cards ship with the repository
    card["exported_from"] = f"{src.resolve().parent.name}/{which}"
    out = export_model(loaded.model, loaded.checkpoint_config, target, card)
    load_model_version(out).verify()
    return out


def export_command(args: Any) -> int:
    import sys

    try:
        out = export_run(Path(args.run_dir), Path(args.repo), args.name, args.version,
                         args.which, replace=args.replace)
    except CheckpointError as exc:
        print(f"error: {exc.reason}", file=sys.stderr)
        return 2
    digest = sha256_file(out / WEIGHTS)
    print(f"exported {out} (sha256 {digest})")
    return 0
