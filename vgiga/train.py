"""`vgiga train`: seeded, resumable training of a registered model on a dataset.

Run directory:

```
RUN_DIR/
  train_config.json     the TrainConfig (rebuilds the run)
  metrics.csv           one row per epoch: train and validation loss terms, accuracy,
                        precision, recall of the quality (threshold 0.5)
  curves.png            the curves of metrics.csv
  last/                 model version directory of the last finished epoch, plus
                        optimizer.safetensors and trainer_state.json (for --resume)
  best/                 model version directory of the best validation accuracy
```

Every file is written to a temporary name and renamed. All randomness is derived from
(seed, epoch): a resumed run continues exactly as an uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch.utils.data import DataLoader
from tqdm import tqdm

from vgiga.checkpoint import CheckpointConfig, export_model
from vgiga.config import ConfigError, TrainConfig, from_dict, to_dict
from vgiga.dataset import GraspDataset, SceneGroupDataset, read_dataset, split_rows
from vgiga.models import build_model
from vgiga.train_init import (
    INIT,
    INIT_ENCODER,
    distill_loss,
    init_provenance,
    load_init_weights,
    load_teacher,
    read_init_encoder,
)
from vgiga.train_metrics import (
    Confusion,
    atomic_text,
    evaluate,
    plot_curves,
    read_metrics,
    seeded_generator,
    to_device,
    write_metrics,
)

STATE = "trainer_state.json"
OPTIM = "optimizer.safetensors"


def pick_device(name: str) -> torch.device:
    """auto (CUDA when this torch sees a GPU), cpu, cuda or cuda:N; ConfigError otherwise."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        device = None
    if device is None or device.type not in ("cpu", "cuda"):
        raise ConfigError(f"--device {name!r}: expected auto, cpu, cuda or cuda:N")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"--device {name}: this torch ({torch.__version__}) sees no CUDA "
                              "GPU; use --device cpu or auto (README: installing the CUDA "
                              "build)")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(f"--device {name}: only {torch.cuda.device_count()} GPU(s)")
    return device


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], list]:
    sd = opt.state_dict()
    tensors = {}
    for idx, state in sd["state"].items():
        for key, val in state.items():
            t = val if torch.is_tensor(val) else torch.tensor(val)
            tensors[f"{idx}.{key}"] = t.detach().cpu().contiguous()
    return tensors, sd["param_groups"]


def _load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor],
                    groups: list) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, t in tensors.items():
        idx, key = name.split(".", 1)
        state.setdefault(int(idx), {})[key] = t
    opt.load_state_dict({"state": state, "param_groups": groups})


def train(cfg: TrainConfig, out: Path, resume: bool = False,
          progress: bool = True) -> list[dict[str, Any]]:
    """Train per `cfg` into run directory `out`; returns the per-epoch metric rows."""
    out = Path(out)
    cfg_path = out / "train_config.json"
    start_epoch = 0
    if resume:
        if not cfg_path.is_file() or not (out / "last" / STATE).is_file():
            raise FileNotFoundError(f"{out}: nothing to resume (no train_config.json or "
                                    f"last/{STATE}); start without --resume")
        saved = from_dict(TrainConfig, json.loads(cfg_path.read_text()))
        # --epochs may grow, --device may change, --dataset may name the same data elsewhere
        if dataclasses.replace(saved, epochs=cfg.epochs, device=cfg.device,
                               dataset=cfg.dataset) != cfg:
            raise ConfigError(f"{out}: --resume with a different config than the run's "
                              f"train_config.json (only --epochs, --device and where "
                              f"--dataset lies may change)")
        done = int(json.loads((out / "last" / STATE).read_text())["epoch"])
        if cfg.epochs < done:
            raise ConfigError(f"{out}: the run is at epoch {done}; --epochs {cfg.epochs} "
                              f"would end before it (pass --epochs {done} or more)")
    elif (out / "last").exists():
        raise FileExistsError(f"{out} already holds a run; pass --resume or a new --out")
    # everything that can refuse the run runs before the run directory is written
    device = pick_device(cfg.device)
    arrays = read_dataset(Path(cfg.dataset), cfg.selection)
    teacher, teacher_card = (load_teacher(Path(cfg.teacher), cfg.model, device)
                             if cfg.teacher else (None, None))
    enc_weights = (read_init_encoder(Path(cfg.init_encoder), cfg.model)
                   if cfg.init_encoder and not resume else None)
    if resume:
        _check_same_data(out, arrays.manifest, cfg.dataset)
        if cfg.epochs == done:
            print(f"{out}: already at epoch {done} of {cfg.epochs}; nothing to do (pass a "
                  f"larger --epochs to train on)", flush=True)
            return read_metrics(out / "metrics.csv")
    out.mkdir(parents=True, exist_ok=True)
    atomic_text(cfg_path, json.dumps(to_dict(cfg), indent=2) + "\n")

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model).to(device)
    rows: list[dict[str, Any]] = []
    best_acc = -1.0
    init_card = init_provenance(cfg.init, out, resume, INIT, "--init")
    enc_card = init_provenance(cfg.init_encoder, out, resume, INIT_ENCODER, "--init-encoder")
    if cfg.init and not resume:
        load_init_weights(model, Path(cfg.init), device)
    if enc_weights is not None:
        model.encoder.load_state_dict({k: v.to(device) for k, v in enc_weights.items()})
    if cfg.freeze_encoder:
        for p in model.encoder.parameters():
            p.requires_grad_(False)
    # a frozen encoder's weights are not the optimiser's (no state, no updates)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    if resume:
        state = json.loads((out / "last" / STATE).read_text())
        weights = load_file(str(out / "last" / "model.safetensors"))
        model.load_state_dict({k: v.to(device) for k, v in weights.items()})
        _load_optimizer(opt, load_file(str(out / "last" / OPTIM), device=str(device)),
                        state["param_groups"])
        start_epoch = int(state["epoch"])
        best_acc = float(state["best_val_acc"])
        rows = [r for r in read_metrics(out / "metrics.csv") if r["epoch"] <= start_epoch]

    train_rows, val_rows = split_rows(arrays, cfg.val_fraction, cfg.seed)
    if cfg.grasps_per_item > 1:
        train_ds = SceneGroupDataset(arrays, train_rows, cfg.grasps_per_item, cfg.occ_points,
                                     cfg.seed, cfg.augment)
        val_ds = SceneGroupDataset(arrays, val_rows, cfg.grasps_per_item, cfg.occ_points,
                                   cfg.seed + 1) if val_rows.size else GraspDataset(
                                       arrays, val_rows, cfg.occ_points, cfg.seed + 1)
    else:
        train_ds = GraspDataset(arrays, train_rows, cfg.occ_points, cfg.seed, cfg.augment)
        val_ds = GraspDataset(arrays, val_rows, cfg.occ_points, cfg.seed + 1)
    data_card = {
        # the folder's name, not this machine's path (the card ships; the manifest
        # below identifies the data)
        "dataset": Path(cfg.dataset).resolve().name, "selection": cfg.selection,
        "manifest": arrays.manifest, "scenes": len(arrays.scene_ids),
        "train_grasp_points": int(train_rows.size), "val_grasp_points": int(val_rows.size),
        "train_positives": int(arrays.label[train_rows].sum()),
    }

    def card_for(row: dict[str, Any]) -> dict[str, Any]:
        # the card ships: the dataset by its folder name, as in data_card
        c: dict[str, Any] = {
            "training_data": data_card,
            "train_config": dict(to_dict(cfg), dataset=data_card["dataset"],
                                 init=init_card["model"] if init_card else None,
                                 init_encoder=enc_card["model"] if enc_card else None,
                                 teacher=teacher_card["model"] if teacher_card else None),
            "metrics": {"epoch": row["epoch"], **{k: v for k, v in row.items()
                                                 if k != "epoch"}, "best_val_acc": best_acc}}
        if init_card:
            c["initialised_from"] = init_card
        if enc_card:
            c["encoder_initialised_from"] = enc_card
        if teacher_card:
            c["encoder_distilled_from"] = teacher_card
        return c

    pin = device.type == "cuda"
    val_loader = DataLoader(val_ds, batch_size=cfg.batch_size, shuffle=False,
                            num_workers=cfg.num_workers, pin_memory=pin)
    drop_last = len(train_ds) >= cfg.batch_size
    if cfg.init and not resume and len(val_ds):
        # epoch 0: the initial weights on this run's validation split; they stay `best`
        # unless an epoch beats them
        row0: dict[str, Any] = {"epoch": 0, "steps": 0}
        row0.update(evaluate(model, val_loader, device, cfg.seed, 0, stream=3))
        rows.append(row0)
        best_acc = float(row0["val_acc"])
        export_model(model, CheckpointConfig(cfg.model), out / "best",
                     {**card_for(row0), "name": out.name, "version": "epoch-0"})
        write_metrics(rows, out / "metrics.csv")
        if progress:
            print(f"epoch 0 (initial weights): val_acc {best_acc:.4f}", flush=True)
    model.train()
    for epoch in range(start_epoch, cfg.epochs):
        t0 = time.time()
        train_ds.set_epoch(epoch)
        loader = DataLoader(train_ds, batch_size=cfg.batch_size, shuffle=True,
                            drop_last=drop_last, num_workers=cfg.num_workers, pin_memory=pin,
                            generator=seeded_generator(torch.device("cpu"), cfg.seed, epoch, 0))
        gen = seeded_generator(device, cfg.seed, epoch, 1)
        conf = Confusion()
        sums: dict[str, float] = {}
        steps = 0
        total = len(loader) if cfg.max_steps_per_epoch is None else min(
            len(loader), cfg.max_steps_per_epoch)
        bar = tqdm(total=total, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress,
                   leave=False)
        for batch in loader:
            if steps >= total:
                break
            batch = to_device(batch, device)
            res = model.loss(batch, gen)
            loss = res.loss
            if teacher is not None:
                d = distill_loss(res.planes, teacher, batch["tsdf"])
                loss = loss + cfg.teacher_weight * d
                res.terms["loss_distill"] = float(d.detach())
                res.terms["loss_all"] = float(loss.detach())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            conf.add(res.quality, res.target)
            for k, v in res.terms.items():
                sums[k] = sums.get(k, 0.0) + v
            steps += 1
            bar.update(1)
            bar.set_postfix(loss=f"{res.terms['loss_all']:.3f}")
        bar.close()
        row: dict[str, Any] = {"epoch": epoch + 1, "steps": steps}
        row.update({f"train_{k}": v / max(steps, 1) for k, v in sums.items()})
        row.update(conf.metrics("train_"))
        if len(val_ds):
            row.update(evaluate(model, val_loader, device, cfg.seed, epoch))
        row["seconds"] = round(time.time() - t0, 2)
        rows.append(row)
        score = row.get("val_acc", row["train_acc"])
        improved = bool(np.isfinite(score) and score > best_acc)
        if improved:
            best_acc = float(score)
        card = card_for(row)
        ckpt = CheckpointConfig(cfg.model)
        tensors, groups = _optimizer_tensors(opt)
        state = {"epoch": epoch + 1, "best_val_acc": best_acc, "param_groups": groups}

        def extra(d: Path, tensors=tensors, state=state) -> None:
            save_file(tensors, str(d / OPTIM))
            (d / STATE).write_text(json.dumps(state, indent=1))

        # last/ is the commit point (resume starts from it), so it is written last: an
        # interrupt before it leaves the epoch to be rerun, which rewrites the same
        # metrics row and best/ (the run is deterministic); rows past last/ are dropped
        # on resume.
        write_metrics(rows, out / "metrics.csv")
        plot_curves(rows, out / "curves.png")
        if improved:
            export_model(model, ckpt, out / "best", {**card, "name": out.name,
                                                       "version": f"epoch-{epoch + 1}"})
        export_model(model, ckpt, out / "last", {**card, "name": out.name,
                                                   "version": f"epoch-{epoch + 1}"},
                     extra_writer=extra)
        if progress:
            shown = {k: round(v, 4) for k, v in row.items() if isinstance(v, float)}
            print(f"epoch {epoch + 1}: {shown}", flush=True)
    return rows


def _check_same_data(out: Path, manifest: dict, dataset: str) -> None:
    """On resume: the dataset (wherever it lies now) is the one the run trained on, by
    the manifest recorded in its last checkpoint's card."""
    from vgiga.checkpoint import CARD_JSON

    card_path = out / "last" / CARD_JSON
    try:
        recorded = json.loads(card_path.read_text())["training_data"]["manifest"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # an older run without the record: the config check above stands
    from vgiga.dataset import same_data

    if not same_data(recorded, manifest):
        raise ConfigError(f"--dataset {dataset}: not the data this run trained on (its "
                          f"manifest.json differs from the one recorded in {card_path}); "
                          "resume with that dataset, or start a new run")
