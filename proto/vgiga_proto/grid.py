"""The one frame and voxel convention of vgiga, written once.

Every component (simulator, dataset, networks, inference, service, client) imports
these definitions instead of restating them.

Frame: metres, z up. The workspace is the cube [0, SIZE]^3 (SIZE = 0.30 m) with its
corner at the world origin; the table top is the plane z = TABLE_HEIGHT (0.05 m).

Grid: a TSDF volume of RESOLUTION^3 voxels (40^3), voxel size VOXEL_SIZE (0.0075 m),
indexed [i, j, k] = [x, y, z] (C order, k fastest). **Voxel (i, j, k) is the cube
[origin + (i, j, k) * v, origin + (i + 1, j + 1, k + 1) * v] and its centre is
origin + (i + 0.5, j + 0.5, k + 0.5) * v.** This is Open3D's UniformTSDFVolume
convention, so a fused volume needs no shift.

Normalised coordinates (what the networks see): p_n = (p - origin) / (R * v) - 0.5,
in [-0.5, 0.5]^3; voxel centre i maps to (i + 0.5) / R - 0.5, which is also the centre
of feature cell i under `grid_sample(..., align_corners=False)`.

Wire encoding of TSDF values (VGN's): a voxel with a truncated signed distance
t in [-1, 1] (positive = free space in front of the surface) is stored as (t + 1) / 2;
voxels that were never observed, far free space (t = 1) and deep interior (t = -1) are
stored as 0. So every value lies in [0, 1]; 0.5 is the surface.
"""

from __future__ import annotations

import numpy as np

SIZE = 0.30
RESOLUTION = 40
VOXEL_SIZE = SIZE / RESOLUTION  # 0.0075 m
TABLE_HEIGHT = 0.05
FINGER_DEPTH = 0.05
MAX_OPENING = 0.08
SHAPE = (RESOLUTION, RESOLUTION, RESOLUTION)
# Valid volume for grasp sampling and cropping: 2 cm margin in x/y, 5 mm above the table.
VALID_LOWER = (0.02, 0.02, 0.055)
VALID_UPPER = (0.28, 0.28, 0.30)


def voxel_centers(
    index: np.ndarray, origin: np.ndarray | None = None, voxel_size: float = VOXEL_SIZE
) -> np.ndarray:
    """World position (m) of the centre of voxel `index` (..., 3), integer or float."""
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    return o + (np.asarray(index, dtype=np.float64) + 0.5) * voxel_size


def world_to_index(
    points: np.ndarray, origin: np.ndarray | None = None, voxel_size: float = VOXEL_SIZE
) -> np.ndarray:
    """Integer index (..., 3) of the voxel that contains each point (m); may be out of range."""
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    return np.floor((np.asarray(points, dtype=np.float64) - o) / voxel_size).astype(np.int64)


def world_to_normalized(
    points: np.ndarray,
    origin: np.ndarray | None = None,
    voxel_size: float = VOXEL_SIZE,
    resolution: int = RESOLUTION,
) -> np.ndarray:
    """Map world points (m) to the networks' normalised cube [-0.5, 0.5]^3."""
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    return (np.asarray(points, dtype=np.float64) - o) / (resolution * voxel_size) - 0.5


def normalized_to_world(
    points: np.ndarray,
    origin: np.ndarray | None = None,
    voxel_size: float = VOXEL_SIZE,
    resolution: int = RESOLUTION,
) -> np.ndarray:
    """Inverse of `world_to_normalized`."""
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    return (np.asarray(points, dtype=np.float64) + 0.5) * (resolution * voxel_size) + o


def encode_tsdf(tsdf: np.ndarray, weight: np.ndarray | None = None) -> np.ndarray:
    """Truncated signed distance in [-1, 1] (and optional integration weight) to the wire
    encoding: (t + 1) / 2 where observed with -0.98 <= t < 0.98, else 0 (float32)."""
    t = np.asarray(tsdf, dtype=np.float32)
    keep = (t >= -0.98) & (t < 0.98)
    if weight is not None:
        keep &= np.asarray(weight) > 0
    return np.where(keep, (t + 1.0) * 0.5, 0.0).astype(np.float32)
