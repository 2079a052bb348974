"""The round files `vgiga evaluate` writes for the viewer: lossless grids, grasps in the
/detect response's JSON form."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vgiga_client.types import Grasp, Quaternion, Vec3
from vgiga_sim.camera import CameraIntrinsic, eval_side_view
from vgiga_sim.viewer_rounds import FORMAT, camera_entry, grasp_entry, grid_entry, grid_from_entry

pytestmark = pytest.mark.quick


def test_grid_round_trip_is_exact() -> None:
    rng = np.random.default_rng(0)
    grid = np.where(rng.random((40, 40, 40)) < 0.1, rng.random((40, 40, 40)), 0).astype(">f4")
    entry = grid_entry(grid)
    assert entry["encoding"] == "gzip+base64" and entry["shape"] == [40, 40, 40]
    back = grid_from_entry(entry)
    assert back.dtype == np.float32 and np.array_equal(back, grid.astype(np.float32))


def test_grasp_and_camera_entries() -> None:
    g = Grasp(Vec3(0.1, 0.2, 0.3), Quaternion(0.0, 0.0, 0.0, 1.0), None, 0.75, (1, 2, 3), 4)
    e = grasp_entry(g)
    assert e == {"pose": {"position": {"x": 0.1, "y": 0.2, "z": 0.3},
                          "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                 "width": None, "quality": 0.75, "center": [1, 2, 3], "sample": 4}
    json.dumps({"format": FORMAT, "grasps": [e]})
    cam = camera_entry(eval_side_view(), CameraIntrinsic())
    # The side camera's eye (docs: (0.15, -0.37, 0.40)) is the translation of T_world_cam.
    m = np.array(cam["T_world_cam"])
    assert np.allclose(m[:3, 3], [0.15, -0.37, 0.40], atol=0.01)
    assert np.allclose(m[3], [0, 0, 0, 1])
