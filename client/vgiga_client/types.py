"""Typed results of the vgiga service, the same whichever transport carried them.

Frames and units (see `vgiga_proto.grid`): positions in metres in the caller's frame
(the origin and voxel size the request gave), orientations as unit quaternions
(x, y, z, w) of the grasp frame: origin at the tool centre point, +z the approach
direction, fingers closing along y.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np


class Vec3(NamedTuple):
    x: float
    y: float
    z: float


class Quaternion(NamedTuple):
    x: float
    y: float
    z: float
    w: float


@dataclass(frozen=True)
class Grasp:
    position: Vec3  # m, tool centre point
    orientation: Quaternion  # unit quaternion (x, y, z, w) of the grasp frame
    width: float | None  # m; None for models that predict no width
    quality: float  # predicted success probability in [0, 1]
    center: tuple[int, int, int]  # voxel index of the grasp centre it came from
    sample: int  # latent sample at that centre

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous transform of the grasp frame in the caller's frame."""
        x, y, z, w = self.orientation
        n = np.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / n, y / n, z / n, w / n
        m = np.eye(4)
        m[:3, :3] = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
        m[:3, 3] = self.position
        return m


@dataclass(frozen=True)
class ModelRef:
    name: str
    version: int
    digest: str


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray  # (V, 3) float32, m, caller's frame
    faces: np.ndarray  # (F, 3) int32


@dataclass(frozen=True)
class DetectResponse:
    grasps: list[Grasp]  # ranked by quality, best first
    model: ModelRef  # the model version that answered
    timing_ms: dict[str, float] = field(default_factory=dict)  # per server stage
    request_id: str = ""
    mesh: Mesh | None = None
    frame: str | None = None  # depth requests: the caller frame the grasps are in
    tsdf: np.ndarray | None = None  # depth requests with include_tsdf: the fused grid


@dataclass(frozen=True)
class DepthView:
    """One camera view for `Client.detect_views`.

    depth: z-depth (H, W), float32 metres or uint16 in units of `depth_scale` (metres per
    unit, e.g. 0.001 for millimetres), 0 / NaN = no return; or the bytes of a 16-bit
    greyscale PNG file (uint16 units). points: instead of depth, an organised cloud
    (H, W, 3) float32 in metres in the camera frame. intrinsics: {fx, fy, cx, cy, width,
    height} in pixels. camera_pose: the camera in your frame (the one the workspace is
    given in), {"position": {x, y, z}, "orientation": {x, y, z, w}} or a pair (xyz, xyzw);
    camera axes as OpenCV's: x right, y down, z forward.
    """

    intrinsics: dict
    camera_pose: Any
    depth: np.ndarray | bytes | None = None
    depth_scale: float | None = None
    points: np.ndarray | None = None


@dataclass(frozen=True)
class ModelVersionInfo:
    version: int
    digest: str
    predicts_width: bool
    stochastic: bool
    card: dict
    config: dict


@dataclass(frozen=True)
class ModelInfo:
    name: str
    latest_version: int
    is_default: bool
    versions: list[ModelVersionInfo]


@dataclass(frozen=True)
class RejectedVersion:
    """A version folder on the server's disk that failed its checks (not served)."""
    name: str
    version: int
    reason: str


@dataclass(frozen=True)
class ModelList:
    models: list[ModelInfo]
    default_model: str | None
    # models the server has still to load just after it started: asking for one gets
    # `Unavailable` (retry) until it is listed in `models`
    loading: list[str] = field(default_factory=list)
    rejected: list[RejectedVersion] = field(default_factory=list)
    # (model, folder) pairs whose folder is not a version number, so not served
    skipped_folders: list[tuple[str, str]] = field(default_factory=list)


@dataclass(frozen=True)
class VersionChange:
    version: int
    status: str  # loaded, reloaded, unchanged, removed, rejected
    reason: str = ""


@dataclass(frozen=True)
class ReloadResult:
    model: ModelInfo | None
    changes: list[VersionChange]
