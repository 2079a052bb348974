"""Typed configs of the model core: one dataclass per component, strict (de)serialisation.

Every checkpoint stores the model config and the inference defaults (`config.json`) and
every run directory stores the training config, so that each can be rebuilt exactly.
Unknown keys fail loudly, and so does a value of the wrong type.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar


class ConfigError(ValueError):
    """A config dict does not describe a valid config (unknown key, wrong type, bad value)."""


T = TypeVar("T")


def _check_type(cls_name: str, name: str, value: Any, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _check_type(cls_name, name, value, arg)
            except ConfigError:
                continue
        raise ConfigError(f"{cls_name}.{name}: {value!r} is not a {hint}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{cls_name}.{name}: {value!r} is not one of {list(args)}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{cls_name}.{name}: expected a list, got {value!r}")
        inner = args[0] if args else Any
        items = [_check_type(cls_name, name, v, inner) for v in value]
        return tuple(items) if origin is tuple else items
    if hint is Any:
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{cls_name}.{name}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{cls_name}.{name}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{cls_name}.{name}: expected true/false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{cls_name}.{name}: expected a string, got {value!r}")
        return value
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value)
    raise ConfigError(f"{cls_name}.{name}: unsupported type {hint}")


def from_dict(cls: type[T], data: Any) -> T:
    """Build dataclass `cls` from `data`, rejecting unknown keys and wrong types."""
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__}: expected a JSON object, got {type(data).__name__}")
    config_for = getattr(cls, "config_for", None)
    if config_for is not None:  # a model config: the class of the model it names
        cls = config_for(data)
        data = _drop_unused_keys(cls, data)
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(
            f"{cls.__name__}: unknown key(s) {unknown}; known keys are {sorted(known)}"
        )
    kwargs = {k: _check_type(cls.__name__, k, v, hints[k]) for k, v in data.items()}
    try:
        obj = cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from exc
    validate = getattr(obj, "validate", None)
    if validate is not None:
        validate()
    return obj


def to_dict(obj: Any) -> dict[str, Any]:
    """JSON-ready dict of a config dataclass (tuples become lists)."""
    return json_ready(dataclasses.asdict(obj))


def json_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value


# --- ranges --------------------------------------------------------------------------
# Every value a checkpoint's config.json may hold, with the closed range it must lie in
# (docs/model_core.md, "Config ranges"). A model version comes from a shared volume, so
# these are checked before anything is built from them: a value outside its range would
# otherwise build a model of any size or run a post-processing loop of any length.

GRID = 40  # voxels per edge of the TSDF grid every model of this family reads
GRID_EDGE_M = 0.30  # metres per grid edge at the training voxel size (0.0075 m)
# The tri-plane U-Net halves its 40 x 40 planes (depth - 1) times and must get back to
# 40 exactly: 40 = 2^3 * 5, so at most 3 halvings.
MAX_UNET_DEPTH = 4

MODEL_RANGES: dict[str, tuple[float, float]] = {
    "c_dim": (1, 256),
    "unet_depth": (1, MAX_UNET_DEPTH),
    "unet_start_filters": (1, 256),
    "hidden": (1, 1024),
    "n_blocks": (1, 16),
    "latent_dim": (1, 512),
    # latent_block: in [0, n_blocks - 1], checked by LatentModelConfig.validate
    "kl_weight": (0.0, 1000.0),
    "train_samples": (1, 256),
    "width_weight": (0.0, 1000.0),
    "occ_weight": (0.0, 1000.0),
    "prior_quality_samples": (0, 64),
}

INFERENCE_RANGES: dict[str, tuple[float, float]] = {
    "tsdf_mask_threshold": (0.0, 1.0),
    "mask_dilation": (0, GRID),
    # the smoothing reaches 4 sigma: beyond a quarter of the grid it only flattens
    "smoothing_sigma": (0.0, GRID / 4),
    "nms_window": (1, GRID),
    "border_xy_voxels": (0, GRID // 2),
    "border_z_voxels": (0, GRID),
    "width_min_m": (0.0, GRID_EDGE_M),  # and <= width_max_m
    "width_max_m": (0.0, GRID_EDGE_M),
    "dedup_angle_deg": (0.0, 180.0),
    "num_threads": (0, 256),
    # a calibration keeps the ranking (scale > 0)
    "quality_logit_scale": (1e-3, 100.0),
    "quality_logit_bias": (-100.0, 100.0),
    # probability 4.5e-5 to 0.99995: beyond it the mesh is the workspace or nothing
    "mesh_logit_level": (-10.0, 10.0),
}


def check_ranges(obj: Any, ranges: dict[str, tuple[float, float]]) -> None:
    """Raise ConfigError naming the first field of `obj` outside its range (NaN and
    infinities are outside every range)."""
    cls = type(obj).__name__
    for key, (lo, hi) in ranges.items():
        if not hasattr(obj, key):  # a key of another model's config class
            continue
        value = getattr(obj, key)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{cls}.{key} must be a finite number in [{lo}, {hi}], "
                              f"got {value}")
        if not lo <= value <= hi:
            raise ConfigError(f"{cls}.{key} must be in [{lo}, {hi}], got {value}")


def _help(text: str) -> dict[str, str]:
    """Field metadata: the line `vgiga train --help` shows for a model config key."""
    return {"help": text}


@dataclass(frozen=True)
class ModelConfig:
    """What every registered model has (see `vgiga.models`): the encoder, GIGA's
    tri-plane ConvONet, and ConvONet local decoders for occupancy, quality and width,
    with their loss weights.

    Each model has its own subclass, chosen by `name` (`MODEL_CONFIGS`); building
    `ModelConfig` from a dict (`from_dict`) picks it, so a key the model does not have
    fails like any unknown key.
    """

    name: str = field(default="", metadata=_help("registered model name"))
    c_dim: int = field(default=32, metadata=_help("feature channels per plane"))
    unet_depth: int = field(default=3, metadata=_help("2D U-Net depth"))
    unet_start_filters: int = field(default=32, metadata=_help("2D U-Net start filters"))
    shared_unet: bool = field(default=True, metadata=_help(
        "one 2D U-Net for all three planes (GIGA's code) or three"))
    hidden: int = field(default=32, metadata=_help("decoder width"))
    n_blocks: int = field(default=5, metadata=_help("decoder residual blocks"))
    width_weight: float = field(default=0.01, metadata=_help(
        "weight of the squared width error, in voxel units"))
    occ_weight: float = field(default=1.0, metadata=_help("weight of the occupancy loss"))
    predict_width: bool = field(default=True, metadata=_help("decode the gripper width"))

    @classmethod
    def config_for(cls, data: dict[str, Any]) -> type[ModelConfig]:
        """The config class of the model `data["name"]` names (a subclass of `cls`)."""
        name = data.get("name")
        chosen = MODEL_CONFIGS.get(name) if isinstance(name, str) else None
        if chosen is None:
            raise ConfigError(f"{cls.__name__}: 'name' must be one of "
                              f"{sorted(MODEL_CONFIGS)}, got {name!r}")
        if not issubclass(chosen, cls):
            raise ConfigError(f"{cls.__name__}: model {name!r} has a {chosen.__name__}")
        return chosen

    def validate(self) -> None:
        cls_name = type(self).__name__
        if MODEL_CONFIGS.get(self.name) is not type(self):
            raise ConfigError(f"{cls_name}.name must be one of the models it configures, "
                              f"got {self.name!r}")
        for key in ("c_dim", "unet_depth", "unet_start_filters", "hidden", "n_blocks"):
            if getattr(self, key) < 1:
                raise ConfigError(f"{cls_name}.{key} must be >= 1, got {getattr(self, key)}")
        for key in ("width_weight", "occ_weight"):
            if getattr(self, key) < 0:
                raise ConfigError(f"{cls_name}.{key} must be >= 0, got {getattr(self, key)}")
        check_ranges(self, MODEL_RANGES)


@dataclass(frozen=True)
class GigaConfig(ModelConfig):
    """`giga`: GIGA, one quality, rotation and width per grasp centre."""

    name: str = "giga"


@dataclass(frozen=True)
class LatentModelConfig(ModelConfig):
    """The models that decode grasps from a latent sample z (`vgiga`, `vgiga-cvae`)."""

    latent_dim: int = field(default=64, metadata=_help("latent size (paper default 64)"))
    # the blocks before it see the centre only and run once per centre at inference, not
    # once per sample
    latent_block: int = field(default=0, metadata=_help(
        "the grasp decoder's block before which z enters (0: at its input)"))
    kl_weight: float = field(default=0.1, metadata=_help("w of the KL term in the loss"))
    train_samples: int = field(default=10, metadata=_help(
        "latent samples per centre during training (paper: 10)"))

    def validate(self) -> None:
        super().validate()
        cls_name = type(self).__name__
        for key in ("latent_dim", "train_samples"):
            if getattr(self, key) < 1:
                raise ConfigError(f"{cls_name}.{key} must be >= 1, got {getattr(self, key)}")
        if not 0 <= self.latent_block < self.n_blocks:
            raise ConfigError(f"{cls_name}.latent_block must be in [0, n_blocks - 1 = "
                              f"{self.n_blocks - 1}], got {self.latent_block}")
        if self.kl_weight < 0:
            raise ConfigError(f"{cls_name}.kl_weight must be >= 0, got {self.kl_weight}")


@dataclass(frozen=True)
class VgigaConfig(LatentModelConfig):
    """`vgiga`: the paper's conditional VAE over the rotation, no width."""

    name: str = "vgiga"
    predict_width: bool = False


@dataclass(frozen=True)
class VgigaCvaeConfig(LatentModelConfig):
    """`vgiga-cvae`: the conditional VAE trained on every tried yaw of a grasp point."""

    name: str = "vgiga-cvae"
    # w = 0.01, not the paper's 0.1: at 0.1 the posterior collapsed in our runs (see the
    # model's class in vgiga.models)
    kl_weight: float = field(default=0.01, metadata=_help("w of the KL term in the loss"))
    prior: typing.Literal["standard", "learned"] = field(default="learned", metadata=_help(
        "the latent prior: N(0, I) or learned from the centre's features"))
    # prior samples per grasp point trained as inference uses them (rotation pulled to the
    # nearest successful yaw, quality against the yaw they land on)
    prior_quality_samples: int = field(default=4, metadata=_help(
        "prior samples per grasp point trained as inference draws them (0 = off)"))

    def validate(self) -> None:
        super().validate()
        if self.prior_quality_samples < 0:
            raise ConfigError("VgigaCvaeConfig.prior_quality_samples must be >= 0, got "
                              f"{self.prior_quality_samples}")


# The config class of each registered model, by its name.
MODEL_CONFIGS: dict[str, type[ModelConfig]] = {
    "giga": GigaConfig, "vgiga": VgigaConfig, "vgiga-cvae": VgigaCvaeConfig}

# Checkpoints and runs written while the three models shared one config class hold every
# key of it, with its defaults where a model did not use the key. Reading those, a key the
# model's class lacks is dropped when it holds that old default; any other value fails.
UNUSED_KEY_DEFAULTS: dict[str, Any] = {
    "latent_dim": 64, "latent_block": 0, "kl_weight": 0.1, "train_samples": 10,
    "prior": "learned", "prior_quality_samples": 4}


def _drop_unused_keys(cls: type[ModelConfig], data: dict[str, Any]) -> dict[str, Any]:
    own = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in data.items()
            if k in own or k not in UNUSED_KEY_DEFAULTS or v != UNUSED_KEY_DEFAULTS[k]}


def model_config_keys() -> list[str]:
    """`vgiga train --help`'s listing of the model config keys (`--set KEY=VALUE`): one
    line per key, with its type, default per model and help, from the dataclass fields of
    every model's config class."""
    models = sorted(MODEL_CONFIGS)
    by_model = {m: {f.name: f for f in dataclasses.fields(MODEL_CONFIGS[m])} for m in models}
    keys = list(dict.fromkeys(k for m in models for k in by_model[m] if k != "name"))
    lines = []
    for key in keys:
        have = [m for m in models if key in by_model[m]]
        hint = typing.get_type_hints(MODEL_CONFIGS[have[0]])[key]
        kind = (" | ".join(json.dumps(a) for a in typing.get_args(hint))
                if typing.get_origin(hint) is typing.Literal else hint.__name__)
        groups: dict[str, list[str]] = {}
        for m in have:
            groups.setdefault(json.dumps(by_model[m][key].default), []).append(m)
        if len(groups) == 1 and len(have) == len(models):
            defaults = next(iter(groups))
        else:
            defaults = "; ".join(f"{d} ({', '.join(ms)})" for d, ms in groups.items())
        text = next((by_model[m][key].metadata["help"] for m in have
                     if "help" in by_model[m][key].metadata), "")
        lines.append(f"{key} ({kind}) = {defaults}: {text}")
    return lines


@dataclass(frozen=True)
class InferenceConfig:
    """Post-processing of detect (docs/model_core.md), stored with each checkpoint as defaults.

    Voxel counts are in grid voxels; widths in metres at the training voxel size
    (0.0075 m), i.e. the network's width in units of the 40-voxel grid edge times 0.30.
    """

    tsdf_mask_threshold: float = 0.5  # 'outside' = value > this (VGN/GIGA class default)
    mask_dilation: int = 2  # voxels the outside band grows, never into 'inside'
    smoothing_sigma: float = 1.0  # Gaussian smoothing of the centre quality, voxels
    nms_window: int = 4  # 3D maximum-filter window over centres, voxels
    border_xy_voxels: int = 2  # centres with x or y index < this or >= R - this are dropped
    border_z_voxels: int = 7  # centres with z index < this are dropped (the table)
    width_min_m: float = 0.01  # grasps with a predicted width outside [min, max] are dropped
    width_max_m: float = 0.07
    dedup_angle_deg: float = 10.0  # samples at one centre closer than this are one grasp
    num_threads: int = 0  # torch intra-op threads for detect; 0 = leave torch's setting
    # quality calibration (`vgiga calibrate`, Platt scaling fitted on the run's validation
    # split): every sample's quality q becomes sigmoid(scale * logit(q) + bias) before
    # post-processing, so min_quality means the same for every model; 1, 0 = identity
    quality_logit_scale: float = 1.0
    quality_logit_bias: float = 0.0
    # the occupancy logit `include_mesh` meshes (0 = probability 0.5); `vgiga calibrate
    # --occupancy-dataset` sets the level of the best IoU on fresh validation scenes
    mesh_logit_level: float = 0.0

    def validate(self) -> None:
        check_ranges(self, INFERENCE_RANGES)
        if self.width_min_m > self.width_max_m:
            raise ConfigError(f"InferenceConfig: need width_min_m <= width_max_m, got "
                              f"{self.width_min_m} > {self.width_max_m}")


@dataclass(frozen=True)
class TrainConfig:
    """One training run (`vgiga train`). Defaults: GIGA's (docs/model_core.md, 'Training')."""

    dataset: str = ""
    model: ModelConfig = field(default_factory=VgigaConfig)
    epochs: int = 10
    batch_size: int = 32
    lr: float = 2e-4
    val_fraction: float = 0.1
    seed: int = 0
    augment: bool = False
    occ_points: int = 2048  # occupancy points per item
    # grasp points of one scene per item (1 = GIGA); > 1 shares the encoder pass among
    # them, so a batch holds batch_size * grasps_per_item grasps
    grasps_per_item: int = 1
    num_workers: int = 0
    device: str = "auto"  # "auto" = cuda when available, else cpu
    selection: str | None = None  # None = every grasp; else a splits/<name>.json of the dataset
    max_steps_per_epoch: int | None = None  # cap, for smoke runs
    # start from these weights (a model version directory, e.g. models/vgiga/4) instead
    # of a fresh initialisation: fine-tuning on new data
    init: str | None = None
    # distil the encoder from this model version's (frozen) encoder: teacher_weight *
    # mean squared plane difference, over the teacher planes' mean square, is added to the
    # loss of every training step (a smaller encoder learns the larger one's features)
    teacher: str | None = None
    teacher_weight: float = 1.0
    # start the encoder (only) from this model version's encoder weights (the same encoder
    # shapes: c_dim, unet_depth, unet_start_filters, shared_unet); the decoders start fresh
    # and may have other shapes
    init_encoder: str | None = None
    # keep the encoder's weights fixed (from init or init_encoder): only the decoders train
    freeze_encoder: bool = False

    def validate(self) -> None:
        if self.init and self.init_encoder:
            raise ConfigError("TrainConfig: init (all weights) and init_encoder (the encoder's) "
                              "exclude each other")
        if self.freeze_encoder and not (self.init or self.init_encoder):
            raise ConfigError("TrainConfig.freeze_encoder needs init or init_encoder (a frozen "
                              "encoder would keep its random initialisation)")
        if self.freeze_encoder and self.teacher:
            raise ConfigError("TrainConfig: freeze_encoder and teacher exclude each other (a "
                              "frozen encoder cannot learn the teacher's planes)")
        if self.teacher_weight < 0:
            raise ConfigError(f"TrainConfig.teacher_weight must be >= 0, got "
                              f"{self.teacher_weight}")
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ConfigError("TrainConfig: epochs >= 1, batch_size >= 1, lr > 0")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError("TrainConfig.val_fraction must be in [0, 1)")
        if self.occ_points < 1 or self.grasps_per_item < 1:
            raise ConfigError("TrainConfig: occ_points >= 1 and grasps_per_item >= 1")
