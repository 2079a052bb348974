"""TSDF volumes of the simulator (docs/simulation.md): the 40^3 network input in the
wire encoding, and the zero-crossing point cloud (with normals) of a 120^3 volume.

Fusion is `vgiga_proto.fusion`, the implementation the service fuses depth requests
with, so a depth image sent to the server and the same image fused here give the same
grid. It reproduces Open3D's UniformTSDFVolume, which VGN and GIGA (and this project's
earlier datasets and shipped models) fused with; tests/sim/test_sim_fusion.py checks the
two against each other. The volume covers the workspace cube [0, 0.3]^3 with its corner
at the world origin; voxel (i, j, k) is centred at (i + 0.5, j + 0.5, k + 0.5) *
voxel_size, the `vgiga_proto.grid` convention.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vgiga_proto import grid
from vgiga_proto.fusion import TRUNCATION_VOXELS, Intrinsics, TsdfFusion
from vgiga_sim.camera import FAR, CameraIntrinsic, render
from vgiga_sim.noise import apply_noise
from vgiga_sim.transform import Transform

CLOUD_RESOLUTION = 120


class TSDFVolume:
    """A uniform TSDF over the workspace cube, `resolution`^3 voxels, truncation 4 voxels."""

    def __init__(self, size: float = grid.SIZE, resolution: int = grid.RESOLUTION) -> None:
        self.size = float(size)
        self.resolution = int(resolution)
        self.voxel_size = self.size / self.resolution
        self.sdf_trunc = TRUNCATION_VOXELS * self.voxel_size
        self._fusion = TsdfFusion(self.resolution, self.size, TRUNCATION_VOXELS)

    def integrate(self, depth: np.ndarray, intr: CameraIntrinsic, extrinsic: Transform
                  ) -> None:
        """Fuse one depth image (H, W) float32 metres seen from T_cam_world `extrinsic`.
        Depths above 2.0 m (background) are ignored."""
        self._fusion.integrate(depth, Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy,
                                                 intr.width, intr.height),
                               extrinsic.as_matrix(), max_depth=FAR)

    def tsdf_and_weight(self) -> tuple[np.ndarray, np.ndarray]:
        """Raw truncated distances in [-1, 1] (units of the truncation, + = free space)
        and integration weights, both (R, R, R) indexed [x, y, z]."""
        return self._fusion.tsdf.copy(), self._fusion.weight.copy()

    def get_grid(self) -> np.ndarray:
        """The volume in the wire encoding of `vgiga_proto.grid.encode_tsdf`:
        float32 (R, R, R), 0 = unobserved / far free space / deep interior, 0.5 = surface."""
        return self._fusion.get_grid()

    def get_cloud(self, crop: bool = True) -> PointCloud:
        """Zero-crossing points of the TSDF with outward normals (toward free space),
        cropped to the valid volume `grid.VALID_LOWER`..`grid.VALID_UPPER` by default
        (this removes the table)."""
        points, normals = self._fusion.extract_points()
        if crop:
            keep = np.all((points >= grid.VALID_LOWER) & (points <= grid.VALID_UPPER), axis=1)
            points, normals = points[keep], normals[keep]
        return PointCloud(points, normals)


@dataclass(frozen=True)
class PointCloud:
    """Points (N, 3) in world metres and unit normals (N, 3) pointing out of objects."""

    points: np.ndarray
    normals: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def fuse(depths: Sequence[np.ndarray], extrinsics: Sequence[Transform],
         intr: CameraIntrinsic | None = None, resolution: int = grid.RESOLUTION
         ) -> TSDFVolume:
    """Integrate the depth images (one per extrinsic) into a new volume."""
    if len(depths) != len(extrinsics):
        raise ValueError(f"{len(depths)} depth images but {len(extrinsics)} extrinsics")
    intr = intr or CameraIntrinsic()
    volume = TSDFVolume(resolution=resolution)
    for depth, extrinsic in zip(depths, extrinsics, strict=True):
        volume.integrate(depth, intr, extrinsic)
    return volume


def observe(client: object, extrinsics: Sequence[Transform], *,
            resolutions: Sequence[int] = (grid.RESOLUTION,), noise: str | None = None,
            rng: np.random.Generator | None = None, intr: CameraIntrinsic | None = None
            ) -> tuple[list[TSDFVolume], list[np.ndarray]]:
    """Render a depth image from each extrinsic (T_cam_world) of the world behind
    `client`, add `noise` (see `vgiga_sim.noise`, drawn from `rng`), and fuse the same
    images into one volume per entry of `resolutions` (e.g. (40, 120)).
    Returns (volumes, depth images)."""
    intr = intr or CameraIntrinsic()
    if noise not in (None, "", "none") and rng is None:
        raise ValueError("depth noise needs an rng (numpy Generator) to draw from")
    depths = []
    for extrinsic in extrinsics:
        depth, _ = render(client, intr, extrinsic)
        depths.append(apply_noise(depth, noise, rng) if rng is not None else depth)
    volumes = [fuse(depths, extrinsics, intr, r) for r in resolutions]
    return volumes, depths
