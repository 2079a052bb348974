"""Self-supervised grasp labels for one scene (docs/simulation.md, 'Grasp labels'), with
every yaw of every grasp point kept (multi-label) beside VGN/GIGA's single label.

What a scene record holds and why is `docs/dataset_format.md`; this module makes one
record from (config, scene index) alone, so any worker on any machine makes the same
bytes. The parallel runner is `vgiga_sim.datagen_runner`.

Reusable pieces (the benchmark's dense ground truth uses them):
- `prepare_scene(world, spec)` rebuilds a scene from its spec and snapshots it;
- `sampling_cloud(world, rng)` renders and fuses the 6 random views into the cropped
  120^3 point cloud with normals, and `sample_grasp_points(cloud, rng, n)` draws grasp
  points (position + base rotation) from it, as VGN/GIGA do;
- `label_grasp_point(scene, position, base_rotation)` tries every yaw at one grasp point
  from the snapshot and returns each yaw's outcome and width; the result depends only on
  the scene and the grasp, not on the trials run before (see `restore`);
- `single_label(outcomes, widths)` reduces a yaw sweep to VGN/GIGA's one label.

Frames and units: world frame of `vgiga_proto.grid` (metres, radians, quaternions x, y,
z, w). Grasp frame: +z approach, fingers closing along y; a grasp point's base rotation
has z = -normal, and yaw k is `base * Rz(k * pi / K)`.
"""

from __future__ import annotations

import io
import os
import resource
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from vgiga_proto import grid
from vgiga_sim import camera, noise, occupancy, tsdf
from vgiga_sim.gripper import MAX_OPENING, Gripper, Outcome
from vgiga_sim.scenes import SceneSpec, build_scene, generate_scene, get_scene_kind, object_meshes
from vgiga_sim.transform import Transform
from vgiga_sim.world import World

FORMAT_VERSION = 1
YAW_COUNT = 6
# Distinct yaws for a two-finger hand that is symmetric under a half turn: [0, pi).
YAWS = np.arange(YAW_COUNT) * np.pi / YAW_COUNT
GRASPS_PER_SCENE = 120
OCC_POINTS = 20_000
SAMPLING_VIEWS = 6
OBJECT_COUNT_LAMBDA = 4  # object count = Poisson(4) + 1 (docs/simulation.md)
NORMAL_Z_MIN = -0.1  # grasp points on surfaces facing down are skipped (docs/simulation.md)
# Palm offset along the normal: 5 mm inside to 5.5 cm outside the surface (docs/simulation.md).
DEPTH_RANGE = (-0.1 * grid.FINGER_DEPTH, 1.1 * grid.FINGER_DEPTH)
# A scene whose cropped cloud is empty (everything fell off), or that drew an object
# whose mesh cannot be labelled (pybullet_data's random_urdfs/168 has NaN vertices), is
# redrawn from the next attempt's seed; after this many the scene index is reported.
MAX_SCENE_ATTEMPTS = 20
NOISE_KINDS = ("none", *noise.NOISE_MODELS)


class SceneGenerationError(RuntimeError):
    """A scene index cannot produce a record (e.g. every attempt left an empty scene)."""


@dataclass(frozen=True)
class GenerateConfig:
    """What defines a dataset; every scene record is a function of this and its index.

    scene_kind: registered kind (`pile`, `packed`); object_set: registered set name or
    folder path (None: the kind's train set); noise: depth noise of the stored side-view
    TSDF (`dex`, `trans`, `norm` or `none`).
    """

    scene_kind: str = "pile"
    object_set: str | None = None
    master_seed: int = 0
    num_scenes: int = 1
    grasps_per_scene: int = GRASPS_PER_SCENE
    noise: str = "dex"
    occ_points: int = OCC_POINTS
    sampling_views: int = SAMPLING_VIEWS
    view: str = "side"  # the stored observation: camera.VIEW_KINDS

    def resolved(self) -> GenerateConfig:
        """A copy with the object set filled in and every field checked."""
        kind = get_scene_kind(self.scene_kind)  # KeyError lists the known kinds
        if self.noise not in NOISE_KINDS:
            raise ValueError(f"unknown noise {self.noise!r}; known: {', '.join(NOISE_KINDS)}")
        if self.view not in camera.VIEW_KINDS:
            raise ValueError(f"unknown view {self.view!r}; known: {', '.join(camera.VIEW_KINDS)}")
        for name in ("num_scenes", "grasps_per_scene", "occ_points", "sampling_views"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.master_seed < 0:
            raise ValueError(f"master seed must be >= 0, got {self.master_seed}")
        object_set = kind.object_set(self.object_set, kind.default_train_set)
        return GenerateConfig(self.scene_kind, object_set, self.master_seed, self.num_scenes,
                              self.grasps_per_scene, self.noise, self.occ_points,
                              self.sampling_views, self.view)


def scene_id(master_seed: int, index: int) -> str:
    """File stem of scene `index`; independent of how many workers made it."""
    return f"{master_seed:06d}-{index:07d}"


@dataclass(frozen=True)
class SceneSeeds:
    """Independent RNG streams of one scene attempt, all from SeedSequence([master, index,
    attempt]): changing the grasp count does not change the TSDF noise, and so on."""

    world_seed: int  # seeds World.rng, which the scene recipe draws from
    count: np.random.Generator  # object count
    views: np.random.Generator  # grasp-sampling camera poses
    noise: np.random.Generator  # depth noise of the stored side view (docs/simulation.md)
    grasps: np.random.Generator  # grasp point sampling
    occupancy: np.random.Generator  # occupancy sample points
    observe: np.random.Generator  # the stored observation's camera poses (`view`)

    @classmethod
    def derive(cls, master_seed: int, index: int, attempt: int) -> SceneSeeds:
        ss = np.random.SeedSequence([master_seed, index, attempt])
        world_seed = int(ss.generate_state(1, np.uint32)[0])
        streams = [np.random.default_rng(s) for s in ss.spawn(5)]
        # Spawned after the first five, so adding it changed none of their streams.
        streams.append(np.random.default_rng(ss.spawn(1)[0]))
        return cls(world_seed, *streams)


# -- grasp points ---------------------------------------------------------------------
def grasp_base_rotation(normal: np.ndarray) -> Rotation:
    """Base grasp rotation at a surface point with outward unit `normal` (world): z axis =
    -normal (approach into the surface), x from world x (world y when z is parallel to
    it), y = z cross x; axes normalised explicitly (docs/simulation.md, 'Grasp labels')."""
    z = -np.asarray(normal, dtype=np.float64)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0])
    if abs(abs(z @ ref) - 1.0) < 1e-4:
        ref = np.array([0.0, 1.0, 0.0])
    y = np.cross(z, ref)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return Rotation.from_matrix(np.column_stack([x, y, z]))


def sampling_cloud(world: World, rng: np.random.Generator, views: int = SAMPLING_VIEWS
                   ) -> tuple[tsdf.PointCloud, list[Transform]]:
    """The grasp-sampling point cloud of the scene in `world` (simulation.md): `views`
    random data-generation cameras (noise-free) fused into a 120^3 TSDF, its zero-crossing
    points with outward normals, cropped to the valid volume. Returns (cloud, the cameras'
    T_cam_world). The hand must be out of view (a `PreparedScene` parks it)."""
    extrinsics = camera.datagen_views(rng, views)
    volumes, _ = tsdf.observe(world.client, extrinsics, resolutions=(tsdf.CLOUD_RESOLUTION,))
    return volumes[0].get_cloud(), extrinsics


def sample_grasp_points(cloud: tsdf.PointCloud, rng: np.random.Generator, n: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Draw `n` grasp points from a cloud with outward normals (docs/simulation.md, 'Grasp labels').

    Each: a uniformly chosen point whose normal has z > -0.1, moved by a depth
    ~ U(-0.005, 0.055) m along its normal. Returns (positions (n, 3) m, base quaternions
    (n, 4) x, y, z, w). Raises ValueError if no point qualifies.
    """
    normals = np.asarray(cloud.normals, dtype=np.float64)
    norm = np.linalg.norm(normals, axis=1)
    ok = np.flatnonzero((normals[:, 2] > NORMAL_Z_MIN * norm) & (norm > 0))
    if len(ok) == 0:
        raise ValueError("no cloud point has a usable normal (z > -0.1); cannot sample grasps")
    positions = np.empty((n, 3))
    quats = np.empty((n, 4))
    for g in range(n):
        i = ok[rng.integers(len(ok))]
        unit = normals[i] / norm[i]
        depth = rng.uniform(*DEPTH_RANGE)
        positions[g] = np.asarray(cloud.points[i], dtype=np.float64) + depth * unit
        quats[g] = grasp_base_rotation(unit).as_quat()
    return positions, quats


# -- yaw sweep ------------------------------------------------------------------------
@dataclass
class TrialTimes:
    """Wall time (s) of grasp trials, split by how they ended."""

    early: list[float] = field(default_factory=list)  # failed on contact before closing
    full: list[float] = field(default_factory=list)  # closed and lifted

    def add(self, outcome: Outcome, seconds: float) -> None:
        early = outcome in (Outcome.COLLISION_PREGRASP, Outcome.COLLISION_APPROACH)
        (self.early if early else self.full).append(seconds)


@dataclass
class PreparedScene:
    """A scene built in `world` with its hand, snapshotted so that every trial starts from
    the same state. Make with `prepare_scene`; free with `release()`."""

    world: World
    gripper: Gripper
    state_id: int
    times: TrialTimes = field(default_factory=TrialTimes)

    def release(self) -> None:
        self.world.remove_state(self.state_id)


def prepare_scene(world: World, spec: SceneSpec | None = None) -> PreparedScene:
    """Snapshot the scene `world` holds, or first rebuild `spec` in it (no physics)."""
    if spec is not None:
        build_scene(world, spec)
    gripper = Gripper(world)  # before saving: restoring needs the same bodies
    return PreparedScene(world, gripper, world.save_state())


# Far apart and far from everything: no two bodies' boxes overlap there.
_FLUSH_SPACING = 10.0  # m


def restore(scene: PreparedScene) -> None:
    """Put `scene` back into its snapshot, with no memory of earlier trials.

    PyBullet's restoreState restores poses, velocities and joints but keeps the contact
    manifolds (with their warm-start impulses) of the last trial, which made a trial's
    close-and-lift depend on the trials before it. Moving every body apart and running
    collision detection drops all manifolds; the restore then puts the bodies back. So a
    grasp point's labels depend only on the scene and the grasp, in any order."""
    c = scene.world.client
    for i, body in enumerate([*scene.world.objects, scene.gripper.body]):
        c.resetBasePositionAndOrientation(body, [0.0, _FLUSH_SPACING * (i + 1), 100.0],
                                          [0.0, 0.0, 0.0, 1.0])
    c.performCollisionDetection()
    scene.world.restore_state(scene.state_id)


@dataclass(frozen=True)
class YawSweep:
    """Outcomes (K,) int8 (`gripper.Outcome` values) and widths (K,) m of the yaws
    `YAWS` at one grasp point; width is the measured opening, 0.08 where failed."""

    outcomes: np.ndarray
    widths: np.ndarray


def label_grasp_point(scene: PreparedScene, position: np.ndarray,
                      base_rotation: Rotation | np.ndarray, yaws: np.ndarray = YAWS
                      ) -> YawSweep:
    """Try every yaw at one grasp point, each from the scene's snapshot, as data
    generation does (remove=False, allow_contact=False; docs/simulation.md).

    position: TCP (m, world); base_rotation: Rotation or quaternion (x, y, z, w) at yaw 0.
    """
    base = (base_rotation if isinstance(base_rotation, Rotation)
            else Rotation.from_quat(np.asarray(base_rotation, dtype=np.float64)))
    position = np.asarray(position, dtype=np.float64)
    outcomes = np.empty(len(yaws), dtype=np.int8)
    widths = np.empty(len(yaws), dtype=np.float64)
    for k, yaw in enumerate(yaws):
        restore(scene)
        t0 = time.perf_counter()
        result = scene.gripper.execute(Transform(base * Rotation.from_rotvec([0, 0, yaw]),
                                                 position))
        scene.times.add(result.reason, time.perf_counter() - t0)
        outcomes[k] = int(result.reason)
        widths[k] = result.width
    return YawSweep(outcomes, widths)


def single_label(outcomes: np.ndarray, widths: np.ndarray) -> tuple[int, int, float]:
    """VGN/GIGA's one label of a yaw sweep: (label, yaw index, width).

    label = 1 if any yaw succeeded; the yaw is the middle (lower middle for even lengths)
    of the longest run of successes, runs wrapping around the half-circle (yaw K-1 is
    next to yaw 0, the same grasp turned by pi); ties go to the run that starts first.
    When every yaw succeeds the run is taken to start at yaw 0. No success: (0, 0, 0.08).
    """
    ok = np.asarray(outcomes) == Outcome.SUCCESS
    K = len(ok)
    if not ok.any():
        return 0, 0, MAX_OPENING
    if ok.all():
        k = (K - 1) // 2
        return 1, k, float(widths[k])
    best_start, best_len = 0, 0
    for start in range(K):
        if not ok[start] or ok[start - 1]:  # a run starts after a failure (wrapping)
            continue
        length = 0
        while ok[(start + length) % K]:
            length += 1
        if length > best_len:
            best_start, best_len = start, length
    k = (best_start + (best_len - 1) // 2) % K
    return 1, k, float(widths[k])


# -- one scene ------------------------------------------------------------------------
def _yaw_quats(base_quats: np.ndarray, k: np.ndarray) -> np.ndarray:
    rot = Rotation.from_quat(base_quats) * Rotation.from_rotvec(
        np.outer(YAWS[k], [0.0, 0.0, 1.0]))
    return rot.as_quat()


def _current_rss() -> int:
    """Resident memory of this process now (bytes; Linux /proc, else the peak)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _has_broken_mesh(world: World) -> bool:
    for mesh in object_meshes(world):
        try:
            occupancy.check_mesh(mesh.mesh_file)
        except occupancy.MeshError:
            return True
    return False


@dataclass
class SceneResult:
    """One finished scene: its spec, its record (np.savez_compressed bytes), label counts
    for the manifest, and timings (wall s; `cpu_s` CPU s of the worker) and memory
    (bytes) for benchmarks."""

    index: int
    scene_id: str
    spec_json: str
    npz: bytes
    counts: dict[str, int]
    stats: dict[str, Any]


class SceneMaker:
    """Makes scene records in one long-lived World (reset per scene, never reconnected,
    so memory stays flat). One per worker process."""

    def __init__(self, config: GenerateConfig) -> None:
        self.config = config.resolved()
        self.world = World()

    def close(self) -> None:
        self.world.close()

    def make(self, index: int) -> SceneResult:
        """Make the record of scene `index` (deterministic in config and index)."""
        cfg = self.config
        if not 0 <= index < cfg.num_scenes:
            raise ValueError(f"scene index {index} outside 0..{cfg.num_scenes - 1}")
        t_start, cpu_start = time.perf_counter(), time.process_time()
        for attempt in range(MAX_SCENE_ATTEMPTS):
            seeds = SceneSeeds.derive(cfg.master_seed, index, attempt)
            count = int(seeds.count.poisson(OBJECT_COUNT_LAMBDA)) + 1
            spec = generate_scene(self.world, cfg.scene_kind, count, seeds.world_seed,
                                  cfg.object_set)
            if not spec.objects or _has_broken_mesh(self.world):
                continue
            # Trials (and views) start from the scene rebuilt from its spec, not from the
            # settled world, so that the stored spec alone reproduces every label.
            scene = prepare_scene(self.world, spec)  # parks the hand out of every view
            t_built = time.perf_counter()
            cloud, views = sampling_cloud(self.world, seeds.views, cfg.sampling_views)
            if len(cloud) and (cloud.normals[:, 2] > NORMAL_Z_MIN).any():
                break
            scene.release()
        else:
            raise SceneGenerationError(
                f"scene {index}: {MAX_SCENE_ATTEMPTS} attempts all left an empty scene")
        observed = camera.observation_views(cfg.view, seeds.observe)
        volumes, _ = tsdf.observe(self.world.client, observed, noise=cfg.noise,
                                  rng=seeds.noise)
        side_tsdf = volumes[0].get_grid()
        t_rendered = time.perf_counter()

        occ_points, occ_labels = occupancy.sample_occupancy(
            object_meshes(self.world), cfg.occ_points, seeds.occupancy)
        t_occ = time.perf_counter()

        G, K = cfg.grasps_per_scene, YAW_COUNT
        positions, base_quats = sample_grasp_points(cloud, seeds.grasps, G)
        # Label the grasps exactly as stored (float32), so the files reproduce the labels.
        positions = positions.astype(np.float32).astype(np.float64)
        base_quats = base_quats.astype(np.float32).astype(np.float64)
        outcomes = np.empty((G, K), dtype=np.int8)
        widths = np.empty((G, K), dtype=np.float64)
        for g in range(G):
            sweep = label_grasp_point(scene, positions[g], base_quats[g])
            outcomes[g], widths[g] = sweep.outcomes, sweep.widths
        scene.release()
        t_trials = time.perf_counter()

        singles = [single_label(outcomes[g], widths[g]) for g in range(G)]
        label = np.array([s[0] for s in singles], dtype=np.uint8)
        k_best = np.array([s[1] for s in singles], dtype=np.int64)
        record = {
            "tsdf": side_tsdf.astype(np.float16),
            "occ_points": occ_points,
            "occ_labels": occ_labels,
            "grasp_pos": positions.astype(np.float32),
            "grasp_base_quat": base_quats.astype(np.float32),
            "yaws": YAWS.astype(np.float32),
            "yaw_outcome": outcomes,
            "yaw_width": widths.astype(np.float16),
            "label": label,
            "quat": _yaw_quats(base_quats, k_best).astype(np.float32),
            "width": np.array([s[2] for s in singles], dtype=np.float16),
            "seed": np.array([cfg.master_seed, index, attempt], dtype=np.int64),
            "side_extrinsic": np.asarray(observed[0].to_list(), dtype=np.float32),
            "observe_extrinsics": np.asarray([v.to_list() for v in observed],
                                             dtype=np.float32),
            "sampling_extrinsics": np.asarray([v.to_list() for v in views], dtype=np.float32),
        }
        buf = io.BytesIO()
        np.savez_compressed(buf, **record)
        counts = {
            "grasp_points": G, "trials": G * K,
            "positives": int(label.sum()), "negatives": int(G - label.sum()),
            "positive_trials": int((outcomes == Outcome.SUCCESS).sum()),
        }
        stats = {
            "build_s": t_built - t_start, "render_s": t_rendered - t_built,
            "occupancy_s": t_occ - t_rendered, "trials_s": t_trials - t_occ,
            "early_trial_s": scene.times.early, "full_trial_s": scene.times.full,
            "cpu_s": time.process_time() - cpu_start,
            "objects": len(spec.objects), "attempts": attempt + 1,
            "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
            "rss_bytes": _current_rss(), "pid": os.getpid(),
        }
        return SceneResult(index, scene_id(cfg.master_seed, index), spec.to_json(),
                           buf.getvalue(), counts, stats)
