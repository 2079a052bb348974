"""`vgiga generate`: make a dataset (docs/dataset_format.md) with W worker processes or a
Ray cluster, resumably.

Every scene record is a function of (config, scene index) alone (`datagen.SceneMaker`),
so the same command makes the same files whatever W is, on one machine or on Ray.
Workers only compute; this process is the single writer: it writes each finished scene
(temporary name, then rename) and rewrites the manifest after every scene, so Ctrl-C or a
crash loses at most the scenes in progress and `--resume` skips the scenes on disk.
A worker process that dies is reported, replaced, and its scene retried (bounded);
the other workers keep going.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import multiprocessing
import multiprocessing.connection
import os
import shlex
import signal
import subprocess
import sys
import time
import traceback
import zipfile
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from vgiga_sim.datagen import FORMAT_VERSION, YAW_COUNT, GenerateConfig, SceneResult, scene_id
from vgiga_sim.files import atomic_write, not_a_folder

MANIFEST = "manifest.json"
SCENES = "scenes"
LOCK = ".generate.lock"
MAX_RETRIES = 2  # a scene whose worker crashes or raises is tried at most 1 + this often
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


# -- local workers ----------------------------------------------------------------------
def _worker_main(config: dict[str, Any], conn: multiprocessing.connection.Connection
                 ) -> None:
    """Worker process: one SceneMaker (one PyBullet client), scenes on request."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides about Ctrl-C
    from vgiga_sim.datagen import SceneMaker

    maker = SceneMaker(GenerateConfig(**config))
    while True:
        try:
            index = conn.recv()
        except EOFError:
            return
        if index is None:
            return
        try:
            conn.send(("done", index, maker.make(index)))
        except Exception:
            conn.send(("error", index, traceback.format_exc()))


@dataclass
class _Worker:
    process: multiprocessing.process.BaseProcess
    conn: multiprocessing.connection.Connection
    index: int | None = None


class LocalPool:
    """W spawned worker processes, each fed one scene at a time over its own pipe (a
    worker killed mid-send cannot block the others, as a shared queue's lock could)."""

    def __init__(self, config: GenerateConfig, workers: int, log: Any) -> None:
        self.config = asdict(config)
        self.ctx = multiprocessing.get_context("spawn")
        self.log = log
        self.workers = [self._start() for _ in range(workers)]

    def _start(self) -> _Worker:
        parent, child = self.ctx.Pipe()
        # One thread per worker: W workers share the cores, and BLAS/OpenMP threads
        # would only contend (and make float sums order-dependent).
        env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
        os.environ.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        try:
            process = self.ctx.Process(target=_worker_main, args=(self.config, child),
                                       daemon=True)
            process.start()
        finally:
            for k, v in env.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        return _Worker(process, parent)

    def run(self, todo: list[int], on_result: Any, on_failure: Any) -> None:
        """Make scenes `todo`; call on_result(SceneResult) per scene and
        on_failure(index, message) for a scene that failed 1 + MAX_RETRIES times."""
        queue = deque(todo)
        tries: dict[int, int] = {}
        while queue or any(w.index is not None for w in self.workers):
            for i, w in enumerate(self.workers):
                if w.index is None and queue:
                    if not w.process.is_alive():  # died after its last result
                        self.log(f"worker pid {w.process.pid} died while idle (exit code "
                                 f"{w.process.exitcode}); starting another")
                        w = self.workers[i] = self._start()
                    w.index = queue.popleft()
                    tries[w.index] = tries.get(w.index, 0) + 1
                    with contextlib.suppress(OSError):  # a dead worker shows as a crash
                        w.conn.send(w.index)
            waitables = {w.conn: w for w in self.workers if w.index is not None}
            waitables.update({w.process.sentinel: w for w in self.workers
                              if w.index is not None})
            for ready in multiprocessing.connection.wait(list(waitables)):
                w = waitables[ready]
                if w.index is None:
                    continue  # already handled via its other handle
                message = None
                try:
                    kind, index, payload = w.conn.recv() if w.conn.poll() else (None,) * 3
                except (EOFError, OSError):
                    kind = None
                if kind == "done":
                    w.index = None
                    on_result(payload)
                    continue
                if kind == "error":
                    message = f"raised:\n{payload}"
                else:
                    w.process.join(timeout=5)
                    message = (f"worker pid {w.process.pid} died (exit code "
                               f"{w.process.exitcode})")
                    self.workers[self.workers.index(w)] = self._start()
                index, w.index = w.index, None
                sid = scene_id(self.config["master_seed"], index)
                if tries[index] <= MAX_RETRIES:
                    self.log(f"scene {sid}: {message}; retrying "
                             f"(try {tries[index] + 1} of {1 + MAX_RETRIES})")
                    queue.appendleft(index)
                else:
                    self.log(f"scene {sid}: {message}; giving up after {tries[index]} tries")
                    on_failure(index, message)

    def close(self, terminate: bool = False) -> None:
        for w in self.workers:
            if terminate:
                w.process.terminate()
            else:
                with contextlib.suppress(OSError):
                    w.conn.send(None)
        for w in self.workers:
            w.process.join(timeout=10)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()


# -- Ray --------------------------------------------------------------------------------
class _RaySceneWorker:
    """A Ray actor holding one SceneMaker (one PyBullet client) for its lifetime."""

    def __init__(self, config: dict[str, Any]) -> None:
        from vgiga_sim.datagen import SceneMaker

        self.maker = SceneMaker(GenerateConfig(**config))

    def make(self, index: int) -> SceneResult:
        return self.maker.make(index)


def run_ray(address: str, config: GenerateConfig, workers: int, todo: list[int],
            on_result: Any, on_failure: Any, log: Any) -> None:
    """Spread scenes over `workers` Ray actors of the cluster at `address` ('local'
    starts a private local instance). Ray restarts a dead actor and retries its task
    (max_restarts / max_task_retries); a scene that still fails is reported."""
    from vgiga_sim.cluster import start_ray

    ray, started = start_ray(address, workers, DatasetError)
    try:
        actor = ray.remote(num_cpus=1, max_restarts=MAX_RETRIES,
                           max_task_retries=MAX_RETRIES)(_RaySceneWorker)
        actors = [actor.remote(asdict(config)) for _ in range(workers)]
        queue = deque(todo)
        running: dict[Any, tuple[Any, int]] = {}
        while queue or running:
            for a in actors:
                if queue and all(a is not b for b, _ in running.values()):
                    index = queue.popleft()
                    running[a.make.remote(index)] = (a, index)
            ready, _ = ray.wait(list(running), num_returns=1)
            _, index = running.pop(ready[0])
            try:
                on_result(ray.get(ready[0]))
            except (ray.exceptions.RayError, OSError) as exc:
                log(f"scene {scene_id(config.master_seed, index)} failed on Ray: {exc}")
                on_failure(index, f"failed on Ray: {exc}")
        for a in actors:
            ray.kill(a)
    finally:
        if started:
            ray.shutdown()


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
                   dynamic_ncols=True, smoothing=0.05)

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

        try:
            if todo and ray_address is not None:
                run_ray(ray_address, config, workers, todo, on_result, data.fail, log)
            elif todo:
                pool = LocalPool(config, min(workers, len(todo)), log)
                try:
                    pool.run(todo, on_result, data.fail)
                except BaseException:
                    pool.close(terminate=True)
                    raise
                pool.close()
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
