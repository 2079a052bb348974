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

    def __post_init__(self) -> None:
        """In-process callers get the checks the service's contract makes (its ranges
        are narrower: num_samples <= 64, max_grasps <= 1024, temperature <= 5)."""
        for name in ("num_samples", "max_grasps", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise ValueError(f"DetectParams.{name} must be an integer, got {v!r}")
        for name, lo in (("num_samples", 1), ("max_grasps", 1), ("seed", 0)):
            if getattr(self, name) < lo:
                raise ValueError(f"DetectParams.{name} must be >= {lo}, got {getattr(self, name)}")
        if not 0.0 <= float(self.min_quality) <= 1.0:
            raise ValueError(f"DetectParams.min_quality must be in [0, 1], got {self.min_quality}")
        if not (np.isfinite(self.temperature) and self.temperature >= 0):
            raise ValueError(f"DetectParams.temperature must be >= 0 and finite, got "
                             f"{self.temperature}")


@dataclass(frozen=True)
class TsdfVolume:
    """A TSDF grid in the wire encoding (see `vgiga_proto.grid`)."""

    values: np.ndarray  # (40, 40, 40) float32, [i, j, k] = [x, y, z]
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, corner of voxel (0, 0, 0)
    voxel_size: float = grid.VOXEL_SIZE  # m

    def __post_init__(self) -> None:
        """The checks of the service's contract, for in-process callers: the grid's shape,
        finite values in the wire encoding's [0, 1], a finite origin, a positive voxel
        size (any real dtype is taken; detect reads the grid as float32)."""
        v = self.values
        if not isinstance(v, np.ndarray) or v.shape != grid.SHAPE or v.dtype.kind not in "fiu":
            raise ValueError(f"TsdfVolume.values must be a real array of shape "
                             f"{grid.SHAPE}, got "
                             f"{getattr(v, 'shape', type(v).__name__)} {getattr(v, 'dtype', '')}")
        lo, hi = float(v.min()), float(v.max())
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise ValueError("TsdfVolume.values has NaN or infinite values; the wire encoding "
                             "is finite, in [0, 1]")
        if lo < 0.0 or hi > 1.0:
            raise ValueError(f"TsdfVolume.values must lie in [0, 1] (the wire encoding "
                             f"(t + 1) / 2, 0 = unobserved), got min {lo:g}, max {hi:g}")
        if len(self.origin) != 3 or not all(np.isfinite(x) for x in self.origin):
            raise ValueError(f"TsdfVolume.origin must be 3 finite numbers, got {self.origin!r}")
        if not (np.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise ValueError(f"TsdfVolume.voxel_size must be > 0, got {self.voxel_size!r}")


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
