"""TSDF fusion of depth images into the workspace grid: the one implementation that the
simulator (training data, benchmark) and the service (depth requests) both use.

numpy only, so the server image needs no Open3D (and none of the GL / OpenMP system
libraries its wheel links against), and the client install can fuse too. It reproduces
Open3D's `UniformTSDFVolume.integrate` (the fusion VGN and GIGA train with), read from
Open3D's source (`UniformTSDFVolume::IntegrateWithDepthToCameraDistanceMultiplier`):

- every voxel centre `(i + 0.5) * v` (the `vgiga_proto.grid` convention) is moved into
  the camera frame and projected to the *nearest* pixel (u = floor(x fx / z + cx + 0.5));
  centres behind the camera or outside the image keep their value;
- pixels with depth <= 0 (holes) are skipped; so are NaN and depths above `max_depth`
  (Open3D's `depth_trunc` zeroes those before it integrates);
- the signed distance is measured along the pixel's ray, (d - z) * sqrt(1 + x'^2 + y'^2)
  with x' = (u - cx) / fx, y' = (v - cy) / fy, positive in front of the surface (free
  space); voxels more than the truncation behind the surface are left alone;
- t = min(1, sdf / truncation) is averaged with weight 1 per view
  (t <- (t w + t_new) / (w + 1), w <- w + 1).

Arithmetic is float32, as in Open3D, so the two agree to float rounding except at the
few voxels whose projection lies on a pixel border (tests/sim/test_sim_fusion.py states
the tolerance). Truncation is `TRUNCATION_VOXELS` voxels, the simulator's.

Frames: the grid frame is `vgiga_proto.grid`'s (corner of voxel (0, 0, 0) at the origin,
[i, j, k] = [x, y, z]). A view gives `cam_from_grid`, the 4x4 rigid transform that maps
grid coordinates to camera coordinates (OpenCV axes: x right, y down, z forward).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from vgiga_proto import grid

TRUNCATION_VOXELS = 4


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of `width` x `height`."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class TsdfFusion:
    """A `resolution`^3 TSDF over the cube [0, size]^3 of the grid frame."""

    def __init__(self, resolution: int = grid.RESOLUTION, size: float = grid.SIZE,
                 truncation_voxels: float = TRUNCATION_VOXELS) -> None:
        self.resolution = int(resolution)
        self.voxel_size = float(size) / self.resolution
        self.truncation = float(truncation_voxels) * self.voxel_size
        shape = (self.resolution,) * 3
        self.tsdf = np.zeros(shape, np.float32)
        self.weight = np.zeros(shape, np.float32)
        # Voxel centre coordinate along each axis, float32 as Open3D rounds it.
        v32 = np.float32(self.voxel_size)
        self._axis = np.arange(self.resolution, dtype=np.float32) * v32 + v32 * np.float32(0.5)

    def integrate(self, depth: np.ndarray, intrinsics: Intrinsics, cam_from_grid: np.ndarray,
                  max_depth: float = math.inf) -> tuple[int, int, int]:
        """Fuse one z-depth image (H, W) in metres seen through `cam_from_grid` (4x4).
        Returns (voxel centres inside the camera's image, voxels the view updated, of
        those the ones within the truncation band of its surface, |t| < 1)."""
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != (intrinsics.height, intrinsics.width):
            raise ValueError(f"depth image has shape {depth.shape}, the intrinsics are "
                             f"{intrinsics.height}x{intrinsics.width}")
        idx, z, u, v = self._project(intrinsics, cam_from_grid)
        visible = int(idx.size)
        pixel = v * intrinsics.width + u
        d = np.take(depth.reshape(-1), pixel)
        with np.errstate(invalid="ignore"):
            seen = np.flatnonzero((d > 0) & (d <= max_depth))  # not NaN
        idx, z, pixel, d = idx[seen], z[seen], pixel[seen], d[seen]
        sdf = (d - z) * np.take(_ray_lengths(intrinsics), pixel)
        near = sdf > -np.float32(self.truncation)
        idx = idx[near]
        t_new = np.minimum(np.float32(1.0),
                           sdf[near] * (np.float32(1.0) / np.float32(self.truncation)))
        t_flat, w_flat = self.tsdf.reshape(-1), self.weight.reshape(-1)
        w = w_flat[idx]
        t_flat[idx] = (t_flat[idx] * w + t_new) / (w + np.float32(1.0))
        w_flat[idx] = w + np.float32(1.0)
        return visible, int(idx.size), int(np.count_nonzero(t_new < 1.0))

    def _project(self, intrinsics: Intrinsics, cam_from_grid: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(flat voxel indices, their camera z, pixel column u, pixel row v) of the voxel
        centres that project into the image, each to its nearest pixel."""
        x, y, z = self._camera_coordinates(np.asarray(cam_from_grid, dtype=np.float32))
        idx = np.flatnonzero(z > 0)
        x, y, z = x[idx], y[idx], z[idx]
        fx, fy, cx, cy = _f32(intrinsics)
        half = np.float32(0.5)
        u_f = x * fx / z + cx + half
        v_f = y * fy / z + cy + half
        inside = np.flatnonzero((u_f >= 0.0001) & (u_f < intrinsics.width - 0.0001)
                                & (v_f >= 0.0001) & (v_f < intrinsics.height - 0.0001))
        return (idx[inside], z[inside], u_f[inside].astype(np.int32),
                v_f[inside].astype(np.int32))

    def _camera_coordinates(self, m: np.ndarray) -> list[np.ndarray]:
        """Every voxel centre in camera coordinates: x, y, z, each (R^3,) in C order.
        The transform is affine and the grid separable, so each column starts at the
        centre of its first voxel and steps by m[:, 2] * v along k: a running sum in
        float32, the same additions in the same order as Open3D's loop, so the two
        round alike."""
        a, r = self._axis, self.resolution
        out = []
        for row in range(3):
            col = np.empty((r, r, r), np.float32)
            col[:, :, 0] = ((m[row, 0] * a[:, None] + m[row, 1] * a[None, :])
                            + m[row, 2] * a[0]) + m[row, 3]
            col[:, :, 1:] = m[row, 2] * np.float32(self.voxel_size)
            out.append(np.cumsum(col, axis=2, dtype=np.float32).reshape(-1))
        return out

    def get_grid(self) -> np.ndarray:
        """The volume in the wire encoding (`vgiga_proto.grid.encode_tsdf`)."""
        return grid.encode_tsdf(self.tsdf, self.weight)

    def extract_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Zero crossings of the TSDF between neighbouring observed voxels (|t| < 0.98),
        as Open3D's `extract_point_cloud` finds them and in its order (voxels in C order,
        then axis x, y, z), with unit normals from the trilinear TSDF gradient (pointing
        to free space). Returns (points (N, 3) in the grid frame, m; normals (N, 3))."""
        r, v = self.resolution, self.voxel_size
        f, w = self.tsdf, self.weight
        ok = (w != 0) & (f < 0.98) & (f >= -0.98)
        masks = []
        for axis in range(3):
            # Open3D visits voxels 1 .. R-2 on every axis and pairs each with its next
            # neighbour along `axis` when that one is at most R-2 too.
            a = [slice(1, r - 1)] * 3
            a[axis] = slice(1, r - 2)
            b = list(a)
            b[axis] = slice(2, r - 1)
            m = np.zeros_like(ok)
            m[tuple(a)] = ok[tuple(a)] & ok[tuple(b)] & (f[tuple(a)] * f[tuple(b)] < 0)
            masks.append(m)
        hits = np.argwhere(np.stack(masks, axis=-1))
        if len(hits) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        idx0, axis = hits[:, :3], hits[:, 3]
        idx1 = idx0.copy()
        idx1[np.arange(len(hits)), axis] += 1
        f0 = np.abs(f[tuple(idx0.T)].astype(np.float64))
        f1 = np.abs(f[tuple(idx1.T)].astype(np.float64))
        p0 = (idx0 + 0.5) * v
        points = p0.copy()
        rows = np.arange(len(hits))
        points[rows, axis] = (p0[rows, axis] * f1 + (p0[rows, axis] + v) * f0) / (f0 + f1)
        return points, self._normals(points)

    def _normals(self, points: np.ndarray) -> np.ndarray:
        gap = 0.99 * self.voxel_size
        n = np.empty_like(points)
        for axis in range(3):
            step = np.zeros(3)
            step[axis] = gap
            n[:, axis] = self._tsdf_at(points + step) - self._tsdf_at(points - step)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return n / np.where(norm > 0, norm, 1.0)

    def _tsdf_at(self, p: np.ndarray) -> np.ndarray:
        """Trilinear interpolation of the raw TSDF between voxel centres."""
        g = p / self.voxel_size - 0.5
        i0 = np.floor(g).astype(np.int64)
        r = g - i0
        i0 = np.clip(i0, 0, self.resolution - 2)
        out = np.zeros(len(p))
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    wgt = ((r[:, 0] if dx else 1 - r[:, 0]) * (r[:, 1] if dy else 1 - r[:, 1])
                           * (r[:, 2] if dz else 1 - r[:, 2]))
                    out += wgt * self.tsdf[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
        return out



@functools.lru_cache(maxsize=8)
def _ray_lengths(intrinsics: Intrinsics) -> np.ndarray:
    """Per pixel (flat, C order), the length of the ray through it per unit of z-depth,
    sqrt(1 + x'^2 + y'^2): what turns a z difference into a distance along the ray
    (Open3D's depth-to-camera-distance multiplier image, in float32 as it computes it)."""
    fx, fy, cx, cy = _f32(intrinsics)
    xr = (np.arange(intrinsics.width, dtype=np.float32) - cx) * (np.float32(1.0) / fx)
    yr = (np.arange(intrinsics.height, dtype=np.float32) - cy) * (np.float32(1.0) / fy)
    lengths = np.sqrt(xr[None, :] * xr[None, :] + yr[:, None] * yr[:, None] + np.float32(1.0))
    lengths.setflags(write=False)
    return lengths.reshape(-1)


def _f32(intrinsics: Intrinsics) -> tuple[np.float32, np.float32, np.float32, np.float32]:
    return (np.float32(intrinsics.fx), np.float32(intrinsics.fy), np.float32(intrinsics.cx),
            np.float32(intrinsics.cy))


def pose_matrix(position: np.ndarray | list[float], orientation: np.ndarray | list[float]
                ) -> np.ndarray:
    """4x4 rigid transform of a pose: position (m) and unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in orientation)
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    m[:3, 3] = np.asarray(position, dtype=np.float64)
    return m


def cam_from_grid(camera_in_frame: np.ndarray, grid_in_frame: np.ndarray) -> np.ndarray:
    """The transform `TsdfFusion.integrate` takes, from the camera's and the grid's poses
    (4x4) in one common frame (the caller's): inverse(camera) @ grid."""
    r, t = camera_in_frame[:3, :3], camera_in_frame[:3, 3]
    inv = np.eye(4)
    inv[:3, :3] = r.T
    inv[:3, 3] = -r.T @ t
    return inv @ grid_in_frame
