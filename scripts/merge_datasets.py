#!/usr/bin/env python3
"""Merge several vgiga datasets (docs/dataset_format.md) into one folder for training.

Scene files are hard-linked (copied when linking is impossible) under ids prefixed with
a per-source tag, so that datasets made with the same master seed do not collide; the
manifest sums the counts and keeps every source manifest; selections present in every
source (e.g. `balanced`) are merged with the renamed ids when each covers all of its
source's scenes. The merged folder is built under a temporary name and renamed into
place, so an interrupted merge leaves nothing half-made; `--out` must be new or empty.

    python scripts/merge_datasets.py --out DATA/mixed pile=DATA/pile packed=DATA/packed
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

COUNTS = ("scenes", "grasp_points", "trials", "positives", "negatives", "positive_trials")
SELECTION_COUNTS = ("grasp_points", "positives", "negatives")
# kept in the merged manifest when every source has the same value
SHARED = ("yaws", "grasps_per_scene", "occ_points", "sampling_views", "code_version")
TAG = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


class MergeError(Exception):
    """The merge cannot be done as asked; nothing was written."""


def _link(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _write_json(path: Path, obj: object) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def _read_json(path: Path) -> object:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MergeError(f"{path}: not readable JSON ({exc})") from None


def _scene_files(root: Path) -> list[Path]:
    scenes = root / "scenes"
    if not scenes.is_dir():
        return []
    return sorted(f for f in scenes.iterdir()
                  if not f.name.startswith(".") and f.suffix in (".npz", ".json"))


def _covered(manifest: dict) -> bool:
    """`vgiga balance` recorded selections that cover every scene of this dataset."""
    splits = manifest.get("splits")
    return isinstance(splits, dict) and splits.get("scenes") == manifest.get("scenes")


def check(sources: dict[str, Path], out: Path) -> dict[str, dict]:
    """Every reason not to merge, before anything is written; returns the manifests."""
    for tag in sources:
        if not TAG.fullmatch(tag):
            raise MergeError(f"tag {tag!r}: use 1-64 letters, digits, '.', '_' or '-' (it "
                             "prefixes the scene ids)")
    for p in (out, *out.parents):
        if p.exists() and not p.is_dir():
            raise MergeError(f"--out {out}: {p} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        raise MergeError(f"--out {out} is not empty; merge into a new folder (a merge never "
                         "adds to or replaces a dataset)")
    where = out.resolve()
    seen: dict[Path, str] = {}
    manifests = {}
    for tag, root in sources.items():
        here = root.resolve()
        if here == where or where in here.parents or here in where.parents:
            raise MergeError(f"{tag}={root}: a source may not be --out, inside it or around it")
        if here in seen:
            raise MergeError(f"{tag}={root}: the same dataset as {seen[here]}= (its scenes "
                             "would be merged twice)")
        seen[here] = tag
        m = _read_json(root / "manifest.json")
        if not isinstance(m, dict) or m.get("format") != "vgiga-dataset":
            raise MergeError(f"{root}: not a vgiga dataset (manifest format "
                             f"{m.get('format') if isinstance(m, dict) else None!r})")
        npz = sum(1 for f in _scene_files(root) if f.suffix == ".npz")
        if npz != m.get("scenes"):
            raise MergeError(f"{root}: its manifest counts {m.get('scenes')} scenes but "
                             f"scenes/ holds {npz} (a run still writing, or a damaged "
                             "dataset: `vgiga generate --resume` brings it up to date)")
        manifests[tag] = m
    versions = {m.get("format_version") for m in manifests.values()}
    if len(versions) != 1:
        raise MergeError(f"format versions differ: {sorted(map(str, versions))}")
    return manifests


def merge(sources: dict[str, Path], out: Path) -> dict:
    """Write the merged dataset at `out` (see the module docstring); returns its manifest."""
    manifests = check(sources, out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.merge-", dir=out.parent))
    try:
        manifest = _build(sources, manifests, tmp, out)
        os.chmod(tmp, 0o755)
        if out.is_dir():
            out.rmdir()  # empty (checked): the renamed folder takes its place
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def _build(sources: dict[str, Path], manifests: dict[str, dict], tmp: Path, out: Path) -> dict:
    (tmp / "scenes").mkdir()
    (tmp / "splits").mkdir()
    counted = dict.fromkeys(COUNTS, 0)
    nbytes = 0
    for tag, root in sources.items():
        for f in _scene_files(root):
            _link(f, tmp / "scenes" / f"{tag}-{f.name}")
            nbytes += f.stat().st_size
        for k in COUNTS:
            counted[k] += int(manifests[tag].get(k, 0))
    names = set.intersection(*[
        {p.stem for p in (root / "splits").glob("*.json")} if (root / "splits").is_dir()
        else set() for root in sources.values()])
    uncovered = [tag for tag in sources if not _covered(manifests[tag])]
    splits: dict = {}
    for name in sorted(names):
        if uncovered:
            print(f"merge: selection {name!r} left out: in {', '.join(uncovered)} it does not "
                  "cover every scene (rerun `vgiga balance` there first)", file=sys.stderr)
            continue
        merged: dict = {"format": "vgiga-selection", "selection": name, "grasps": [],
                        **dict.fromkeys(SELECTION_COUNTS, 0)}
        for tag, root in sources.items():
            sel = _read_json(root / "splits" / f"{name}.json")
            if not isinstance(sel, dict) or not isinstance(sel.get("grasps"), list):
                raise MergeError(f"{root}/splits/{name}.json: not a vgiga selection")
            merged["grasps"] += [[f"{tag}-{sid}", gi] for sid, gi in sel["grasps"]]
            for k in SELECTION_COUNTS:
                merged[k] += int(sel.get(k, 0))
            for k in ("lower_m", "upper_m", "seed"):
                if k in sel:
                    merged[k] = sel[k]
        _write_json(tmp / "splits" / f"{name}.json", merged)
        splits[name] = {k: merged[k] for k in SELECTION_COUNTS}
    rel = {tag: os.path.relpath(root.resolve(), out.resolve().parent)
           for tag, root in sources.items()}
    shared = {k: v for k in SHARED
              if len({json.dumps(m.get(k)) for m in manifests.values()}) == 1
              and (v := next(iter(manifests.values())).get(k)) is not None}
    first = next(iter(manifests.values()))
    manifest = {
        "format": "vgiga-dataset", "format_version": first["format_version"],
        "scene_kind": "+".join(sorted({m["scene_kind"] for m in manifests.values()})),
        "object_set": "+".join(m["object_set"] for m in manifests.values()),
        "noise": "+".join(sorted({m["noise"] for m in manifests.values()})),
        **shared, **counted,
        "complete": all(m.get("complete") is True for m in manifests.values()),
        "bytes": nbytes,
        # the marks `vgiga balance` sets, for the selections that were merged
        "cleaned": "clean" in splits, "balanced": "balanced" in splits,
        **({"splits": {**splits, "scenes": counted["scenes"]}} if splits else {}),
        # paths relative to the folder holding the merged dataset, not this machine's
        "merged_from": {tag: {"path": rel[tag], "manifest": manifests[tag]}
                        for tag in sources},
        "command": " ".join(["python", "scripts/merge_datasets.py", "--out", out.resolve().name,
                             *(f"{tag}={rel[tag]}" for tag in sources)]),
    }
    _write_json(tmp / "manifest.json", manifest)
    return manifest


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path, help="merged dataset folder (new or empty)")
    ap.add_argument("sources", nargs="+", metavar="TAG=DIR", help="source datasets")
    args = ap.parse_args()
    sources: dict[str, Path] = {}
    for s in args.sources:
        tag, sep, path = s.partition("=")
        if not sep or not tag or not Path(path, "manifest.json").is_file():
            ap.error(f"{s!r}: expected TAG=DATASET_DIR with a manifest.json")
        if tag in sources:
            ap.error(f"tag {tag!r} is given twice; give each source its own tag")
        sources[tag] = Path(path)
    try:
        m = merge(sources, args.out)
    except MergeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.out}: {m['scenes']} scenes, {m['grasp_points']} grasp points "
          f"({m['positives']} positive) from {', '.join(sources)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
