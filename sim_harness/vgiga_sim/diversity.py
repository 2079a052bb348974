"""Grasp diversity, measured against ground truth from dense sampling in the simulator.

On a fixed set of test scenes (seeded, the same for every model):
1. ground truth: grasp points sampled exactly as data generation does (6 random views,
   the 120^3 cloud, a depth along the normal), every distinct yaw tried from the scene's
   snapshot (remove=False, allow_contact=False); every successful (point, yaw) is a
   ground-truth successful grasp. Cached under `out/gt/` so reruns and other models
   reuse it.
2. the model: one detect request per scene on the single noisy side view; each returned
   grasp is executed from the same snapshot (allow_contact=True, as in evaluation).
3. per model, averaged over scenes: coverage (fraction of ground-truth grasps with a
   returned grasp within 2 cm and 30 degrees, the 180-degree flip about the approach axis
   counting as the same grasp), precision (simulated success rate of the top-k returned
   grasps), distinct grasps after pose NMS (3 cm, 30 degrees), the rotation spread of the
   samples that share a grasp centre, and the success-coverage curve over k.
4. a temperature sweep: the same at each sampling temperature, for the diversity/quality
   trade-off plot.

Frames and units: world frame of `vgiga_proto.grid` (metres, quaternions x, y, z, w).
"""

from __future__ import annotations

import hashlib
import io
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from vgiga_client import Client
from vgiga_sim import camera, datagen, metrics, report, tsdf
from vgiga_sim.evaluate import (
    RETRYABLE,
    EvaluationError,
    ModelRef,
    RunSettings,
    check_options,
    check_scenes,
    derive_seed,
    resolve_models,
    retry_call,
)
from vgiga_sim.files import atomic_write
from vgiga_sim.gripper import Outcome
from vgiga_sim.scenes import generate_scene
from vgiga_sim.transform import Transform
from vgiga_sim.world import World


@dataclass
class DiversityConfig(RunSettings):
    """A diversity run; saved in `out/diversity.json`. `temperature` (None = the server's
    default) is the main measurement; `temperatures` lists the sweep (may be empty).
    Distances in metres, angles in degrees."""

    scenes: int = 5
    scene_seed: int = 1000
    # detect seed of scene i: derive_seed(scene seed, i, 13) + DETECT_SEED_STEP * detect_seed
    # (0: the seeds of the published figures); others measure the spread over seeds
    detect_seed: int = 0
    gt_points: int = 240
    max_grasps: int = 64
    temperatures: list[float] = field(default_factory=lambda: [0.0, 0.5, 1.0, 1.5, 2.0])
    top_k: int = 5
    cover_dist: float = 0.02
    cover_angle_deg: float = 30.0
    nms_dist: float = 0.03
    nms_angle_deg: float = 30.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("scenes", "gt_points", "max_grasps", "top_k"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.scene_seed < 0:
            raise ValueError(f"scene_seed must be >= 0, got {self.scene_seed}")
        if self.detect_seed < 0:
            raise ValueError(f"detect_seed must be >= 0, got {self.detect_seed}")
        if any(t < 0 for t in self.temperatures):
            raise ValueError(f"temperatures must be >= 0, got {self.temperatures}")


@dataclass(frozen=True)
class GroundTruth:
    """Successful grasps of one scene: positions (N, 3) m and orientations (N, 4)."""

    positions: np.ndarray
    quats: np.ndarray
    points_tried: int


def ground_truth(scene: datagen.PreparedScene, rng: np.random.Generator, points: int
                 ) -> GroundTruth:
    """Dense ground truth with the data-generation machinery: `points` grasp points from
    the 6-view cloud, every distinct yaw of each tried; keep every success."""
    intr = camera.CameraIntrinsic()
    views = camera.datagen_views(rng, datagen.SAMPLING_VIEWS)
    scene.world.restore_state(scene.state_id)
    volumes, _ = tsdf.observe(scene.world.client, views, resolutions=(tsdf.CLOUD_RESOLUTION,),
                              intr=intr)
    cloud = volumes[0].get_cloud()
    try:
        positions, base_quats = datagen.sample_grasp_points(cloud, rng, points)
    except ValueError:  # nothing graspable in view: a scene without ground truth
        return GroundTruth(np.zeros((0, 3)), np.zeros((0, 4)), 0)
    pos, quats = [], []
    for p, q in zip(positions, base_quats, strict=True):
        sweep = datagen.label_grasp_point(scene, p, q)
        for k in np.flatnonzero(sweep.outcomes == Outcome.SUCCESS):
            rot = Rotation.from_quat(q) * Rotation.from_rotvec([0.0, 0.0, datagen.YAWS[k]])
            pos.append(p)
            quats.append(rot.as_quat())
    return GroundTruth(np.asarray(pos, dtype=np.float64).reshape(-1, 3),
                       np.asarray(quats, dtype=np.float64).reshape(-1, 4), points)


def simulate(scene: datagen.PreparedScene, positions: np.ndarray, quats: np.ndarray
             ) -> np.ndarray:
    """Success (bool per grasp) of each grasp executed alone from the scene's snapshot,
    as evaluation executes them (allow_contact=True), nothing removed."""
    ok = np.zeros(len(positions), dtype=bool)
    for i, (p, q) in enumerate(zip(positions, quats, strict=True)):
        scene.world.restore_state(scene.state_id)
        ok[i] = scene.gripper.execute(Transform.from_pose(p, q), allow_contact=True).success
    scene.world.restore_state(scene.state_id)
    return ok


def _grasp_arrays(grasps: list[Any]) -> dict[str, np.ndarray]:
    return {
        "positions": np.array([g.position for g in grasps], dtype=np.float64).reshape(-1, 3),
        "quats": np.array([g.orientation for g in grasps], dtype=np.float64).reshape(-1, 4),
        "quality": np.array([g.quality for g in grasps], dtype=np.float64),
        "centres": np.array([g.center for g in grasps], dtype=np.int64).reshape(-1, 3),
    }


def measure(cfg: DiversityConfig, gt: GroundTruth, g: dict[str, np.ndarray],
            success: np.ndarray, with_curve: bool) -> dict[str, Any]:
    """Metrics of one returned grasp set (ranked best first) against one scene's truth.
    `success` holds the simulated outcome of the first len(success) grasps."""
    n = len(g["positions"])
    k = min(cfg.top_k, n)
    m: dict[str, Any] = {
        "gt": len(gt.positions),
        "returned": n,
        "coverage": metrics.coverage(gt.positions, gt.quats, g["positions"], g["quats"],
                                     cfg.cover_dist, cfg.cover_angle_deg),
        "precision": float(success[:k].mean()) if k else 0.0,
        "distinct": len(metrics.pose_nms(g["positions"], g["quats"], g["quality"],
                                         cfg.nms_dist, cfg.nms_angle_deg)),
        "spread_deg": metrics.spread_at_centres(g["centres"], g["quats"])["mean_deg"],
    }
    if with_curve:
        m["curve"] = metrics.success_coverage_curve(
            gt.positions, gt.quats, g["positions"], g["quats"], success,
            cfg.cover_dist, cfg.cover_angle_deg)
    return m


def _mean_curve(curves: list[dict[str, list[float]]]) -> dict[str, list[float]]:
    """Average the per-scene curves at each k over the scenes that returned >= k grasps."""
    k_max = max((len(c["k"]) for c in curves), default=0)
    out: dict[str, list[float]] = {"k": [], "coverage": [], "success": []}
    for k in range(1, k_max + 1):
        having = [c for c in curves if len(c["k"]) >= k]
        out["k"].append(k)
        out["coverage"].append(float(np.mean([c["coverage"][k - 1] for c in having])))
        out["success"].append(float(np.mean([c["success"][k - 1] for c in having])))
    return out


def _aggregate(per_scene: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over scenes; coverage (and the curve) only over the scenes that have ground
    truth to cover, since a scene without any says nothing about coverage."""
    keys = ("returned", "precision", "distinct", "spread_deg")
    agg: dict[str, Any] = {k: float(np.mean([m[k] for m in per_scene])) for k in keys}
    covered = [m for m in per_scene if m["gt"] > 0]
    agg["coverage"] = float(np.mean([m["coverage"] for m in covered])) if covered else 0.0
    agg["coverage_scenes"] = len(covered)
    if all("curve" in m for m in per_scene):
        agg["curve"] = _mean_curve([m["curve"] for m in covered or per_scene])
    return agg


def _load_or_make_gt(cfg: DiversityConfig, out: Path, index: int, seed: int, object_set: str,
                     scene: datagen.PreparedScene) -> GroundTruth:
    """The scene's ground truth from out/gt/ if an earlier run made it, else made now. The
    file name holds everything the scene and its sampling depend on."""
    key = hashlib.sha256(json.dumps(
        [cfg.scene, object_set, cfg.num_objects, seed, cfg.gt_points]).encode()).hexdigest()
    path = out / "gt" / f"{cfg.scene}-{seed}-{cfg.gt_points}-{key[:12]}.npz"
    if path.exists():
        with np.load(path) as z:
            return GroundTruth(z["positions"], z["quats"], int(z["points_tried"]))
    gt = ground_truth(scene, np.random.default_rng(derive_seed(seed, index, 11)), cfg.gt_points)
    buf = io.BytesIO()
    np.savez_compressed(buf, positions=gt.positions, quats=gt.quats,
                        points_tried=gt.points_tried)
    atomic_write(path, buf.getvalue())
    return gt


# Config keys that say how a run reached the server, not what it measured: a run in the
# same folder that differs only in these (and in its models) adds to the results there.
NOT_PROTOCOL = frozenset({"models", "server", "transport", "progress", "out",
                          "retry_budget_s", "retry_initial_s", "retry_max_s",
                          "request_timeout_s"})


def _earlier_results(cfg: DiversityConfig, out: Path) -> dict[str, Any] | None:
    """The folder's diversity.json when it was measured the same way (its models are then
    kept beside this run's); EvaluationError when it was measured another way."""
    path = out / "diversity.json"
    if not path.is_file():
        return None
    prev = json.loads(path.read_text())
    now = {k: v for k, v in cfg.to_dict().items() if k not in NOT_PROTOCOL}
    was = {k: v for k, v in prev.get("config", {}).items() if k not in NOT_PROTOCOL}
    changed = [f"{k}: was {was.get(k)!r}, now {now.get(k)!r}" for k in sorted(set(now) | set(was))
               if was.get(k) != now.get(k)]
    if changed:
        raise EvaluationError(f"{out} holds diversity results measured another way "
                              f"({'; '.join(changed)}); use another --out or the same settings")
    return prev


def run_diversity(config: DiversityConfig | dict[str, Any]) -> dict[str, Any]:
    """Run the diversity measurement; write and return `out/diversity.json`'s content and
    rebuild `out/report.md`. Models measured earlier in the same folder, the same way,
    stay in it beside this run's (a model measured again is replaced)."""
    cfg = config if isinstance(config, DiversityConfig) else DiversityConfig.from_dict(config)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    earlier = _earlier_results(cfg, out)
    object_set = check_scenes(cfg)
    models = resolve_models(cfg)
    temps = [cfg.temperature, *[t for t in cfg.temperatures if t != cfg.temperature]]
    options = {k: getattr(cfg, k) for k in ("num_samples", "min_quality")
               if getattr(cfg, k) is not None}
    check_options(cfg, models, [{**options, "max_grasps": cfg.max_grasps,
                                 **({} if t is None else {"temperature": t})} for t in temps])
    intr, side = camera.CameraIntrinsic(), camera.eval_side_view()
    per_scene: dict[str, dict[Any, list[dict[str, Any]]]] = {m.label: {} for m in models}
    scenes, gt_total = [], 0
    bar = tqdm(total=cfg.scenes * len(models) * len(temps), unit="request",
               desc="diversity", disable=not cfg.progress, file=sys.stderr)
    with World(0) as world, Client(cfg.server, transport=cfg.transport,
                                   timeout=cfg.request_timeout_s) as client:
        for index in range(cfg.scenes):
            seed = derive_seed(cfg.scene_seed, index, 10)
            spec = generate_scene(world, cfg.scene, cfg.num_objects, seed, cfg.object_set)
            if not spec.objects:
                scenes.append({"seed": seed, "objects": 0, "skipped": "no object stayed "
                               "in the workspace"})
                bar.update(len(models) * len(temps))
                continue
            scene = datagen.prepare_scene(world)
            try:
                gt = _load_or_make_gt(cfg, out, index, seed, object_set, scene)
                gt_total += len(gt.positions)
                world.restore_state(scene.state_id)
                volumes, _ = tsdf.observe(world.client, [side], noise=cfg.noise, intr=intr,
                                          rng=np.random.default_rng(derive_seed(seed, index, 12)))
                volume = volumes[0].get_grid()
                scenes.append({"seed": seed, "objects": len(spec.objects),
                               "gt": len(gt.positions), "gt_points": gt.points_tried})
                for model in models:
                    for t in temps:
                        extra = dict(options) if t is None else {**options, "temperature": t}
                        resp = _detect(cfg, client, model, volume, detect_seed(cfg, seed, index),
                                       extra)
                        g = _grasp_arrays(list(resp.grasps))
                        main = t == cfg.temperature
                        upto = len(g["positions"]) if main else min(cfg.top_k, len(g["positions"]))
                        success = simulate(scene, g["positions"][:upto], g["quats"][:upto])
                        key = "main" if main else t
                        per_scene[model.label].setdefault(key, []).append(
                            measure(cfg, gt, g, success, with_curve=main))
                        bar.update(1)
            finally:
                scene.release()
    bar.close()
    if not any("skipped" not in sc for sc in scenes):
        raise EvaluationError(f"none of the {cfg.scenes} diversity scenes kept an object")
    result: dict[str, Any] = {
        "config": cfg.to_dict(), "scenes": scenes, "gt_total": gt_total,
        "models": {label: {**_aggregate(d["main"]), "per_scene": d["main"]}
                   for label, d in per_scene.items()},
        "sweep": {},
    }
    for label, d in per_scene.items():
        points = []
        for t in cfg.temperatures:
            key = "main" if t == cfg.temperature else t
            agg = _aggregate(d[key])
            agg.pop("curve", None)
            points.append({"temperature": t, **agg})
        if points:
            result["sweep"][label] = points
    if earlier is not None:
        for key in ("models", "sweep"):
            kept = {k: v for k, v in earlier.get(key, {}).items() if k not in result[key]}
            result[key] = {**kept, **result[key]}
    atomic_write(out / "diversity.json", json.dumps(result, indent=2))
    report.write_report(out)
    return result


DETECT_SEED_STEP = 7919


def detect_seed(cfg: DiversityConfig, scene_seed: int, index: int) -> int:
    """The seed of the detect requests on scene `index` (seed `scene_seed`)."""
    return derive_seed(scene_seed, index, 13) + DETECT_SEED_STEP * cfg.detect_seed


def _detect(cfg: DiversityConfig, client: Client, model: ModelRef, volume: np.ndarray,
            seed: int, options: dict[str, Any]) -> Any:
    return retry_call(
        lambda: client.detect(volume, model=model.name, version=model.version, seed=seed,
                              max_grasps=cfg.max_grasps, **options),
        initial_s=cfg.retry_initial_s, max_s=cfg.retry_max_s, budget_s=cfg.retry_budget_s,
        retryable=RETRYABLE)


def format_diversity(result: dict[str, Any]) -> str:
    """One line per model: coverage, precision, distinct grasps, spread."""
    k = result["config"]["top_k"]
    return "\n".join(
        f"{label}: coverage {m['coverage']:.3f}, precision@{k} {m['precision']:.3f}, "
        f"distinct {m['distinct']:.1f} of {m['returned']:.1f}, spread {m['spread_deg']:.1f}°"
        for label, m in result["models"].items())
