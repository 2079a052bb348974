"""`vgiga train`'s flags turned into a TrainConfig (a new run or `--resume`), and the
command's handler."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from vgiga.checkpoint import CheckpointConfig
from vgiga.config import ConfigError, ModelConfig, TrainConfig, from_dict, to_dict
from vgiga.models import UnknownModelError, default_config
from vgiga.train import train


def resume_config(args: Any, saved: TrainConfig) -> TrainConfig:
    """The run's saved config for `--resume`, with what may change on resume taken from
    the flags (--epochs, --device, --dataset: the same data, perhaps moved). A flag that
    asks for anything else different is refused, naming it, instead of being ignored."""
    given = {"batch_size": args.batch_size, "lr": args.lr, "seed": args.seed,
             "val_fraction": args.val_fraction, "selection": args.selection,
             "max_steps_per_epoch": args.max_steps_per_epoch,
             "grasps_per_item": args.grasps_per_item,
             "occ_points": getattr(args, "occ_points", None),
             "teacher": getattr(args, "teacher", None),
             "teacher_weight": getattr(args, "teacher_weight", None),
             "init_encoder": getattr(args, "init_encoder", None)}
    differ = [f"--{k.replace('_', '-')} {v!r} (the run has {getattr(saved, k)!r})"
              for k, v in given.items() if v is not None and v != getattr(saved, k)]
    if args.model != saved.model.name:
        differ.append(f"--model {args.model!r} (the run trains {saved.model.name!r})")
    if args.augment and not saved.augment:
        differ.append("--augment (the run trains without)")
    if getattr(args, "freeze_encoder", False) and not saved.freeze_encoder:
        differ.append("--freeze-encoder (the run trains its encoder)")
    if args.set:
        changed = from_dict(ModelConfig, {**to_dict(saved.model), **parse_overrides(args.set)})
        if changed != saved.model:
            differ.append(f"--set {' '.join(args.set)} (not the run's model config)")
    init = getattr(args, "init", None)
    if init is not None and init != saved.init:
        differ.append(f"--init {init!r} (the run has {saved.init!r})")
    if differ:
        raise ConfigError(f"{args.out}: --resume continues the run as configured in its "
                          f"train_config.json; these flags differ from it: "
                          f"{'; '.join(differ)}. Only --epochs, --device and --dataset (the "
                          f"same data in another place) may change")
    cfg = dataclasses.replace(saved, epochs=args.epochs or saved.epochs,
                              device=args.device or saved.device, dataset=str(args.dataset))
    cfg.validate()
    return cfg


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """`--set KEY=VALUE` items as a dict (values parsed as JSON, else kept as strings;
    `from_dict(ModelConfig, ...)` checks keys and types)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        key, val = item.split("=", 1)
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


def build_train_config(args: Any) -> TrainConfig:
    """TrainConfig from the CLI arguments (unset flags keep the defaults)."""
    mcfg = default_config(args.model)
    init = getattr(args, "init", None)
    if init:
        # the init's own model config (its architecture), unless --set changes it
        cfg_file = Path(init) / "config.json"
        if not cfg_file.is_file():
            raise FileNotFoundError(f"--init {init}: not a model version directory (no "
                                    f"config.json)")
        try:
            mcfg = CheckpointConfig.from_json(json.loads(cfg_file.read_text())).model
        except (json.JSONDecodeError, UnknownModelError) as exc:
            raise ConfigError(f"--init {cfg_file}: {exc}") from exc
        if mcfg.name != args.model:
            raise ConfigError(f"--init {init}: holds a {mcfg.name!r} model, --model is "
                              f"{args.model!r}")
    overrides = parse_overrides(args.set)
    if overrides:
        mcfg = from_dict(ModelConfig, {**to_dict(mcfg), **overrides})
    base = TrainConfig(dataset=str(args.dataset), model=mcfg)
    fields = {"epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr,
              "seed": args.seed, "val_fraction": args.val_fraction,
              "selection": args.selection, "device": args.device,
              "max_steps_per_epoch": args.max_steps_per_epoch,
              "grasps_per_item": args.grasps_per_item, "init": init,
              "occ_points": getattr(args, "occ_points", None),
              "teacher": getattr(args, "teacher", None),
              "teacher_weight": getattr(args, "teacher_weight", None),
              "init_encoder": getattr(args, "init_encoder", None)}
    cfg = dataclasses.replace(base, **{k: v for k, v in fields.items() if v is not None},
                              augment=bool(args.augment),
                              freeze_encoder=bool(getattr(args, "freeze_encoder", False)))
    cfg.validate()
    return cfg


def train_command(args: Any) -> int:
    import sys

    from vgiga.dataset import DatasetError
    from vgiga.models import UnknownModelError

    try:
        if args.resume:
            # the run's own config (only --epochs may change); the --init directory is
            # not needed any more (its provenance is in RUN_DIR/init.json)
            saved_path = Path(args.out) / "train_config.json"
            if not saved_path.is_file():
                raise FileNotFoundError(f"{args.out}: nothing to resume (no "
                                        f"train_config.json); start without --resume")
            saved = from_dict(TrainConfig, json.loads(saved_path.read_text()))
            cfg = resume_config(args, saved)
        else:
            cfg = build_train_config(args)
        train(cfg, Path(args.out), resume=args.resume)
    except (ConfigError, UnknownModelError, DatasetError, FileExistsError,
            FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
