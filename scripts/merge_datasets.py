#!/usr/bin/env python3
"""Merge several vgiga datasets (docs/dataset_format.md) into one folder for training.

Scene files are hard-linked (copied when linking is impossible) under ids prefixed with
a per-source tag, so that datasets made with the same master seed do not collide; the
manifest sums the counts and keeps every source manifest; selections present in every
source (e.g. `balanced`) are merged with the renamed ids.

    python scripts/merge_datasets.py --out DATA/mixed pile=DATA/pile packed=DATA/packed
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

COUNTS = ("scenes", "grasp_points", "trials", "positives", "negatives", "positive_trials")


def _link(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _atomic_json(path: Path, obj: object) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(tmp, path)


def merge(sources: dict[str, Path], out: Path) -> dict:
    manifests = {}
    for tag, root in sources.items():
        m = json.loads((root / "manifest.json").read_text())
        if m.get("format") != "vgiga-dataset":
            raise SystemExit(f"{root}: not a vgiga dataset (manifest format {m.get('format')!r})")
        manifests[tag] = m
    versions = {m["format_version"] for m in manifests.values()}
    if len(versions) != 1:
        raise SystemExit(f"format versions differ: {sorted(versions)}")
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    (out / "splits").mkdir(exist_ok=True)
    counted = dict.fromkeys(COUNTS, 0)
    for tag, root in sources.items():
        for f in sorted((root / "scenes").iterdir()):
            if f.name.startswith(".") or f.suffix not in (".npz", ".json"):
                continue
            dst = out / "scenes" / f"{tag}-{f.name}"
            if not dst.exists():
                _link(f, dst)
        for k in COUNTS:
            counted[k] += int(manifests[tag].get(k, 0))
    selections = set.intersection(*[
        {p.stem for p in (root / "splits").glob("*.json")} if (root / "splits").is_dir()
        else set() for root in sources.values()])
    for name in sorted(selections):
        merged: dict = {"format": "vgiga-selection", "selection": name, "grasps": [],
                        "grasp_points": 0, "positives": 0, "negatives": 0}
        for tag, root in sources.items():
            sel = json.loads((root / "splits" / f"{name}.json").read_text())
            merged["grasps"] += [[f"{tag}-{sid}", gi] for sid, gi in sel["grasps"]]
            for k in ("grasp_points", "positives", "negatives"):
                merged[k] += int(sel.get(k, 0))
            for k in ("lower_m", "upper_m", "seed"):
                if k in sel:
                    merged[k] = sel[k]
        _atomic_json(out / "splits" / f"{name}.json", merged)
    first = next(iter(manifests.values()))
    rel = {tag: os.path.relpath(root.resolve(), out.resolve().parent)
           for tag, root in sources.items()}
    manifest = {
        "format": "vgiga-dataset", "format_version": first["format_version"],
        "scene_kind": "+".join(sorted({m["scene_kind"] for m in manifests.values()})),
        "object_set": "+".join(m["object_set"] for m in manifests.values()),
        "noise": "+".join(sorted({m["noise"] for m in manifests.values()})),
        **counted,
        # paths relative to the folder holding the merged dataset, not this machine's
        "merged_from": {tag: {"path": rel[tag], "manifest": manifests[tag]}
                        for tag in sources},
        "command": " ".join(["python", "scripts/merge_datasets.py", "--out", out.resolve().name,
                             *(f"{tag}={rel[tag]}" for tag in sources)]),
    }
    _atomic_json(out / "manifest.json", manifest)
    return manifest


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path, help="merged dataset folder")
    ap.add_argument("sources", nargs="+", metavar="TAG=DIR", help="source datasets")
    args = ap.parse_args()
    sources = {}
    for s in args.sources:
        tag, sep, path = s.partition("=")
        if not sep or not tag or not Path(path, "manifest.json").is_file():
            ap.error(f"{s!r}: expected TAG=DATASET_DIR with a manifest.json")
        sources[tag] = Path(path)
    m = merge(sources, args.out)
    print(f"{args.out}: {m['scenes']} scenes, {m['grasp_points']} grasp points "
          f"({m['positives']} positive) from {', '.join(sources)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
