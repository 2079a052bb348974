"""How well a model's occupancy head predicts occupancy: the metrics of
`scripts/occupancy_check.py` and the mesh level `vgiga calibrate --occupancy-dataset` fits.

The labels are a dataset's stored occupancy samples (docs/dataset_format.md): points drawn
uniformly in the objects' bounding box grown by 2 cm, each labelled inside or outside the
objects' meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from vgiga.models import GraspModel
from vgiga_proto import grid


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Probability that a random positive scores above a random negative (ties: half)."""
    pos, neg = int(labels.sum()), int((~labels).sum())
    if pos == 0 or neg == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    s = scores[order]
    # average ranks over ties
    _, first, counts = np.unique(s, return_index=True, return_counts=True)
    avg = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[labels].sum() - pos * (pos + 1) / 2.0) / (pos * neg))


def occupancy_metrics(logits: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Threshold-0.5 metrics and cross-entropies of occupancy `logits` against `labels`."""
    labels = labels.astype(bool)
    pred = logits > 0.0
    tp = int((pred & labels).sum())
    frac = float(labels.mean())
    bce = float(np.mean(np.logaddexp(0.0, logits) - labels * logits))
    const = (-(frac * np.log(frac) + (1 - frac) * np.log(1 - frac))
             if 0.0 < frac < 1.0 else 0.0)
    return {
        "points": int(labels.size), "occupied_fraction": frac,
        "accuracy": float((pred == labels).mean()),
        "precision": tp / int(pred.sum()) if pred.any() else float("nan"),
        "recall": tp / int(labels.sum()) if labels.any() else float("nan"),
        "iou": tp / int((pred | labels).sum()) if (pred | labels).any() else float("nan"),
        "bce": bce, "bce_constant": float(const), "auc": roc_auc(logits, labels),
        **best_iou(logits, labels),
    }


def best_iou(logits: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """The highest IoU of "logit > t" over all thresholds t, and sigmoid(t) there."""
    order = np.argsort(-logits, kind="mergesort")
    s = logits[order]
    hits = np.cumsum(labels[order])  # occupied among the top k + 1
    k = np.arange(1, len(order) + 1)
    iou = hits / (k + labels.sum() - hits)
    ends = np.flatnonzero(np.append(s[1:] != s[:-1], True))  # a threshold keeps whole ties
    i = int(ends[np.argmax(iou[ends])])
    t = float(s[i])
    # the level "logit > level" keeps: halfway to the next lower logit
    level = (t + float(s[i + 1])) / 2 if i + 1 < len(s) else t - 1.0
    return {"best_iou": float(iou[i]), "best_iou_probability": float(1 / (1 + np.exp(-t))),
            "best_iou_level": level}


def model_logits(model: GraspModel, tsdfs: np.ndarray, points: list[np.ndarray]
                 ) -> np.ndarray:
    """Occupancy logits of `model` at each scene's points (metres)."""
    out = []
    with torch.inference_mode():
        for tsdf, pts in zip(tsdfs, points, strict=True):
            planes = model.encode(torch.from_numpy(tsdf.astype(np.float32))[None])
            p = torch.from_numpy(grid.world_to_normalized(pts.astype(np.float64))
                                 .astype(np.float32))[None]
            out.append(model.occupancy_logits(planes, p)[0].numpy())
    return np.concatenate(out)


def fit_mesh_level(model: GraspModel, datasets: list[Path], max_scenes: int = 50
                   ) -> dict[str, object]:
    """The occupancy logit level with the best IoU on the samples of `datasets` (fresh
    scenes: validation objects and seeds), and the metrics at logit 0 and at that level."""
    from vgiga.dataset import read_dataset

    logits, labels, used = [], [], []
    for d in datasets:
        a = read_dataset(Path(d))
        n = min(max_scenes, len(a.scene_ids))
        logits.append(model_logits(model, a.tsdf[:n], a.occ_points[:n]))
        labels.append(np.concatenate(a.occ_labels[:n]))
        used.append({"dataset": Path(d).resolve().name, "scenes": n})
    lg, lb = np.concatenate(logits), np.concatenate(labels).astype(bool)
    at_zero = occupancy_metrics(lg, lb)
    level = at_zero["best_iou_level"]
    at_level = occupancy_metrics(lg - level, lb)
    return {"logit": level, "probability": float(1 / (1 + np.exp(-level))),
            "fit_on": used, "points": int(lb.size),
            "before": {k: at_zero[k] for k in ("precision", "recall", "iou")},
            "after": {k: at_level[k] for k in ("precision", "recall", "iou")}}
