"""`vgiga balance`: GIGA's cleaning and balancing (docs/simulation.md) as selections, never as
deletions: the scene files stay whole, and `DATASET/splits/clean.json` and
`DATASET/splits/balanced.json` list the (scene_id, grasp index) pairs that training may
select (`docs/dataset_format.md`).

- clean: grasp points whose centre has x, y and z in [0.02, 0.28] m (world frame);
- balanced: every clean point of the rarer single label and an equal number of the
  other, drawn without replacement by a seeded RNG (GIGA's is unseeded, simulation.md;
  GIGA assumes negatives outnumber positives, here whichever label is rarer is kept).
"""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from vgiga_sim.datagen_runner import MANIFEST, SCENES, DatasetError, dataset_lock
from vgiga_sim.files import atomic_write

CLEAN_LOWER = 0.02  # m
CLEAN_UPPER = 0.28  # m
SPLITS = "splits"


def _write_json(path: Path, obj: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, (json.dumps(obj, separators=(",", ":")) + "\n").encode())


def select(root: Path, seed: int = 0) -> dict[str, dict[str, int]]:
    """Write the clean and balanced selections of the dataset in `root`, mark the
    manifest, and return their counts {"clean": {...}, "balanced": {...}}."""
    manifest_path = root / MANIFEST
    if not manifest_path.is_file():
        raise DatasetError(f"{root} has no {MANIFEST}: not a vgiga dataset")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{manifest_path}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise DatasetError(f"{manifest_path}: not a vgiga dataset manifest")
    ids: list[str] = []
    grasp: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    keep: list[np.ndarray] = []
    for path in sorted(p for p in (root / SCENES).glob("*.npz") if not p.name.startswith(".")):
        try:
            with np.load(path, allow_pickle=False) as d:
                pos = d["grasp_pos"].astype(np.float64)
                scene_labels = d["label"].astype(bool)
        except (zipfile.BadZipFile, EOFError, ValueError, OSError, KeyError) as exc:
            raise DatasetError(f"{path}: not a readable scene file ({type(exc).__name__}: "
                               f"{exc})") from None
        inside = np.all((pos >= CLEAN_LOWER) & (pos <= CLEAN_UPPER), axis=1)
        ids.append(path.stem)
        grasp.append(np.flatnonzero(inside))
        labels.append(scene_labels[inside])
        keep.append(inside)
    scene_of = np.concatenate([np.full(len(g), i) for i, g in enumerate(grasp)]) \
        if grasp else np.zeros(0, dtype=int)
    index = np.concatenate(grasp) if grasp else np.zeros(0, dtype=int)
    label = np.concatenate(labels) if labels else np.zeros(0, dtype=bool)

    def pairs(mask: np.ndarray) -> list[list[Any]]:
        return [[ids[s], int(g)] for s, g in zip(scene_of[mask], index[mask], strict=True)]

    pos, neg = np.flatnonzero(label), np.flatnonzero(~label)
    rare, common = (pos, neg) if len(pos) <= len(neg) else (neg, pos)
    rng = np.random.default_rng(seed)
    chosen = np.zeros(len(label), dtype=bool)
    chosen[rare] = True
    chosen[rng.choice(common, size=len(rare), replace=False)] = True
    total = sum(len(k) for k in keep)
    counts = {
        "clean": {"grasp_points": len(label), "positives": int(label.sum()),
                  "negatives": int((~label).sum()), "dropped": int(total - len(label))},
        "balanced": {"grasp_points": int(chosen.sum()), "positives": int(label[chosen].sum()),
                     "negatives": int((~label[chosen]).sum()), "seed": seed},
    }
    bounds = {"lower_m": CLEAN_LOWER, "upper_m": CLEAN_UPPER}
    _write_json(root / SPLITS / "clean.json", {
        "format": "vgiga-selection", "selection": "clean", **bounds, **counts["clean"],
        "grasps": pairs(np.ones(len(label), dtype=bool))})
    _write_json(root / SPLITS / "balanced.json", {
        "format": "vgiga-selection", "selection": "balanced", **bounds,
        **counts["balanced"], "grasps": pairs(chosen)})
    manifest.update(cleaned=True, balanced=True, splits={**counts, "scenes": len(ids)})
    atomic_write(manifest_path, (json.dumps(manifest, indent=2) + "\n").encode())
    return counts


def balance_command(args: argparse.Namespace) -> int:
    """Handler of `vgiga balance`."""
    root = Path(args.dataset)
    if not (root / MANIFEST).is_file():
        print(f"error: {root} has no {MANIFEST}: not a vgiga dataset", file=sys.stderr)
        return 2
    try:
        with dataset_lock(root):
            counts = select(root, args.seed)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    c, b = counts["clean"], counts["balanced"]
    print(f"{root}/{SPLITS}/clean.json: {c['grasp_points']} grasp points ({c['positives']} "
          f"positive, {c['dropped']} dropped outside [{CLEAN_LOWER}, {CLEAN_UPPER}] m); "
          f"balanced.json: {b['grasp_points']} ({b['positives']} positive, "
          f"{b['negatives']} negative)")
    return 0
