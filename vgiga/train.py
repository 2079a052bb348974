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

import csv
import dataclasses
import io
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch.utils.data import DataLoader
from tqdm import tqdm

from vgiga.checkpoint import CheckpointConfig, export_model
from vgiga.config import ConfigError, ModelConfig, TrainConfig, from_dict, to_dict
from vgiga.dataset import GraspDataset, SceneGroupDataset, read_dataset, split_rows
from vgiga.models import GraspModel, UnknownModelError, build_model, default_config

STATE = "trainer_state.json"
OPTIM = "optimizer.safetensors"


class Confusion:
    """Running counts for accuracy / precision / recall of round(q) against 0/1 labels."""

    def __init__(self) -> None:
        self.tp = self.fp = self.tn = self.fn = 0

    def add(self, prob: torch.Tensor, target: torch.Tensor) -> None:
        pred = prob.detach().flatten() >= 0.5
        t = target.detach().flatten() >= 0.5
        self.tp += int((pred & t).sum())
        self.fp += int((pred & ~t).sum())
        self.tn += int((~pred & ~t).sum())
        self.fn += int((~pred & t).sum())

    def metrics(self, prefix: str) -> dict[str, float]:
        n = self.tp + self.fp + self.tn + self.fn
        return {
            f"{prefix}acc": (self.tp + self.tn) / n if n else float("nan"),
            f"{prefix}precision": self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0,
            f"{prefix}recall": self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0,
        }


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


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def _generator(device: torch.device, *seeds: int) -> torch.Generator:
    g = torch.Generator(device=device)
    g.manual_seed(int(np.random.SeedSequence(list(seeds)).generate_state(1)[0]))
    return g


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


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


def evaluate(model: GraspModel, loader: DataLoader, device: torch.device, seed: int,
             epoch: int, stream: int = 2) -> dict[str, float]:
    """Validation: mean loss terms (over the loader's items, fillers included) and the
    quality's accuracy / precision / recall over the grasp points, each once."""
    model.eval()
    conf = Confusion()
    sums: dict[str, float] = {}
    n = points = 0
    gen = _generator(device, seed, epoch, stream)
    with torch.no_grad():
        for batch in loader:
            batch = _to(batch, device)
            out = model.loss(batch, gen)
            prob, target = model.eval_quality(batch, gen)
            if "real" in batch:  # a grouped item's fillers: every point is scored once
                real = batch["real"].reshape(-1)
                prob, target = prob[real], target[real]
            conf.add(prob, target)
            points += prob.shape[0]
            b = batch["label"].numel()
            for k, v in out.terms.items():
                sums[k] = sums.get(k, 0.0) + v * b
            n += b
    model.train()
    res = {f"val_{k}": v / max(n, 1) for k, v in sums.items()}
    res.update(conf.metrics("val_"))
    res["val_points"] = points  # grasp points scored (each once)
    return res


def plot_curves(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for key in sorted(rows[-1]):
        if key.startswith(("train_loss", "val_loss")):
            axes[0].plot(epochs, [r.get(key, np.nan) for r in rows], marker="o", label=key)
        elif key.endswith(("acc", "precision", "recall")):
            axes[1].plot(epochs, [r.get(key, np.nan) for r in rows], marker="o", label=key)
    axes[0].set(xlabel="epoch", ylabel="loss", title="losses")
    axes[1].set(xlabel="epoch", ylabel="fraction", title="quality accuracy / precision / recall",
                ylim=(0, 1.02))
    for ax in axes:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


def _write_metrics(rows: list[dict[str, Any]], path: Path) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    _atomic_text(path, buf.getvalue())


def _read_metrics(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{k: (int(v) if k in ("epoch", "steps", "val_points") else float(v))
                 for k, v in r.items()
                 if v != ""} for r in csv.DictReader(f)]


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
    teacher, teacher_card = (_load_teacher(Path(cfg.teacher), cfg.model, device)
                             if cfg.teacher else (None, None))
    enc_weights = (_read_init_encoder(Path(cfg.init_encoder), cfg.model)
                   if cfg.init_encoder and not resume else None)
    if resume:
        _check_same_data(out, arrays.manifest, cfg.dataset)
        if cfg.epochs == done:
            print(f"{out}: already at epoch {done} of {cfg.epochs}; nothing to do (pass a "
                  f"larger --epochs to train on)", flush=True)
            return _read_metrics(out / "metrics.csv")
    out.mkdir(parents=True, exist_ok=True)
    _atomic_text(cfg_path, json.dumps(to_dict(cfg), indent=2) + "\n")

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model).to(device)
    rows: list[dict[str, Any]] = []
    best_acc = -1.0
    init_card = _init_provenance(cfg.init, out, resume, INIT, "--init")
    enc_card = _init_provenance(cfg.init_encoder, out, resume, INIT_ENCODER, "--init-encoder")
    if cfg.init and not resume:
        _load_init_weights(model, Path(cfg.init), device)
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
        rows = [r for r in _read_metrics(out / "metrics.csv") if r["epoch"] <= start_epoch]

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
        _write_metrics(rows, out / "metrics.csv")
        if progress:
            print(f"epoch 0 (initial weights): val_acc {best_acc:.4f}", flush=True)
    model.train()
    for epoch in range(start_epoch, cfg.epochs):
        t0 = time.time()
        train_ds.set_epoch(epoch)
        loader = DataLoader(train_ds, batch_size=cfg.batch_size, shuffle=True,
                            drop_last=drop_last, num_workers=cfg.num_workers, pin_memory=pin,
                            generator=_generator(torch.device("cpu"), cfg.seed, epoch, 0))
        gen = _generator(device, cfg.seed, epoch, 1)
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
            batch = _to(batch, device)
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
        _write_metrics(rows, out / "metrics.csv")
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


def _load_teacher(src: Path, student: ModelConfig, device: torch.device):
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


def resume_config(args: Any, saved: TrainConfig) -> TrainConfig:
    """The run's saved config for `--resume`, with what may change on resume taken from
    the flags (--epochs, --device, --dataset: the same data, perhaps moved). A flag that
    asks for anything else different is refused, naming it, instead of being ignored."""
    given = {"batch_size": args.batch_size, "lr": args.lr, "seed": args.seed,
             "val_fraction": args.val_fraction, "selection": args.selection,
             "max_steps_per_epoch": args.max_steps_per_epoch,
             "grasps_per_item": args.grasps_per_item,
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


def _init_provenance(init: str | None, out: Path, resume: bool, record: str,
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
    _atomic_text(out / record, json.dumps(prov, indent=2) + "\n")
    return prov


def _read_init_encoder(src: Path, student: ModelConfig) -> dict[str, torch.Tensor]:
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


def _load_init_weights(model: GraspModel, src: Path, device: torch.device) -> None:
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
