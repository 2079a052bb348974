"""Quaternion helpers (x, y, z, w order, Hamilton product), torch and numpy.

The grasp frame has +z the approach direction and the fingers closing along y, so a
two-finger grasp and the same grasp turned by pi about its z axis are one grasp
(`flip_z`). Losses and de-duplication respect that symmetry and the sign of q.
"""

from __future__ import annotations

import numpy as np
import torch


def flip_z(q: torch.Tensor) -> torch.Tensor:
    """q * Rz(pi) for quaternions (..., 4): the same gripper pose with the fingers swapped."""
    x, y, z, w = q.unbind(-1)
    return torch.stack([y, -x, w, -z], dim=-1)


def flip_z_np(q: np.ndarray) -> np.ndarray:
    """numpy version of `flip_z`."""
    x, y, z, w = np.moveaxis(np.asarray(q), -1, 0)
    return np.stack([y, -x, w, -z], axis=-1)


def symmetric_rotation_features(q: torch.Tensor) -> torch.Tensor:
    """Features (..., 9) of a unit quaternion that are the same for q, -q and flip_z(q):
    the approach axis (3) and the upper triangle of x x^T of the closing-normal axis (6)."""
    x, y, z, w = q.unbind(-1)
    ax = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)], -1)
    az = torch.stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)], -1)
    outer = ax.unsqueeze(-1) * ax.unsqueeze(-2)
    iu = torch.triu_indices(3, 3)
    return torch.cat([az, outer[..., iu[0], iu[1]]], dim=-1)


def rotation_loss(pred: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """GIGA's rotation loss: min over the two flips k of 1 - |<pred, targets_k>|.

    pred (..., 4) unit quaternions, targets (..., 2, 4) = [q, flip_z(q)] -> (...)."""
    dots = (pred.unsqueeze(-2) * targets).sum(-1).abs()
    return 1.0 - dots.max(dim=-1).values


def symmetric_angle_np(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between grasps q1 and q2 (..., 4), modulo sign and flip_z."""
    d = np.maximum(np.abs((q1 * q2).sum(-1)), np.abs((q1 * flip_z_np(q2)).sum(-1)))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))
