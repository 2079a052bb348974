"""Types at the boundary between the inference pipeline and its callers (the service).

Frames and units: see `vgiga_proto.grid`. Positions are metres in the caller's frame
(the grid's origin and voxel size as the request gave them); orientations are unit
quaternions (x, y, z, w) of the grasp frame (+z approach, fingers closing along y).
No torch here, so the service's contract layer can import it cheaply.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgiga_proto import grid
from vgiga_proto.request import FIELDS, MODEL_NAME, FieldSpec, check_in_core, check_values

__all__ = ["MODEL_NAME", "DetectParams", "DetectResult", "Grasp", "Mesh", "TsdfVolume"]


def _default(name: str) -> Any:
    return FIELDS[name].default


@dataclass(frozen=True)
class DetectParams:
    """What a detect request may tune: the request fields of target "params" in
    `vgiga_proto.request.FIELDS`, whose defaults these are (the service's defaults)."""

    num_samples: int = _default("num_samples")  # latent samples per grasp centre
    max_grasps: int = _default("max_grasps")  # at most this many grasps returned, best first
    min_quality: float = _default("min_quality")  # grasps below this quality are dropped
    temperature: float = _default("temperature")  # scales the latent noise: 0 = mean grasp
    seed: int = _default("seed")  # same seed + same input + same model version = same answer
    include_mesh: bool = _default("include_mesh")  # marching cubes on the occupancy head

    def __post_init__(self) -> None:
        """In-process callers get the contract's checks of each value's meaning (the
        service's limits on one request are narrower: num_samples <= 64, max_grasps <=
        1024, temperature <= 5)."""
        for spec in _PARAM_SPECS:
            problem = check_in_core(spec, getattr(self, spec.name))
            if problem is not None:
                raise ValueError(f"DetectParams.{spec.name} {problem}")


_PARAM_SPECS: tuple[FieldSpec, ...] = tuple(s for s in FIELDS.values() if s.target == "params")


@dataclass(frozen=True)
class TsdfVolume:
    """A TSDF grid in the wire encoding (see `vgiga_proto.grid`)."""

    values: np.ndarray  # (40, 40, 40) float32, [i, j, k] = [x, y, z]
    origin: tuple[float, float, float] = _default("origin")  # m, corner of voxel (0, 0, 0)
    voxel_size: float = _default("voxel_size")  # m

    def __post_init__(self) -> None:
        """The checks of the service's contract, for in-process callers: the grid's shape,
        finite values in the wire encoding's [0, 1], a finite origin, a positive voxel
        size (any real dtype is taken; detect reads the grid as float32)."""
        v = self.values
        if not isinstance(v, np.ndarray) or v.shape != grid.SHAPE or v.dtype.kind not in "fiu":
            raise ValueError(f"TsdfVolume.values must be a real array of shape "
                             f"{grid.SHAPE}, got "
                             f"{getattr(v, 'shape', type(v).__name__)} {getattr(v, 'dtype', '')}")
        check_values(v, "TsdfVolume.values")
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


@dataclass(eq=False)
class DetectResult:
    """The ranked grasps of one detect as arrays, one row per grasp, best first; the
    service encodes them for its transports as they are. `grasps` gives them as `Grasp`
    objects for in-process callers."""

    positions: np.ndarray  # (N, 3) float64, m, tool centre points in the caller's frame
    orientations: np.ndarray  # (N, 4) float64, unit quaternions (x, y, z, w)
    widths: np.ndarray | None  # (N,) float64, m; None for models that do not predict one
    qualities: np.ndarray  # (N,) float64, predicted success probability in [0, 1]
    centers: np.ndarray  # (N, 3) int64, voxel index of each grasp's centre
    samples: np.ndarray  # (N,) int64, the latent sample at that centre
    timing_ms: dict[str, float] = field(default_factory=dict)  # per stage
    mesh: Mesh | None = None

    def __len__(self) -> int:
        return int(self.qualities.shape[0])

    @functools.cached_property
    def grasps(self) -> list[Grasp]:
        """The rows as `Grasp`s, ranked by quality, descending."""
        return [Grasp(position=(float(p[0]), float(p[1]), float(p[2])),
                      orientation=(float(o[0]), float(o[1]), float(o[2]), float(o[3])),
                      width=None if self.widths is None else float(self.widths[i]),
                      quality=float(self.qualities[i]),
                      center=(int(c[0]), int(c[1]), int(c[2])), sample=int(self.samples[i]))
                for i, (p, o, c) in enumerate(zip(self.positions, self.orientations,
                                                  self.centers, strict=True))]
