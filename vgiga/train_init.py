"""Where a run's first weights come from: another model version's weights (`--init`),
its encoder (`--init-encoder`), or a frozen teacher encoder to distil (`--teacher`); and
the provenance recorded in every card of the run."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from vgiga.config import ConfigError, ModelConfig
from vgiga.models import GraspModel
from vgiga.train_metrics import atomic_text

INIT = "init.json"
INIT_ENCODER = "init_encoder.json"
ENCODER_SHAPE = ("c_dim", "unet_depth", "unet_start_filters", "shared_unet")


def distill_loss(planes: torch.Tensor | None, teacher: torch.nn.Module,
                 tsdf: torch.Tensor) -> torch.Tensor:
    """Mean squared difference of the student's feature planes from the frozen teacher
    encoder's on the same (augmented) TSDFs, over the teacher planes' mean square (1 for
    planes of zeros, 0 for a perfect copy)."""
    if planes is None:
        raise ValueError("this model's loss does not hand out its feature planes")
    with torch.no_grad():
        target = teacher(tsdf)
    return (planes - target).square().mean() / target.square().mean().clamp(min=1e-8)


def load_teacher(src: Path, student: ModelConfig, device: torch.device):
    """The frozen encoder of model version `src` and its provenance for the cards."""
    from vgiga.checkpoint import CheckpointError, load_model_version

    try:
        version = load_model_version(src)
    except CheckpointError as exc:
        raise ConfigError(f"--teacher: {exc}") from exc
    t_cfg, s_cfg = version.model.cfg, student
    if t_cfg.c_dim != s_cfg.c_dim:
        raise ConfigError(f"--teacher {src}: its planes have {t_cfg.c_dim} channels, this "
                          f"run's model {s_cfg.c_dim} (c_dim must match)")
    encoder = version.model.encoder.to(device).eval()
    for p in encoder.parameters():
        p.requires_grad_(False)
    card = {"model": f"{version.name}/{version.version}", "sha256": version.digest,
            "unet_start_filters": t_cfg.unet_start_filters}
    return encoder, card


def init_provenance(init: str | None, out: Path, resume: bool, record: str,
                     flag: str) -> dict[str, Any] | None:
    """Where initial weights came from (`flag`'s model version, recorded in every card of
    the run): its name/version, digest and training data. Kept in RUN_DIR/`record` so a
    resumed run does not need the init directory any more."""
    if not init:
        return None
    if resume and (out / record).is_file():
        return json.loads((out / record).read_text())
    src = Path(init)
    if not (src / "config.json").is_file():
        raise FileNotFoundError(f"{flag} {src}: not a model version directory (no "
                                f"config.json)")
    from vgiga.checkpoint import CARD_JSON, sha256_file

    card = json.loads((src / CARD_JSON).read_text()) if (src / CARD_JSON).is_file() else {}
    prov = {"model": f"{src.resolve().parent.name}/{src.resolve().name}",
            "sha256": sha256_file(src / "model.safetensors"),
            "training_data": card.get("training_data"),
            "train_config": card.get("train_config"),
            "initialised_from": card.get("initialised_from"),
            "encoder_initialised_from": card.get("encoder_initialised_from")}
    out.mkdir(parents=True, exist_ok=True)
    atomic_text(out / record, json.dumps(prov, indent=2) + "\n")
    return prov


def read_init_encoder(src: Path, student: ModelConfig) -> dict[str, torch.Tensor]:
    """The encoder weights of model version `src` (any registry model whose encoder has
    the run's shapes), for the run's encoder; the run's decoders start fresh."""
    from vgiga.checkpoint import CheckpointError, load_model_version

    try:
        init = load_model_version(src)
    except CheckpointError as exc:
        raise ConfigError(f"--init-encoder: {exc}") from exc
    differ = [f"{k} {getattr(init.model.cfg, k)} (this run: {getattr(student, k)})"
              for k in ENCODER_SHAPE if getattr(init.model.cfg, k) != getattr(student, k)]
    if differ:
        raise ConfigError(f"--init-encoder {src}: its encoder has other shapes: "
                          f"{', '.join(differ)}")
    return init.model.encoder.state_dict()


def load_init_weights(model: GraspModel, src: Path, device: torch.device) -> None:
    from vgiga.checkpoint import load_model_version

    init = load_model_version(src)
    if init.checkpoint_config.model.name != model.cfg.name:
        raise ConfigError(f"--init {src}: holds a {init.checkpoint_config.model.name!r} "
                          f"model, this run trains {model.cfg.name!r}")
    try:
        model.load_state_dict({k: v.to(device) for k, v in init.model.state_dict().items()})
    except RuntimeError as exc:
        raise ConfigError(f"--init {src}: its weights do not fit this run's model config "
                          f"(a --set changed the architecture?): {exc}") from exc
