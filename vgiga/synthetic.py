"""Synthetic box-on-table scenes written in the dataset format (docs/dataset_format.md).

For tests, smoke training, the built-in TSDF of `verify()` and the detect benchmark:
boxes (yawed about z) resting on the table, an analytic TSDF (truncated signed
distance to the union of the boxes and the table half-space, seen from every side, in
the wire encoding), occupancy samples, and grasp trials labelled by a geometric rule
instead of physics:

a yaw of a grasp point succeeds when the approach is from the top face or a side face,
the fingers close along a box axis (within 20 degrees) that is horizontal and narrower
than the opening (75 mm), the tool centre point lies over the box across the other axis,
the fingers reach at least 1 cm past the face (depth <= 40 mm) and, for a top grasp, the
fingertips stay above the table. Otherwise the outcome says why it failed. A box narrower
than the opening on both horizontal axes is graspable at two yaws 90 degrees apart: the
multi-modal labels that `vgiga-cvae` learns. Nothing here imports the simulator.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vgiga_proto import grid

K_YAWS = 6
OPENING_LIMIT = 0.075  # a closing axis must be narrower than this (m)
ALIGN_TOL = np.deg2rad(20.0)
MAX_DEPTH = grid.FINGER_DEPTH - 0.01  # TCP at most this far in front of the face (m)


@dataclass(frozen=True)
class Box:
    """A box on the table: centre (m, world), half extents (m, box frame), yaw (rad)."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float

    @property
    def rot(self) -> np.ndarray:
        return Rotation.from_euler("z", self.yaw).as_matrix()

    def to_local(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p) - np.asarray(self.center)) @ self.rot

    def sdf(self, p: np.ndarray) -> np.ndarray:
        q = np.abs(self.to_local(p)) - np.asarray(self.half)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(q.max(axis=-1), 0.0)


def random_boxes(rng: np.random.Generator, n: int) -> list[Box]:
    """n non-overlapping boxes resting on the table inside the valid volume."""
    boxes: list[Box] = []
    while len(boxes) < n:
        half = (rng.uniform(0.015, 0.05), rng.uniform(0.015, 0.05), rng.uniform(0.02, 0.05))
        xy = rng.uniform(0.08, 0.22, size=2)
        r = np.hypot(half[0], half[1])
        if all(np.hypot(*(xy - np.asarray(b.center[:2]))) > r + np.hypot(*b.half[:2]) + 0.02
               for b in boxes):
            boxes.append(Box((float(xy[0]), float(xy[1]), grid.TABLE_HEIGHT + half[2]),
                             tuple(float(h) for h in half), float(rng.uniform(0, np.pi))))
    return boxes


def scene_sdf(boxes: list[Box], points: np.ndarray) -> np.ndarray:
    """Signed distance (m) to the union of the boxes and the table (z < table height)."""
    d = points[..., 2] - grid.TABLE_HEIGHT
    for b in boxes:
        d = np.minimum(d, b.sdf(points))
    return d


def analytic_tsdf(boxes: list[Box]) -> np.ndarray:
    """(40, 40, 40) float32 wire-encoded TSDF (truncation 4 voxels) at the voxel centres."""
    idx = np.stack(np.meshgrid(*[np.arange(grid.RESOLUTION)] * 3, indexing="ij"), -1)
    t = np.clip(scene_sdf(boxes, grid.voxel_centers(idx)) / (4 * grid.VOXEL_SIZE), -1, 1)
    return grid.encode_tsdf(t)


def _base_frame(normal: np.ndarray) -> np.ndarray:
    z = -normal / np.linalg.norm(normal)
    x = np.array([1.0, 0.0, 0.0])
    if abs(x @ z) > 1 - 1e-4:
        x = np.array([0.0, 1.0, 0.0])
    y = np.cross(z, x)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def trial(box: Box, pos: np.ndarray, rot: np.ndarray, depth: float) -> tuple[int, float]:
    """Outcome code (dataset format) and measured width of one grasp on `box`."""
    approach, closing, across = rot[:, 2] @ box.rot, rot[:, 1] @ box.rot, rot[:, 0] @ box.rot
    local = box.to_local(pos)
    half = np.asarray(box.half)
    if depth < 0:
        return 1, grid.MAX_OPENING
    top = approach[2] < -np.cos(np.deg2rad(30.0))
    fingertip_z = pos[2] + grid.FINGER_DEPTH * rot[2, 2]
    if top and fingertip_z < grid.TABLE_HEIGHT + 0.002:
        return 2, grid.MAX_OPENING
    axis = int(np.argmax(np.abs(closing)))
    if axis == 2 or np.arccos(min(1.0, abs(closing[axis]))) > ALIGN_TOL:
        return 2, grid.MAX_OPENING
    if 2 * half[axis] > OPENING_LIMIT:
        return 2, grid.MAX_OPENING
    other = int(np.argmax(np.abs(across)))
    if depth > MAX_DEPTH or abs(local[other]) > half[other] or abs(local[axis]) > half[axis]:
        return 3, grid.MAX_OPENING
    return 0, float(2 * half[axis])


def longest_run_middle(success: np.ndarray) -> int | None:
    """The dataset format's single-label yaw: start + (length - 1) // 2 (mod K) of the
    longest run of successes, runs wrapping from yaw K-1 to yaw 0, ties to the smaller
    start; all-success -> run from 0; None when nothing succeeded."""
    k = len(success)
    if not success.any():
        return None
    if success.all():
        return (k - 1) // 2
    best_len, best_start = 0, 0
    for start in range(k):
        if not success[start] or success[start - 1]:
            continue  # not the first yaw of a run
        length = 0
        while success[(start + length) % k]:
            length += 1
        if length > best_len:
            best_len, best_start = length, start
    return (best_start + (best_len - 1) // 2) % k


def scene_record(rng: np.random.Generator, boxes: list[Box], grasps: int, occ_points: int):
    """The npz arrays of one scene (dataset format)."""
    yaws = (np.arange(K_YAWS) * np.pi / K_YAWS).astype(np.float32)
    pos = np.zeros((grasps, 3), np.float32)
    base = np.zeros((grasps, 4), np.float32)
    outcome = np.zeros((grasps, K_YAWS), np.int8)
    ywidth = np.zeros((grasps, K_YAWS), np.float16)
    for g in range(grasps):
        if rng.random() < 0.1:  # the bare table: every trial fails
            point = np.array([*rng.uniform(0.03, 0.27, 2), grid.TABLE_HEIGHT])
            normal, box = np.array([0.0, 0.0, 1.0]), None
        else:
            box = boxes[rng.integers(len(boxes))]
            face = rng.integers(5)  # 0: top, 1-4: sides
            local = rng.uniform(-1, 1, 3) * np.asarray(box.half)
            n_local = np.zeros(3)
            if face == 0:
                local[2], n_local[2] = box.half[2], 1.0
            else:
                ax, sign = (face - 1) // 2, 1.0 if face % 2 else -1.0
                local[ax], n_local[ax] = sign * box.half[ax], sign
            point = np.asarray(box.center) + box.rot @ local
            normal = box.rot @ n_local
        depth = rng.uniform(-0.1 * grid.FINGER_DEPTH, 1.1 * grid.FINGER_DEPTH)
        p = point + depth * normal
        frame = _base_frame(normal)
        pos[g] = p
        base[g] = Rotation.from_matrix(frame).as_quat()
        for k, yaw in enumerate(yaws):
            rot = frame @ Rotation.from_euler("z", float(yaw)).as_matrix()
            if box is None:
                code, width = 2, grid.MAX_OPENING
            else:
                code, width = trial(box, p, rot, depth)
                # the fingers of any grasp can also touch another box
                if code == 0 and any(o is not box and o.sdf(p[None])[0] < 0.01 for o in boxes):
                    code, width = 2, grid.MAX_OPENING
            outcome[g, k], ywidth[g, k] = code, width
    success = outcome == 0
    label = success.any(axis=1).astype(np.uint8)
    quat = np.zeros((grasps, 4), np.float32)
    width = np.full(grasps, grid.MAX_OPENING, np.float16)
    for g in range(grasps):
        mid = longest_run_middle(success[g])
        k = 0 if mid is None else mid
        quat[g] = (Rotation.from_quat(base[g]) * Rotation.from_euler("z", float(yaws[k]))
                   ).as_quat()
        if mid is not None:
            width[g] = ywidth[g, k]
    lo = np.min([np.asarray(b.center) - np.linalg.norm(b.half) for b in boxes], 0) - 0.02
    hi = np.max([np.asarray(b.center) + np.linalg.norm(b.half) for b in boxes], 0) + 0.02
    occ = rng.uniform(lo, hi, size=(occ_points, 3))
    occ_labels = np.zeros(occ_points, bool)
    for b in boxes:
        occ_labels |= b.sdf(occ) < 0
    return {
        "tsdf": analytic_tsdf(boxes).astype(np.float16),
        "occ_points": occ.astype(np.float16), "occ_labels": occ_labels,
        "grasp_pos": pos, "grasp_base_quat": base, "yaws": yaws,
        "yaw_outcome": outcome, "yaw_width": ywidth, "label": label, "quat": quat,
        "width": width,
    }


def write_dataset(out: Path, scenes: int, seed: int = 0, grasps_per_scene: int = 120,
                  occ_points: int = 20000, boxes: tuple[int, int] = (1, 3)) -> Path:
    """Write a synthetic dataset of `scenes` box scenes to `out` (dataset format v1)."""
    out = Path(out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    positives = negatives = positive_trials = 0
    for index in range(scenes):
        rng = np.random.default_rng([seed, index])
        scene_boxes = random_boxes(rng, int(rng.integers(boxes[0], boxes[1] + 1)))
        rec = scene_record(rng, scene_boxes, grasps_per_scene, occ_points)
        sid = f"{seed:06d}-{index:07d}"
        spec = {"scene_id": sid, "scene_kind": "synthetic-boxes", "seed": [seed, index],
                "objects": [{"shape": "box", "center": b.center, "half_extents": b.half,
                             "yaw": b.yaw} for b in scene_boxes]}
        _atomic_write(out / "scenes" / f"{sid}.json", json.dumps(spec, indent=1).encode())
        tmp = out / "scenes" / f".{sid}.tmp.npz"
        np.savez_compressed(tmp, **rec)
        os.replace(tmp, out / "scenes" / f"{sid}.npz")
        positives += int(rec["label"].sum())
        negatives += int((rec["label"] == 0).sum())
        positive_trials += int((rec["yaw_outcome"] == 0).sum())
    manifest = {
        "format": "vgiga-dataset", "format_version": 1, "code_version": "synthetic",
        "scene_kind": "synthetic-boxes", "object_set": "synthetic/boxes", "noise": "none",
        "master_seed": seed, "grasps_per_scene": grasps_per_scene, "yaws": K_YAWS,
        "occ_points": occ_points, "scenes": scenes, "grasp_points": scenes * grasps_per_scene,
        "trials": scenes * grasps_per_scene * K_YAWS, "positives": positives,
        "negatives": negatives, "positive_trials": positive_trials,
        "command": f"vgiga.synthetic.write_dataset(scenes={scenes}, seed={seed})",
        "created": "synthetic", "cleaned": False, "balanced": False,
    }
    _atomic_write(out / "manifest.json", json.dumps(manifest, indent=1).encode())
    return out


# The evaluation side view of GIGA (docs/simulation.md): origin (0.15, 0.15, 0.10), r = 0.6 m,
# theta = pi / 3, phi = -pi / 2.
SIDE_EYE = np.array([0.15, 0.15 - 0.6 * np.sin(np.pi / 3), 0.10 + 0.6 * np.cos(np.pi / 3)])


def side_view_tsdf(boxes: list[Box], eye: np.ndarray = SIDE_EYE) -> np.ndarray:
    """(40, 40, 40) wire-encoded TSDF of the scene seen from one camera at `eye`: the
    signed distance along each voxel's viewing ray to the first surface (sphere-traced
    on the analytic SDF), truncated at 4 voxels; voxels more than the truncation behind
    the surface are unobserved (0), as in a one-view fusion."""
    idx = np.stack(np.meshgrid(*[np.arange(grid.RESOLUTION)] * 3, indexing="ij"), -1)
    p = grid.voxel_centers(idx).reshape(-1, 3)
    ray = p - eye
    dist = np.linalg.norm(ray, axis=1)
    ray /= dist[:, None]
    trunc = 4 * grid.VOXEL_SIZE
    t = np.zeros(len(p))
    # a ray needs tracing only until it hits or passes its voxel by the truncation (the
    # voxel is then free space at full truncation either way)
    active = np.arange(len(p))
    for _ in range(300):
        d = scene_sdf(boxes, eye + t[active, None] * ray[active])
        t[active] += d
        active = active[(d > 1e-4) & (t[active] < dist[active] + trunc)]
        if active.size == 0:
            break
    sdf = t - dist
    observed = sdf > -trunc
    tsdf = np.clip(sdf / trunc, -1.0, 1.0).reshape(idx.shape[:3])
    return grid.encode_tsdf(tsdf, observed.reshape(idx.shape[:3]))


def demo_tsdf() -> np.ndarray:
    """A fixed two-box scene seen from the evaluation side view (wire encoding): the
    built-in input of `verify` and of the detect benchmark."""
    return _demo_tsdf().copy()


@functools.lru_cache(maxsize=1)
def _demo_tsdf() -> np.ndarray:
    return side_view_tsdf([Box((0.12, 0.14, 0.08), (0.025, 0.02, 0.03), 0.3),
                           Box((0.19, 0.17, 0.07), (0.02, 0.045, 0.02), 1.2)])


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
