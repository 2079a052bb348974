"""What `vgiga train` measures and writes per epoch: the quality's confusion counts, the
validation pass, metrics.csv and curves.png; and the seeded generators and atomic text
files its run directory uses."""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from vgiga.models import GraspModel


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


def to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def seeded_generator(device: torch.device, *seeds: int) -> torch.Generator:
    g = torch.Generator(device=device)
    g.manual_seed(int(np.random.SeedSequence(list(seeds)).generate_state(1)[0]))
    return g


def atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def evaluate(model: GraspModel, loader: DataLoader, device: torch.device, seed: int,
             epoch: int, stream: int = 2) -> dict[str, float]:
    """Validation: mean loss terms (over the loader's items, fillers included) and the
    quality's accuracy / precision / recall over the grasp points, each once."""
    model.eval()
    conf = Confusion()
    sums: dict[str, float] = {}
    n = points = 0
    gen = seeded_generator(device, seed, epoch, stream)
    with torch.no_grad():
        for batch in loader:
            batch = to_device(batch, device)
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


def write_metrics(rows: list[dict[str, Any]], path: Path) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    atomic_text(path, buf.getvalue())


def read_metrics(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{k: (int(v) if k in ("epoch", "steps", "val_points") else float(v))
                 for k, v in r.items()
                 if v != ""} for r in csv.DictReader(f)]
