"""Types at the boundary between the inference pipeline and its callers (the service).

Frames and units: see `vgiga_proto.grid`. Positions are metres in the caller's frame
(the grid's origin and voxel size as the request gave them); orientations are unit
quaternions (x, y, z, w) of the grasp frame (+z approach, fingers closing along y).
No torch here, so the service's contract layer can import it cheaply.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from vgiga_proto import grid

# A model's name, as requests give it and as the model repository's folders are named:
# 1-64 letters, digits, '.', '_' or '-', starting with a letter or digit (the
# repository's scan skips dot folders). The service's contract and `vgiga export` share it.
MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


@dataclass(frozen=True)
class DetectParams:
    """What a detect request may tune. Defaults are the service's defaults."""

    num_samples: int = 10  # latent samples per grasp centre (deterministic models use 1)
    max_grasps: int = 32  # at most this many grasps returned, best first
    min_quality: float = 0.5  # grasps below this predicted quality are dropped
    temperature: float = 1.0  # scales the latent noise eps: 0 = the mean grasp only
    seed: int = 0  # same seed + same input + same model version = same answer
    include_mesh: bool = False  # marching cubes on the occupancy head


@dataclass(frozen=True)
class TsdfVolume:
    """A TSDF grid in the wire encoding (see `vgiga_proto.grid`)."""

    values: np.ndarray  # (40, 40, 40) float32, [i, j, k] = [x, y, z]
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, corner of voxel (0, 0, 0)
    voxel_size: float = grid.VOXEL_SIZE  # m


@dataclass(frozen=True)
class Grasp:
    position: tuple[float, float, float]  # m, tool centre point, caller's frame
    orientation: tuple[float, float, float, float]  # unit quaternion (x, y, z, w)
    width: float | None  # m; None for models that do not predict one
    quality: float  # predicted success probability in [0, 1]
    center: tuple[int, int, int]  # voxel index of the grasp centre it came from
    sample: int  # which latent sample at that centre (0 for deterministic models)


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray  # (V, 3) float32, m, caller's frame
    faces: np.ndarray  # (F, 3) int32


@dataclass
class DetectResult:
    grasps: list[Grasp]  # ranked by quality, descending
    timing_ms: dict[str, float] = field(default_factory=dict)  # per stage
    mesh: Mesh | None = None
