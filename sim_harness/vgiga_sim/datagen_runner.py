"""`vgiga generate`: make a dataset (docs/dataset_format.md) with W worker processes or a
Ray cluster, resumably.

Every scene record is a function of (config, scene index) alone (`datagen.SceneMaker`),
so the same command makes the same files whatever W is, on one machine or on Ray.
Workers only compute; this process is the single writer: it writes each finished scene
(temporary name, then rename) and rewrites the manifest after every scene, so Ctrl-C or a
crash loses at most the scenes in progress and `--resume` skips the scenes on disk.
Scenes run on `vgiga_sim.executor` (its retry rule: a scene whose worker dies or raises
is tried again on a fresh worker, at most twice more, then reported as failed); the other
workers keep going.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shlex
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from vgiga_sim.datagen import FORMAT_VERSION, YAW_COUNT, GenerateConfig, SceneResult, scene_id
from vgiga_sim.executor import WorkerSpec, run_tasks
from vgiga_sim.files import atomic_write, not_a_folder

MANIFEST = "manifest.json"
SCENES = "scenes"
LOCK = ".generate.lock"
# Keys of GenerateConfig a resumed run must share with the dataset it continues;
# num_scenes may grow (more scenes from the same seeds).
CONFIG_KEYS = ("scene_kind", "object_set", "master_seed", "grasps_per_scene", "noise",
               "occ_points", "sampling_views", "view")
# Keys that datasets made before the key existed lack, with the value they were made with.
_CONFIG_BEFORE = {"view": "side"}


class DatasetError(RuntimeError):
    """The output folder cannot take this run (exists, differs, or is locked)."""


# -- files ----------------------------------------------------------------------------
def code_version() -> str:
    """Package version plus the git commit of this checkout ('unknown' outside git)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        base = version("vgiga")
    except PackageNotFoundError:
        base = "0+unknown"
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"],
                             cwd=Path(__file__).parent, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        sha = "unknown"
    return f"{base}+{sha or 'unknown'}"


@dataclass
class Dataset:
    """The output folder: scene files, the manifest, counts over finished scenes."""

    root: Path
    config: GenerateConfig
    command: str
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ("scenes", "grasp_points", "trials", "positives", "negatives", "positive_trials"), 0))
    done: set[int] = field(default_factory=set)
    failed: dict[str, str] = field(default_factory=dict)
    bytes: int = 0
    points_before: int = 0  # grasp points already on disk when this run started
    created: str = field(default_factory=lambda: datetime.now(UTC).strftime(
        "%Y-%m-%dT%H:%M:%SZ"))
    version: str = field(default_factory=code_version)

    @property
    def scenes_dir(self) -> Path:
        return self.root / SCENES

    def open(self, resume: bool) -> None:
        """Create the folder, or check that `resume` continues the dataset it holds."""
        manifest = self.root / MANIFEST
        if manifest.is_file():
            if not resume:
                raise DatasetError(f"{self.root} already holds a dataset; pass --resume to "
                                   f"continue it or choose another --out")
            try:
                old = json.loads(manifest.read_text())
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise DatasetError(f"--resume: {manifest} is not valid JSON ({exc})") from None
            if not isinstance(old, dict) or not isinstance(old.get("config"), dict):
                raise DatasetError(
                    f"--resume: {manifest} is not the manifest of a `vgiga generate` run (it "
                    "has no config; a merged dataset cannot be continued): generate into "
                    "another --out and merge again")
            differ = [k for k in CONFIG_KEYS
                      if old["config"].get(k, _CONFIG_BEFORE.get(k)) != asdict(self.config)[k]]
            if differ:
                raise DatasetError(
                    f"--resume: {self.root} was made with a different "
                    + ", ".join(f"{k} ({old['config'].get(k)!r}, now "
                                f"{asdict(self.config)[k]!r})" for k in differ))
            asked = old.get("scenes_requested")
            if isinstance(asked, int) and self.config.num_scenes < asked:
                raise DatasetError(
                    f"--resume: {self.root} was asked for {asked} scenes of "
                    f"{self.config.grasps_per_scene} grasp points; --grasps may grow, not "
                    f"shrink (now {self.config.num_scenes} scenes)")
            self.created = old.get("created", self.created)
        elif self.root.exists() and any(p.name != LOCK for p in self.root.iterdir()):
            raise DatasetError(f"{self.root} is not empty and has no {MANIFEST}; choose an "
                               f"empty or new --out")
        self.scenes_dir.mkdir(parents=True, exist_ok=True)
        for stale in self.scenes_dir.glob(".*.tmp-*"):
            stale.unlink()  # half-written by an interrupted run
        for path in sorted(self.scenes_dir.glob("*.npz")):
            index = self._index_of(path)
            if index is None:
                continue
            spec = path.with_suffix(".json")
            if not spec.is_file():
                raise DatasetError(f"{path}: its scene spec {spec.name} is missing; delete "
                                   f"{path.name} and rerun with --resume to make the scene again")
            try:
                with np.load(path) as d:
                    label, outcomes = d["label"], d["yaw_outcome"]
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
                raise DatasetError(f"{path}: not a readable scene file ({exc}); delete it and "
                                   f"{spec.name}, and rerun with --resume to make the scene "
                                   "again") from None
            self._count(index, label, outcomes, path.stat().st_size + spec.stat().st_size)

    def _index_of(self, path: Path) -> int | None:
        seed, _, index = path.stem.partition("-")
        if seed != f"{self.config.master_seed:06d}" or not index.isdigit():
            return None
        return int(index)

    def _count(self, index: int, label: np.ndarray, outcomes: np.ndarray, nbytes: int
               ) -> None:
        c = self.counts
        c["scenes"] += 1
        c["grasp_points"] += len(label)
        c["trials"] += outcomes.size
        c["positives"] += int(label.sum())
        c["negatives"] += int(len(label) - label.sum())
        c["positive_trials"] += int((outcomes == 0).sum())
        self.bytes += nbytes
        self.done.add(index)
        self.failed.pop(scene_id(self.config.master_seed, index), None)

    def add(self, result: SceneResult) -> None:
        """Write one finished scene (spec first, the npz last: a scene exists once its
        npz does) and update the manifest."""
        stem = self.scenes_dir / result.scene_id
        atomic_write(stem.with_suffix(".json"), result.spec_json.encode())
        atomic_write(stem.with_suffix(".npz"), result.npz)
        with np.load(io.BytesIO(result.npz)) as d:
            self._count(result.index, d["label"], d["yaw_outcome"],
                        len(result.npz) + len(result.spec_json.encode()))
        self.write_manifest()

    def fail(self, index: int, message: str) -> None:
        self.failed[scene_id(self.config.master_seed, index)] = message
        self.write_manifest()

    def write_manifest(self) -> None:
        cfg = self.config
        c = self.counts
        manifest: dict[str, Any] = {
            "format": "vgiga-dataset", "format_version": FORMAT_VERSION,
            "code_version": self.version,
            "scene_kind": cfg.scene_kind, "object_set": cfg.object_set, "noise": cfg.noise,
            "master_seed": cfg.master_seed,
            "scene_seed": "numpy SeedSequence([master_seed, index, attempt])",
            "grasps_per_scene": cfg.grasps_per_scene, "yaws": YAW_COUNT,
            "occ_points": cfg.occ_points, "sampling_views": cfg.sampling_views,
            "view": cfg.view, "scenes_requested": cfg.num_scenes, **c,
            "failed_scenes": dict(sorted(self.failed.items())),
            "complete": c["scenes"] >= cfg.num_scenes,
            "bytes": self.bytes,
            "bytes_per_grasp_point": round(self.bytes / c["grasp_points"], 1)
            if c["grasp_points"] else None,
            "config": asdict(cfg),
            "command": self.command, "created": self.created,
            "updated": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "cleaned": False, "balanced": False,
        }
        old = self.root / MANIFEST
        if old.is_file():
            # `vgiga balance` marks these; they stay true while no scene was added since.
            prev = json.loads(old.read_text())
            if prev.get("splits", {}).get("scenes") == c["scenes"]:
                manifest.update(cleaned=prev.get("cleaned", False),
                                balanced=prev.get("balanced", False), splits=prev["splits"])
        atomic_write(old, (json.dumps(manifest, indent=2) + "\n").encode())


@contextlib.contextmanager
def dataset_lock(root: Path):
    """Refuse a second `vgiga generate` on the same folder while one runs."""
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(path.read_text().strip() or 0)
                os.kill(pid, 0)
            except (ValueError, ProcessLookupError, FileNotFoundError):
                path.unlink(missing_ok=True)  # left by a run that was killed
                continue
            except PermissionError:
                pass
            raise DatasetError(f"{root} is being written by another vgiga generate "
                               f"(pid {pid}); wait for it or remove {path}") from None
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        break
    try:
        yield
    finally:
        path.unlink(missing_ok=True)


# -- workers (vgiga_sim.executor runs them) ----------------------------------------------
class _SceneWorker:
    """One SceneMaker (one PyBullet client) for a worker's lifetime."""

    def __init__(self, config: dict[str, Any]) -> None:
        from vgiga_sim.datagen import SceneMaker

        self.maker = SceneMaker(GenerateConfig(**config))

    def run(self, index: int) -> SceneResult:
        return self.maker.make(index)


# -- the command -------------------------------------------------------------------------
def validate_objects(config: GenerateConfig) -> None:
    """Check every mesh of a user's object folder before anything is written; MeshError
    or ObjectLoadError name the file that is wrong. (Registered sets are not checked
    here: a scene that draws a broken built-in mesh is redrawn, see `datagen`.)"""
    from vgiga_sim.objects import get_object_set, list_object_sets
    from vgiga_sim.occupancy import check_mesh

    if config.object_set in list_object_sets():
        return
    for model in get_object_set(config.object_set).models:
        check_mesh(model.mesh_file())


def generate(config: GenerateConfig, out: Path, *, workers: int = 1, resume: bool = False,
             ray_address: str | None = None, progress: bool = True, command: str = "",
             on_scene: Callable[[SceneResult], None] | None = None) -> Dataset:
    """Make (or continue) the dataset `config` describes in `out`; returns the Dataset
    with its counts. `on_scene` sees every finished scene after it is written (timings
    and memory are in its `stats`). KeyboardInterrupt leaves every finished scene and a
    true manifest."""
    config = config.resolved()
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    validate_objects(config)
    from tqdm import tqdm

    with dataset_lock(out):
        data = Dataset(out, config, command)
        data.open(resume)
        data.points_before = data.counts["grasp_points"]
        todo = [i for i in range(config.num_scenes) if i not in data.done]
        data.write_manifest()
        total = config.num_scenes * config.grasps_per_scene
        bar = tqdm(total=total, initial=min(total, data.counts["grasp_points"]),
                   unit="grasp", desc="generate", disable=not progress, file=sys.stderr,
                   dynamic_ncols=True, smoothing=0.05,
                   # rate_noinv: always grasps/s (tqdm would switch to s/grasp below one
                   # grasp a second, which a busy machine reaches)
                   bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} "
                              "[{elapsed}<{remaining}, {rate_noinv_fmt}{postfix}]")

        def on_result(result: SceneResult) -> None:
            data.add(result)
            if on_scene is not None:
                on_scene(result)
            bar.update(result.counts["grasp_points"])
            c = data.counts
            bar.set_postfix(scenes=f"{c['scenes']}/{config.num_scenes}",
                            pos=f"{c['positives'] / max(1, c['grasp_points']):.1%}",
                            refresh=False)

        def log(message: str) -> None:
            bar.write(f"vgiga generate: {message}", file=sys.stderr)

        outcomes = run_tasks(WorkerSpec(_SceneWorker, asdict(config)), todo, workers=workers,
                             ray_address=ray_address, log=log, error=DatasetError,
                             describe=lambda i: f"scene {scene_id(config.master_seed, i)}")
        try:
            with contextlib.closing(outcomes):
                for outcome in outcomes:
                    if outcome.error is None:
                        on_result(outcome.result)
                    else:
                        data.fail(outcome.task, outcome.error)
        finally:
            bar.close()
            data.write_manifest()
    return data


def generate_command(args: argparse.Namespace) -> int:
    """Handler of `vgiga generate`."""
    from vgiga_sim.objects import ObjectLoadError
    from vgiga_sim.occupancy import MeshError

    for flag, value in (("--grasps", args.grasps), ("--grasps-per-scene", args.grasps_per_scene),
                        ("--occ-points", args.occ_points)):
        if value < 1:
            print(f"error: {flag} must be >= 1, got {value}", file=sys.stderr)
            return 2
    scenes = -(-args.grasps // args.grasps_per_scene)
    config = GenerateConfig(args.scene, args.objects, args.seed, scenes,
                            args.grasps_per_scene, args.noise, args.occ_points,
                            view=args.view)
    command = shlex.join(
        ["vgiga", "generate", "--scene", args.scene, "--grasps", str(args.grasps),
         "--grasps-per-scene", str(args.grasps_per_scene), "--seed", str(args.seed),
         # the folder's name, not this machine's path: manifests are committed and ship
         # inside model cards
         "--noise", args.noise, "--occ-points", str(args.occ_points),
         *(["--view", args.view] if args.view != "side" else []),
         "--out", Path(args.out).resolve().name]
        + (["--objects", args.objects] if args.objects else [])
        + (["--ray", args.ray] if args.ray else []))
    out = Path(args.out)
    if (blocked := not_a_folder(out)) is not None:
        print(f"error: {blocked}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        data = generate(config, out, workers=args.workers, resume=args.resume,
                        ray_address=args.ray, progress=not args.quiet, command=command)
    except (DatasetError, MeshError, ObjectLoadError, KeyError, ValueError, OSError) as exc:
        print(f"error: {exc.args[0] if isinstance(exc, KeyError) else exc}", file=sys.stderr)
        return 2
    c = data.counts
    rate = (c["grasp_points"] - data.points_before) / max(1e-9, time.perf_counter() - t0)
    print(f"{args.out}: {c['scenes']} scenes, {c['grasp_points']} grasp points "
          f"({c['positives']} positive, {c['negatives']} negative), "
          f"{c['positive_trials']}/{c['trials']} successful trials; "
          f"{data.bytes / max(1, c['grasp_points']):.0f} bytes per grasp point "
          f"({rate:.1f} grasp points/s this run)")
    if data.failed:
        print(f"error: {len(data.failed)} scenes failed: {', '.join(data.failed)} "
              f"(see {args.out}/{MANIFEST}; --resume retries them)", file=sys.stderr)
        return 1
    return 0
