#!/usr/bin/env python3
"""How well a model's occupancy head (the field `include_mesh` meshes) predicts occupancy.

    python scripts/occupancy_check.py DATASET --model models/vgiga-cvae/4 [--model ...]
                                      [--max-scenes 50] [--json OUT]

For each model, over every scene of DATASET (the format of docs/dataset_format.md) and all
of its stored occupancy points: the fraction of occupied points, accuracy, precision,
recall and IoU of "occupancy probability > 0.5", the mean binary cross-entropy and, for
scale, the cross-entropy of the best constant predictor (the occupied fraction) and the
ROC AUC of the logit, and the best IoU over all thresholds with the probability that
gives it. A head that ranks well but is biased towards "free" has a high AUC and a good
best IoU at a low probability, yet recall near 0 at 0.5 (the level `include_mesh` uses).
Use a dataset the models were not trained on (e.g. a fresh `vgiga generate --seed N`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from vgiga.checkpoint import load_model_version
from vgiga.dataset import read_dataset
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
    return {"best_iou": float(iou[i]), "best_iou_probability": float(1 / (1 + np.exp(-t)))}


def model_logits(model_dir: Path, tsdfs: np.ndarray, points: list[np.ndarray]) -> np.ndarray:
    m = load_model_version(model_dir)
    out = []
    with torch.inference_mode():
        for tsdf, pts in zip(tsdfs, points, strict=True):
            planes = m.model.encode(torch.from_numpy(tsdf.astype(np.float32))[None])
            p = torch.from_numpy(grid.world_to_normalized(pts.astype(np.float64))
                                 .astype(np.float32))[None]
            out.append(m.model.occupancy_logits(planes, p)[0].numpy())
    return np.concatenate(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--model", type=Path, action="append", required=True,
                    help="model version directory (repeatable)")
    ap.add_argument("--max-scenes", type=int, default=50)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    a = read_dataset(args.dataset)
    n = min(args.max_scenes, len(a.scene_ids))
    labels = np.concatenate(a.occ_labels[:n])
    report = {"dataset": args.dataset.name, "scenes": n, "models": {}}
    print(f"{args.dataset.name}: {n} scenes, {labels.size} occupancy points, "
          f"{labels.mean():.3f} occupied")
    print(f"{'model':<28} {'acc':>6} {'prec':>6} {'recall':>6} {'IoU':>6} {'BCE':>6} "
          f"{'const':>6} {'AUC':>6}  best IoU (at p)")
    for model_dir in args.model:
        r = occupancy_metrics(model_logits(model_dir, a.tsdf[:n], a.occ_points[:n]), labels)
        name = f"{model_dir.parent.name}/{model_dir.name}"
        report["models"][name] = r
        print(f"{name:<28} {r['accuracy']:6.3f} {r['precision']:6.3f} {r['recall']:6.3f} "
              f"{r['iou']:6.3f} {r['bce']:6.3f} {r['bce_constant']:6.3f} {r['auc']:6.3f}  "
              f"{r['best_iou']:.3f} ({r['best_iou_probability']:.3f})")
    if args.json is not None:
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(report, indent=1))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
