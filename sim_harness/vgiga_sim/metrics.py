"""Benchmark arithmetic: clutter-removal rates (docs/simulation.md) and grasp-set diversity metrics.

Pure numpy/scipy, no simulator: every function here is checked on hand-made cases.

Frames and units: positions in metres (world frame of `vgiga_proto.grid`), orientations as
unit quaternions (x, y, z, w) of the grasp frame (+z approach, fingers closing along y).
Angles returned in degrees where the name says `_deg`, else radians.

Grasp identity: a parallel-jaw grasp rotated by 180 degrees about its approach axis (+z)
puts the same two fingers on the same two contacts, so every rotation distance here is
the smaller of the distance to R and to R * Rz(pi).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

# Rz(pi) as a quaternion (x, y, z, w).
_FLIP_Z = np.array([0.0, 0.0, 1.0, 0.0])


# --------------------------------------------------------------------------- clutter removal


@dataclass(frozen=True)
class RoundTally:
    """What one clutter-removal round contributes to GSR and DR.

    `objects` is the number of objects present at the start of the round (after settling),
    which is DR's denominator; a round that ends before its first attempt still counts it.
    """

    objects: int
    attempts: int
    successes: int

    def __post_init__(self) -> None:
        if min(self.objects, self.attempts, self.successes) < 0:
            raise ValueError(f"negative count in {self}")
        if self.successes > self.attempts:
            raise ValueError(f"more successes than attempts in {self}")
        if self.successes > self.objects:
            raise ValueError(f"more successes than objects in {self}")


def grasp_success_rate(tallies: Iterable[RoundTally]) -> float:
    """GSR in percent: successful grasps / grasp attempts, pooled over the rounds.

    With no attempt at all (every round ended before its first grasp) GSR is 0, not a
    division by zero (docs/simulation.md, 'Clutter-removal benchmark')."""
    ts = list(tallies)
    attempts = sum(t.attempts for t in ts)
    if attempts == 0:
        return 0.0
    return 100.0 * sum(t.successes for t in ts) / attempts


def declutter_rate(tallies: Iterable[RoundTally]) -> float:
    """DR in percent: successful grasps / objects present at the start of each round, pooled."""
    ts = list(tallies)
    objects = sum(t.objects for t in ts)
    if objects == 0:
        return 0.0
    return 100.0 * sum(t.successes for t in ts) / objects


def mean_std(values: Sequence[float]) -> dict[str, float | list[float]]:
    """{"mean", "std", "val"} with the population std (ddof = 0), as GIGA reports per seed."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        raise ValueError("mean_std of no values")
    return {"mean": float(v.mean()), "std": float(v.std(ddof=0)), "val": v.tolist()}


def seed_summary(per_seed: dict[int, list[RoundTally]]) -> dict[str, object]:
    """GSR and DR per seed, then mean and population std over seeds (seeds in ascending order).

    Returns {"gsr": {"mean", "std", "val"}, "dr": {...}, "seeds": [...], "rounds": n,
    "attempts": n, "successes": n, "objects": n}."""
    if not per_seed:
        raise ValueError("seed_summary needs at least one seed")
    seeds = sorted(per_seed)
    gsr = [grasp_success_rate(per_seed[s]) for s in seeds]
    dr = [declutter_rate(per_seed[s]) for s in seeds]
    everything = [t for s in seeds for t in per_seed[s]]
    return {
        "gsr": mean_std(gsr),
        "dr": mean_std(dr),
        "seeds": seeds,
        "rounds": len(everything),
        "attempts": sum(t.attempts for t in everything),
        "successes": sum(t.successes for t in everything),
        "objects": sum(t.objects for t in everything),
    }


class ConsecutiveFailures:
    """The round-ending rule of docs/simulation.md: stop after `limit` failed attempts in a row."""

    def __init__(self, limit: int = 2) -> None:
        if limit < 1:
            raise ValueError(f"consecutive-failure limit must be >= 1, got {limit}")
        self.limit = limit
        self.count = 0

    def record(self, success: bool) -> None:
        self.count = 0 if success else self.count + 1

    @property
    def exhausted(self) -> bool:
        return self.count >= self.limit


# --------------------------------------------------------------------------- grasp distances


def _as_quats(q: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    norms = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(norms < 1e-9):
        raise ValueError("zero-length quaternion")
    return q / norms


def flipped(quats: np.ndarray) -> np.ndarray:
    """The same grasps rotated by pi about their own approach axis: q * Rz(pi)."""
    q = _as_quats(quats)
    return (Rotation.from_quat(q) * Rotation.from_quat(_FLIP_Z)).as_quat()


def rotation_distance(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Pairwise flip-symmetric rotation angle (rad), shape (len(qa), len(qb)).

    angle(Ra, Rb) = 2 arccos |qa . qb|; the flip-symmetric distance is the smaller of
    angle(Ra, Rb) and angle(Ra, Rb Rz(pi))."""
    a = _as_quats(qa)
    b = _as_quats(qb)
    dot = np.maximum(np.abs(a @ b.T), np.abs(a @ flipped(b).T))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def position_distance(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Pairwise Euclidean distance (m), shape (len(pa), len(pb))."""
    a = np.asarray(pa, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(pb, dtype=np.float64).reshape(-1, 3)
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)


def matches(
    pos_a: np.ndarray, quat_a: np.ndarray, pos_b: np.ndarray, quat_b: np.ndarray,
    max_dist: float, max_angle_deg: float,
) -> np.ndarray:
    """Boolean (len(a), len(b)): grasp a_i is within `max_dist` m and `max_angle_deg`
    (flip-symmetric) of grasp b_j."""
    if len(pos_a) == 0 or len(pos_b) == 0:
        return np.zeros((len(pos_a), len(pos_b)), dtype=bool)
    close = position_distance(pos_a, pos_b) <= max_dist
    aligned = rotation_distance(quat_a, quat_b) <= np.deg2rad(max_angle_deg) + 1e-9
    return close & aligned


# --------------------------------------------------------------------------- diversity


def coverage(
    gt_pos: np.ndarray, gt_quat: np.ndarray, pred_pos: np.ndarray, pred_quat: np.ndarray,
    max_dist: float = 0.02, max_angle_deg: float = 30.0,
) -> float:
    """Fraction of ground-truth successful grasps that have a returned grasp within
    `max_dist` m and `max_angle_deg` degrees (a 180-degree flip about the approach axis is
    the same grasp). 0 when there is no ground truth to cover."""
    if len(gt_pos) == 0:
        return 0.0
    return float(matches(gt_pos, gt_quat, pred_pos, pred_quat, max_dist, max_angle_deg)
                 .any(axis=1).mean())


def pose_nms(
    pos: np.ndarray, quat: np.ndarray, quality: np.ndarray,
    max_dist: float = 0.03, max_angle_deg: float = 30.0,
) -> list[int]:
    """Greedy non-maximum suppression on grasp poses.

    Visits grasps by descending quality (ties: lower index first) and keeps one unless a
    kept grasp lies within `max_dist` m and `max_angle_deg` (flip-symmetric). Returns the
    kept indices, best first; their number is the count of distinct grasps."""
    n = len(pos)
    if n == 0:
        return []
    order = np.argsort(-np.asarray(quality, dtype=np.float64), kind="stable")
    near = matches(pos, quat, pos, quat, max_dist, max_angle_deg)
    kept: list[int] = []
    suppressed = np.zeros(n, dtype=bool)
    for i in order:
        if suppressed[i]:
            continue
        kept.append(int(i))
        suppressed |= near[i]
    return kept


def rotation_spread_deg(quats: np.ndarray) -> float:
    """Mean pairwise flip-symmetric rotation angle (degrees) of a set of grasp orientations,
    e.g. the latent samples at one grasp centre; 0 for fewer than two."""
    q = _as_quats(quats)
    if len(q) < 2:
        return 0.0
    d = rotation_distance(q, q)
    iu = np.triu_indices(len(q), k=1)
    return float(np.rad2deg(d[iu].mean()))


def spread_at_centres(centres: np.ndarray, quats: np.ndarray) -> dict[str, float]:
    """Rotation spread of the samples that share a grasp centre (voxel index).

    Returns {"mean_deg": mean over centres with >= 2 samples, "max_deg", "centres": how
    many such centres, "samples_per_centre": mean count there}; zeros when no centre has
    two samples (a deterministic model)."""
    c = np.asarray(centres, dtype=np.int64).reshape(-1, 3)
    q = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    if len(c) == 0:
        return {"mean_deg": 0.0, "max_deg": 0.0, "centres": 0, "samples_per_centre": 0.0}
    keys, inverse, counts = np.unique(c, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    spreads = [rotation_spread_deg(q[inverse == k]) for k in range(len(keys)) if counts[k] >= 2]
    if not spreads:
        return {"mean_deg": 0.0, "max_deg": 0.0, "centres": 0, "samples_per_centre": 0.0}
    return {
        "mean_deg": float(np.mean(spreads)),
        "max_deg": float(np.max(spreads)),
        "centres": len(spreads),
        "samples_per_centre": float(counts[counts >= 2].mean()),
    }


def success_coverage_curve(
    gt_pos: np.ndarray, gt_quat: np.ndarray, pred_pos: np.ndarray, pred_quat: np.ndarray,
    pred_success: np.ndarray, max_dist: float = 0.02, max_angle_deg: float = 30.0,
) -> dict[str, list[float]]:
    """Coverage and simulated success rate of the top-k returned grasps for k = 1..K.

    Predictions must be ranked best first. The curve (coverage on x, success on y) is the
    grasp-set analogue of a precision-recall curve: taking more samples covers more of
    the ground truth at some cost in success rate."""
    k_max = len(pred_pos)
    succ = np.asarray(pred_success, dtype=np.float64).reshape(-1)
    if len(succ) != k_max:
        raise ValueError(f"{len(succ)} outcomes for {k_max} grasps")
    if k_max == 0:
        return {"k": [], "coverage": [], "success": []}
    if len(gt_pos) == 0:
        cov = np.zeros(k_max)
    else:
        m = matches(gt_pos, gt_quat, pred_pos, pred_quat, max_dist, max_angle_deg)
        # A ground-truth grasp is first covered by the best-ranked prediction matching it.
        first = np.where(m.any(axis=1), m.argmax(axis=1), k_max)
        cov = np.array([(first < k).mean() for k in range(1, k_max + 1)])
    prec = np.cumsum(succ) / np.arange(1, k_max + 1)
    return {"k": list(range(1, k_max + 1)), "coverage": cov.tolist(), "success": prec.tolist()}
