"""Rigid transforms in the world frame convention of `vgiga_proto.grid` (metres, z up).

A `Transform` T_a_b maps coordinates in frame b to frame a: p_a = T_a_b * p_b. Rotations
are unit quaternions in (x, y, z, w) order, as PyBullet and scipy use them; the 7-vector
serialisation is [qx, qy, qz, qw, tx, ty, tz] (docs/simulation.md, 'Frames and units').
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Transform:
    """A rigid transform: rotation (scipy Rotation) then translation (m)."""

    rotation: Rotation
    translation: np.ndarray

    @classmethod
    def identity(cls) -> Transform:
        return cls(Rotation.identity(), np.zeros(3))

    @classmethod
    def from_translation(cls, t: np.ndarray | list[float]) -> Transform:
        return cls(Rotation.identity(), np.asarray(t, dtype=np.float64))

    @classmethod
    def from_pose(cls, position: list[float] | np.ndarray, quat_xyzw: list[float] | np.ndarray
                  ) -> Transform:
        """From a position (m) and a quaternion (x, y, z, w), e.g. a PyBullet pose."""
        return cls(Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64)),
                   np.asarray(position, dtype=np.float64))

    @classmethod
    def from_matrix(cls, m: np.ndarray) -> Transform:
        m = np.asarray(m, dtype=np.float64)
        return cls(Rotation.from_matrix(m[:3, :3]), m[:3, 3].copy())

    @classmethod
    def from_list(cls, v: list[float] | np.ndarray) -> Transform:
        """From [qx, qy, qz, qw, tx, ty, tz]."""
        v = np.asarray(v, dtype=np.float64)
        return cls.from_pose(v[4:], v[:4])

    def to_list(self) -> list[float]:
        """[qx, qy, qz, qw, tx, ty, tz]."""
        return [*self.quat.tolist(), *self.translation.tolist()]

    @property
    def quat(self) -> np.ndarray:
        """Rotation as a unit quaternion (x, y, z, w)."""
        return self.rotation.as_quat()

    def as_matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation.as_matrix()
        m[:3, 3] = self.translation
        return m

    def inverse(self) -> Transform:
        inv = self.rotation.inv()
        return Transform(inv, -inv.apply(self.translation))

    def __mul__(self, other: Transform) -> Transform:
        return Transform(self.rotation * other.rotation,
                         self.rotation.apply(other.translation) + self.translation)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points (..., 3) from the source frame to the target frame."""
        return self.rotation.apply(points) + self.translation


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> Transform:
    """Camera extrinsic T_cam_world of a camera at `eye` looking at `target`.

    Camera axes as in docs/simulation.md: +z forward (viewing direction), +x right, +y down.
    """
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    norm = np.linalg.norm(right)
    if norm < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    right /= norm
    down = np.cross(forward, right)
    r_world_cam = np.column_stack([right, down, forward])
    return Transform(Rotation.from_matrix(r_world_cam), eye).inverse()
