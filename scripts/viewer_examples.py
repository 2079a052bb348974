"""Rebuild the example scenes the browser viewer ships (service/vgiga_service/viewer_assets/
examples/): each is the `tsdf.npy` that `vgiga scene` writes, stored gzipped (lossless: the
exact grid the command made), plus index.json with the command, the scene's facts and its
cameras, so /viewer?example=NAME opens it.

    .venv/bin/python scripts/viewer_examples.py          # all of EXAMPLES below
"""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from vgiga_sim.camera import CameraIntrinsic
from vgiga_sim.scene_cmd import parse_views
from vgiga_sim.viewer_rounds import camera_entry

DEST = Path(__file__).resolve().parent.parent / "service/vgiga_service/viewer_assets/examples"

# name: (kind, seed, views, what it shows)
EXAMPLES = {
    "pile": ("pile", 3, "side", "a pile of objects seen by the benchmark's one side camera"),
    "packed": ("packed", 3, "side", "upright objects packed on the table, one side camera"),
    "packed-6views": ("packed", 1, "circle:6",
                      "a packed table fused from the six cameras of VGN's evaluation circle"),
}


def build(name: str, kind: str, seed: int, views: str, about: str, work: Path) -> dict:
    out = work / name
    command = ["vgiga", "scene", "--kind", kind, "--seed", str(seed), "--views", views]
    subprocess.run([sys.executable, "-m", "vgiga_cli", *command[1:], "--out", str(out)],
                   check=True, stdout=subprocess.DEVNULL)
    spec = json.loads((out / "scene.json").read_text())
    raw = (out / "tsdf.npy").read_bytes()
    grid = np.load(out / "tsdf.npy", allow_pickle=False)
    # mtime=0: the same grid gives the same bytes, so a rebuild changes no committed file
    # unless the scene changed.
    packed = gzip.compress(raw, compresslevel=9, mtime=0)
    tmp = DEST / f".{name}.npy.gz.tmp"
    tmp.write_bytes(packed)
    tmp.rename(DEST / f"{name}.npy.gz")
    cameras = [camera_entry(v, CameraIntrinsic()) for v in parse_views(views)]
    return {"name": name, "about": about, "kind": kind, "seed": seed,
            "object_set": spec.get("object_set"), "objects": len(spec.get("objects", [])),
            "command": " ".join([*command, "--out", "DIR"]) + "  # DIR/tsdf.npy",
            "file": f"{name}.npy.gz", "observed_voxels": int((grid > 0).sum()),
            "cameras": cameras}


def main() -> int:
    DEST.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as work:
        entries = [build(name, *spec, Path(work)) for name, spec in EXAMPLES.items()]
    tmp = DEST / ".index.json.tmp"
    tmp.write_text(json.dumps({"examples": entries}, indent=1) + "\n")
    tmp.rename(DEST / "index.json")
    for e in entries:
        size = (DEST / e["file"]).stat().st_size
        print(f"{e['name']}: {e['command']}: {e['objects']} objects, "
              f"{e['observed_voxels']} observed voxels, {size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
