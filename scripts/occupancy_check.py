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
Last, "at level": precision, recall and IoU of "logit > the version's mesh level"
(`inference.mesh_logit_level` in its config.json, 0 unless `vgiga calibrate
--occupancy-dataset` fitted one): the shipped level, what `include_mesh` meshes.
Use a dataset the models were not trained on (e.g. a fresh `vgiga generate --seed N`), and
for a fitted level not the one it was fitted on.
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
from vgiga.occupancy import best_iou, model_logits, occupancy_metrics, roc_auc

__all__ = ["best_iou", "main", "model_logits", "occupancy_metrics", "roc_auc"]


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
          f"{'const':>6} {'AUC':>6}  best IoU (at p)  at level: p, prec, recall, IoU")
    for model_dir in args.model:
        version = load_model_version(model_dir)
        logits = model_logits(version.model, a.tsdf[:n], a.occ_points[:n])
        r = occupancy_metrics(logits, labels)
        level = version.checkpoint_config.inference.mesh_logit_level
        at = occupancy_metrics(logits - level, labels)
        r["at_level"] = {"logit": level, **{k: at[k] for k in ("precision", "recall", "iou")}}
        name = f"{model_dir.parent.name}/{model_dir.name}"
        report["models"][name] = r
        print(f"{name:<28} {r['accuracy']:6.3f} {r['precision']:6.3f} {r['recall']:6.3f} "
              f"{r['iou']:6.3f} {r['bce']:6.3f} {r['bce_constant']:6.3f} {r['auc']:6.3f}  "
              f"{r['best_iou']:.3f} ({r['best_iou_probability']:.3f})  "
              f"{1 / (1 + np.exp(-level)):.3f}, {at['precision']:.3f}, {at['recall']:.3f}, "
              f"{at['iou']:.3f}")
    if args.json is not None:
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(report, indent=1))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
