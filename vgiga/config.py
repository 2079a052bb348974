"""Typed configs of the model core: one dataclass per component, strict (de)serialisation.

Every checkpoint stores the model config and the inference defaults (`config.json`) and
every run directory stores the training config, so that each can be rebuilt exactly.
Unknown keys fail loudly, and so does a value of the wrong type.
"""

from __future__ import annotations

import dataclasses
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


@dataclass(frozen=True)
class ModelConfig:
    """Shapes and loss weights of one registered model (see `vgiga.models`).

    The encoder is GIGA's tri-plane ConvONet (docs/model_core.md, 'Networks'); decoders are ConvONet
    local decoders (the same section). Fields a model does not use keep their defaults and are
    ignored by it (e.g. `latent_dim` for `giga`).
    """

    name: str = "vgiga"
    c_dim: int = 32  # feature channels per plane
    unet_depth: int = 3
    unet_start_filters: int = 32
    shared_unet: bool = True  # one 2D U-Net for all three planes (GIGA's code) or three
    hidden: int = 32  # decoder width
    n_blocks: int = 5  # decoder residual blocks
    latent_dim: int = 64  # VAE latent size (paper default 64)
    # the grasp decoder's block before which z enters (0: at its input); the blocks before
    # it see the centre only and run once per centre at inference, not once per sample
    latent_block: int = 0
    kl_weight: float = 0.1  # w in the paper's loss
    train_samples: int = 10  # n latent samples per centre during training (paper: 10)
    width_weight: float = 0.01  # weight of the squared width error in voxel units (GIGA's loss)
    occ_weight: float = 1.0
    predict_width: bool = True
    prior: typing.Literal["standard", "learned"] = "learned"  # vgiga-cvae only
    # vgiga-cvae only: prior samples per grasp point trained as inference uses them (rotation
    # pulled to the nearest successful yaw, quality against the yaw they land on; 0 = off)
    prior_quality_samples: int = 4

    def validate(self) -> None:
        for key in ("c_dim", "unet_depth", "unet_start_filters", "hidden", "n_blocks",
                    "latent_dim", "train_samples"):
            if getattr(self, key) < 1:
                raise ConfigError(f"ModelConfig.{key} must be >= 1, got {getattr(self, key)}")
        if not 0 <= self.latent_block < self.n_blocks:
            raise ConfigError(f"ModelConfig.latent_block must be in [0, n_blocks - 1 = "
                              f"{self.n_blocks - 1}], got {self.latent_block}")
        if self.prior_quality_samples < 0:
            raise ConfigError("ModelConfig.prior_quality_samples must be >= 0, got "
                              f"{self.prior_quality_samples}")
        for key in ("kl_weight", "width_weight", "occ_weight"):
            if getattr(self, key) < 0:
                raise ConfigError(f"ModelConfig.{key} must be >= 0, got {getattr(self, key)}")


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

    def validate(self) -> None:
        if not 0.0 <= self.tsdf_mask_threshold <= 1.0:
            raise ConfigError("InferenceConfig.tsdf_mask_threshold must be in [0, 1]")
        if self.mask_dilation < 0 or self.nms_window < 1 or self.smoothing_sigma < 0:
            raise ConfigError("InferenceConfig: mask_dilation >= 0, nms_window >= 1, "
                              "smoothing_sigma >= 0")
        if not 0 <= self.width_min_m <= self.width_max_m:
            raise ConfigError("InferenceConfig: need 0 <= width_min_m <= width_max_m")
        if self.dedup_angle_deg < 0:
            raise ConfigError("InferenceConfig.dedup_angle_deg must be >= 0")
        if not (math.isfinite(self.quality_logit_scale) and self.quality_logit_scale > 0
                and math.isfinite(self.quality_logit_bias)):
            raise ConfigError("InferenceConfig: quality_logit_scale must be finite and > 0 "
                              "(a calibration keeps the ranking), quality_logit_bias finite")


@dataclass(frozen=True)
class TrainConfig:
    """One training run (`vgiga train`). Defaults: GIGA's (docs/model_core.md, 'Training')."""

    dataset: str = ""
    model: ModelConfig = field(default_factory=ModelConfig)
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
