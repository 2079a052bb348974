"""What the browser viewer (`/viewer`, docs/viewer.md) needs to step through one
benchmark round: per detect step the volume the server saw, every grasp it returned, the
one executed and its outcome. `vgiga evaluate` writes one such file per round,
`viewer/<model>/<seed>-<round>.json` beside report.md.

Format "vgiga-viewer-rounds/1" (JSON):
  {"format", "scene", "cameras": [{"T_world_cam": 4x4 row-major, "intrinsic": {...}}],
   "request": the detect options every step used,
   "rounds": [{"model": {"name", "version"}, "seed", "round", "objects", "end",
               "steps": [{"step", "tsdf": {"shape", "dtype", "encoding": "gzip+base64",
                                           "data"},
                          "grasps": [as in the /detect response], "executed": index or
                          null, "outcome": "success" | a failure reason | "no grasp
                          returned", "timing_ms"}]}]}
The grid is the 40^3 float32 wire encoding, little-endian, C order, gzipped.
"""

from __future__ import annotations

import base64
import gzip
import json
from typing import Any

import numpy as np

FORMAT = "vgiga-viewer-rounds/1"
SUFFIX = ".json"


def round_file_name(seed: int, round_id: int) -> str:
    """The round's viewer file name, as it travels with the round's figure snapshots."""
    return f"{seed}-{round_id}{SUFFIX}"


def is_round_file(name: str) -> bool:
    return name.endswith(SUFFIX)


def grid_entry(volume: np.ndarray) -> dict[str, Any]:
    raw = np.ascontiguousarray(volume, dtype="<f4").tobytes()
    return {"shape": list(volume.shape), "dtype": "float32", "encoding": "gzip+base64",
            "data": base64.b64encode(gzip.compress(raw, compresslevel=6, mtime=0)).decode()}


def grid_from_entry(entry: dict[str, Any]) -> np.ndarray:
    raw = gzip.decompress(base64.b64decode(entry["data"]))
    return np.frombuffer(raw, dtype="<f4").reshape(entry["shape"]).astype(np.float32)


def grasp_entry(g: Any) -> dict[str, Any]:
    """A client `Grasp` in the /detect response's JSON form (what the page draws)."""
    return {"pose": {"position": dict(zip("xyz", map(float, g.position), strict=True)),
                     "orientation": dict(zip("xyzw", map(float, g.orientation), strict=True))},
            "width": None if g.width is None else float(g.width), "quality": float(g.quality),
            "center": [int(v) for v in g.center], "sample": int(g.sample)}


def step_entry(step: int, volume: np.ndarray, resp: Any, executed: int | None,
               outcome: str) -> dict[str, Any]:
    return {"step": step, "tsdf": grid_entry(volume),
            "grasps": [grasp_entry(g) for g in resp.grasps], "executed": executed,
            "outcome": outcome, "timing_ms": dict(resp.timing_ms)}


def round_document(rec: dict[str, Any], steps: list[dict[str, Any]], scene: str,
                   cameras: list[dict[str, Any]], request: dict[str, Any],
                   model_version: int | None) -> bytes:
    """The viewer file of one finished round (`rec` is its round record)."""
    doc = {"format": FORMAT, "scene": scene, "cameras": cameras, "request": request,
           "rounds": [{"model": {"name": rec["model_name"], "version": model_version},
                       "label": rec["model"], "seed": rec["seed"], "round": rec["round"],
                       "objects": rec["objects"], "end": rec["end"],
                       "outcome": f"{rec['successes']} of {rec['attempts']} grasps succeeded, "
                                  f"{rec['objects']} objects, ended: {rec['end']}",
                       "steps": steps}]}
    return json.dumps(doc, separators=(",", ":")).encode()


def camera_entry(extrinsic: Any, intrinsic: Any) -> dict[str, Any]:
    """A camera as the viewer draws it: T_world_cam (from the T_cam_world extrinsic)."""
    return {"T_world_cam": np.round(extrinsic.inverse().as_matrix(), 6).tolist(),
            "intrinsic": {"width": intrinsic.width, "height": intrinsic.height,
                          "fx": intrinsic.fx, "fy": intrinsic.fy, "cx": intrinsic.cx,
                          "cy": intrinsic.cy}}
