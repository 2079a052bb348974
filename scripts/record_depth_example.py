"""Record the depth example of client/examples/depth/: the pile scene of
client/examples/scene_pile_seed0.json seen by the evaluation side-view camera, as a robot
would send it: a 16-bit PNG in millimetres, the camera's intrinsics, and the camera and
workspace poses in a robot base frame that is turned and shifted against the workspace.

    .venv/bin/python scripts/record_depth_example.py [--out client/examples/depth]

Files (all poses: position {x, y, z} in metres, orientation {x, y, z, w}, in frame
"base"; the camera with OpenCV axes: x right, y down, z forward):
  depth.png        uint16 z-depth, millimetres (depth_scale 0.001), 0 = no return
  intrinsics.json  {fx, fy, cx, cy, width, height} in pixels
  camera_pose.json the camera in the base frame
  workspace.json   the grid's corner (voxel (0, 0, 0)'s outer corner) in the base frame;
                   the table lies at z = 0.05 m in the cube
"""

from __future__ import annotations

import argparse
import io
import json
import os
from pathlib import Path

import numpy as np
from PIL import Image

from vgiga_sim.camera import FAR, CameraIntrinsic, eval_side_view, render
from vgiga_sim.scenes import SceneSpec, build_scene
from vgiga_sim.transform import Transform
from vgiga_sim.world import World

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "client" / "examples" / "scene_pile_seed0.json"
# The workspace in the robot's base frame: 0.45 m ahead, 0.20 m to the left, 2 cm up,
# turned -90 degrees about z.
WORKSPACE = Transform.from_pose([0.45, 0.20, 0.02], [0.0, 0.0, -np.sqrt(0.5), np.sqrt(0.5)])
DEPTH_SCALE = 0.001


def pose_json(t: Transform) -> dict:
    x, y, z = (float(c) for c in t.translation)
    qx, qy, qz, qw = (float(c) for c in t.quat)
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def depth_png(depth: np.ndarray) -> bytes:
    """float metres -> uint16 millimetres; the sky (nothing within the far plane) is 0."""
    mm = np.round(depth / DEPTH_SCALE)
    mm[~(depth < FAR - 1e-3)] = 0
    buf = io.BytesIO()
    Image.fromarray(mm.astype(np.uint16)).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "client" / "examples" / "depth"))
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    intr = CameraIntrinsic()
    extrinsic = eval_side_view()  # T_cam_world; world = the grid frame
    with World(0) as world:
        build_scene(world, SceneSpec.load(SPEC))
        depth, _ = render(world.client, intr, extrinsic)
    camera = Transform.from_matrix(WORKSPACE.as_matrix() @ extrinsic.inverse().as_matrix())
    _write(out / "depth.png", depth_png(depth))
    intrinsics = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                  "width": intr.width, "height": intr.height}
    for name, obj in (("intrinsics.json", intrinsics), ("camera_pose.json", pose_json(camera)),
                      ("workspace.json", pose_json(WORKSPACE))):
        _write(out / name, (json.dumps(obj, indent=2) + "\n").encode())
    print(f"wrote {', '.join(sorted(f.name for f in out.iterdir()))} to {out}")


if __name__ == "__main__":
    main()
