"""The clutter-removal benchmark (facts §7), run against a grasp server through the client.

Protocol, per (model, seed, round): reset the world with a pile or packed scene of 5
objects drawn from a seed derived from (seed, round), so that every model sees the same
scenes; then, while objects remain and fewer than 2 attempts in a row have failed:
render the single side view (facts §2.5) with the depth-noise model (its RNG seeded from
(seed, round)), fuse the 40^3 TSDF (the request) and the 120^3 cropped cloud (the
"empty" check), ask the server for grasps (quality >= 0.9 by default, GIGA's qual_th),
execute the top-ranked one with remove=True and allow_contact=True; a round also ends
when the cloud is empty or no grasp comes back. GSR = successes / attempts and
DR = successes / objects present at the start of each round, pooled over the rounds of
one seed; mean ± population std over seeds (facts §7.2).

Rounds run in this process (one worker), in spawned worker processes (`--workers W`) or
on Ray actors (`--ray ADDRESS`), each worker with its own World and client; results come
back to this process, which alone writes the output folder, so every way gives the same
files.

Output folder (`--out`); every file that is (re)written goes through a temporary name and
a rename, the two logs are appended one whole finished round at a time:
  config.json                the run's config (a rerun must match its protocol keys, and
                             may add seeds, rounds and models but not leave out any it ran)
  rounds/<model>/<seed>-<round>.json   one file per finished round: the source of truth;
                             a rerun skips rounds whose file exists
  grasps.jsonl, rounds.csv   per-grasp log and per-round results, appended as rounds
                             finish and rewritten in (model, seed, round) order at the end
  failures.jsonl             rounds that could not finish (server down or erroring)
  figures/<model>/*.npz      off-screen renders with every returned grasp, for a few steps
  summary.json, table.md, report.md (+ PNGs)

Frames and units: world frame of `vgiga_proto.grid` (metres, z up, quaternions x, y, z, w);
the TSDF goes on the wire with origin (0, 0, 0) and voxel size 0.0075 m, so grasps come
back in the world frame.
"""

from __future__ import annotations

import csv
import io
import json
import multiprocessing
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import closing
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Self

import numpy as np
from tqdm import tqdm

from vgiga_client import Client, errors
from vgiga_proto.grid import MAX_OPENING
from vgiga_sim import camera, metrics, noise, report, tsdf
from vgiga_sim.files import atomic_write
from vgiga_sim.gripper import Gripper
from vgiga_sim.objects import get_object_set
from vgiga_sim.scenes import generate_scene, get_scene_kind
from vgiga_sim.transform import Transform
from vgiga_sim.world import World

DEFAULT_SEEDS = (0, 1, 2, 3, 4)
# Keys that define what a round means: a rerun into the same --out must not change them,
# or old and new rounds would be averaged together.
PROTOCOL_KEYS = ("scene", "object_set", "noise", "num_objects", "max_consecutive_failures",
                 "num_samples", "max_grasps", "min_quality", "temperature")


class EvaluationError(RuntimeError):
    """The evaluation cannot go on (bad config, unknown model, server gone for good)."""


@dataclass
class RunSettings:
    """What every benchmark run against a server shares: where the server is, which
    models, which scenes and observations, the detect options (None = the server's
    default) and how long to wait for a server that is down (seconds)."""

    server: str
    out: str
    transport: str = "rest"
    scene: str = "pile"
    object_set: str | None = None
    models: list[str] = field(default_factory=list)
    noise: str = "dex"
    num_objects: int = 5
    num_samples: int | None = None
    min_quality: float | None = None
    temperature: float | None = None
    request_timeout_s: float = 60.0
    retry_initial_s: float = 0.5
    retry_max_s: float = 8.0
    retry_budget_s: float = 60.0
    progress: bool = True

    def __post_init__(self) -> None:
        if self.transport not in ("rest", "grpc"):
            raise ValueError(f"transport must be 'rest' or 'grpc', got {self.transport!r}")
        if self.num_objects < 1:
            raise ValueError(f"num_objects must be >= 1, got {self.num_objects}")
        if self.temperature is not None and self.temperature < 0:
            raise ValueError(f"temperature must be >= 0, got {self.temperature}")
        if self.noise not in ("none", *noise.NOISE_MODELS):
            raise ValueError(f"unknown depth noise {self.noise!r}; choose one of "
                             f"{', '.join(['none', *noise.NOISE_MODELS])}")
        for spec in self.models:
            parse_model_spec(spec)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        """Build from a dict; unknown keys fail with the list of known ones."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} keys {unknown}; known: {sorted(known)}")
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class EvalConfig(RunSettings):
    """A clutter-removal run; saved as `out/config.json`. `models` holds "NAME" or
    "NAME:VERSION" entries (empty = the server's default model); `object_set` None = the
    scene kind's test set. A run stops after `max_failed_rounds` rounds in a row could
    not reach the server."""

    # GIGA's paper command runs with --force --best (facts §7.3): the best grasp of quality
    # >= 0.9, or, when there is none, the best one >= 0.5. Both pick the top-ranked grasp
    # if its quality is >= 0.5, so asking the server for min_quality 0.5 and executing
    # the first grasp is the same protocol.
    min_quality: float | None = 0.5
    rounds: int = 100
    seeds: list[int] = field(default_factory=lambda: list(DEFAULT_SEEDS))
    workers: int = 1
    max_consecutive_failures: int = 2
    max_grasps: int | None = None
    figure_steps: int = 3
    max_failed_rounds: int = 3
    ray_address: str | None = None  # run rounds on Ray actors ("local": a private instance)

    def detect_options(self) -> dict[str, Any]:
        """The detect request's options this run sets (the rest: the server's defaults)."""
        return {k: getattr(self, k) for k in ("num_samples", "max_grasps", "min_quality",
                                              "temperature") if getattr(self, k) is not None}

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rounds < 1:
            raise ValueError(f"rounds must be >= 1, got {self.rounds}")
        if not self.seeds:
            raise ValueError("at least one seed is needed")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds repeat: {self.seeds}")
        if any(seed < 0 for seed in self.seeds):
            raise ValueError(f"seeds must be >= 0, got {self.seeds}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.max_consecutive_failures < 1:
            raise ValueError("max_consecutive_failures must be >= 1")


@dataclass(frozen=True)
class ModelRef:
    """A model to evaluate: server name, pinned version (None = latest), and the label
    used for its folder and table row."""

    name: str
    version: int | None
    label: str
    serving: int | None = None  # the version the server answers with (pinned or latest)
    digest: str | None = None  # that version's checkpoint digest, as the server lists it


def parse_model_spec(spec: str) -> tuple[str, int | None]:
    """"NAME" or "NAME:VERSION" -> (name, version or None)."""
    name, sep, version = spec.partition(":")
    if not name or (sep and not version.isdigit()):
        raise ValueError(f"model must be NAME or NAME:VERSION (VERSION an integer), got {spec!r}")
    return name, (int(version) if sep else None)


def model_label(name: str, version: int | None) -> str:
    return name if version is None else f"{name}-v{version}"


# --------------------------------------------------------------------------- seeds


def derive_seed(*keys: int) -> int:
    """A 31-bit seed from a tuple of non-negative integers (numpy SeedSequence hashing),
    stable across runs, platforms and worker counts."""
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0] >> 1)


def scene_seed(seed: int, round_id: int) -> int:
    """Seed of the scene of round `round_id` under run seed `seed` (same for every model)."""
    return derive_seed(seed, round_id, 0)


def noise_seed(seed: int, round_id: int) -> int:
    """Seed of the depth-noise RNG of a round (same first observation for every model)."""
    return derive_seed(seed, round_id, 1)


def detect_seed(seed: int, round_id: int, step: int) -> int:
    """Seed sent with the detect request of one step: same request, same answer."""
    return derive_seed(seed, round_id, 2, step)


# --------------------------------------------------------------------------- files


def _append_lines(path: Path, lines: list[str]) -> None:
    if not lines:
        return
    with open(path, "a") as f:
        f.write("".join(line + "\n" for line in lines))
        f.flush()


def round_path(out: Path, label: str, seed: int, round_id: int) -> Path:
    return out / "rounds" / label / f"{seed}-{round_id}.json"


ROUND_CSV_FIELDS = ("model", "seed", "round", "scene_seed", "objects", "attempts",
                    "successes", "end", "versions", "seconds")


def _grasp_lines(rec: dict[str, Any]) -> list[str]:
    return [json.dumps({"model": rec["model"], "seed": rec["seed"], "round": rec["round"],
                        **step}) for step in rec["steps"]]


def _round_row(rec: dict[str, Any]) -> dict[str, Any]:
    row = {k: rec[k] for k in ROUND_CSV_FIELDS if k not in ("versions",)}
    row["versions"] = " ".join(str(v) for v in sorted({s["model_version"] for s in rec["steps"]}))
    return row


def _csv_text(rows: list[dict[str, Any]], header: bool) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=ROUND_CSV_FIELDS, lineterminator="\n")
    if header:
        w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def load_rounds(out: Path, label: str, cfg: EvalConfig) -> dict[tuple[int, int], dict[str, Any]]:
    """Finished rounds of one model among cfg's seeds and rounds: {(seed, round): record}
    (a folder may hold more, from an earlier run with more seeds or rounds)."""
    recs = {}
    for p in sorted((out / "rounds" / label).glob("*.json")):
        rec = json.loads(p.read_text())
        if rec["seed"] in cfg.seeds and rec["round"] < cfg.rounds:
            recs[(rec["seed"], rec["round"])] = rec
    return recs


# --------------------------------------------------------------------------- server calls


def retry_call(fn: Callable[[], Any], *, initial_s: float, max_s: float, budget_s: float,
               retryable: tuple[type[BaseException], ...],
               on_retry: Callable[[BaseException, float], None] | None = None,
               sleep: Callable[[float], None] = time.sleep) -> Any:
    """Call `fn`; on a `retryable` error wait initial_s, 2 initial_s, ... (capped at max_s,
    or longer if the server asked for it with Retry-After) and try again until `budget_s`
    seconds have gone, then re-raise the last error."""
    start = time.monotonic()
    delay = initial_s
    while True:
        try:
            return fn()
        except retryable as exc:
            wait = max(delay, getattr(exc, "retry_after", None) or 0.0)
            if time.monotonic() - start + wait > budget_s:
                raise
            if on_retry is not None:
                on_retry(exc, wait)
            sleep(wait)
            delay = min(max_s, delay * 2)


# A server that is down, starting, overloaded, timing out or failing internally is worth
# waiting for; bad requests and unknown models are not (every other client error).
RETRYABLE: tuple[type[errors.VgigaError], ...] = (
    errors.Unavailable, errors.DeadlineExceeded, errors.ServerError)
FATAL = errors.VgigaError


# --------------------------------------------------------------------------- one round


class RoundRunner:
    """A World, the side-view camera, a gripper and a client: what one worker owns."""

    def __init__(self, cfg: EvalConfig) -> None:
        self.cfg = cfg
        self.world = World(0)
        self.gripper = Gripper(self.world)
        self.intrinsic = camera.CameraIntrinsic()
        self.extrinsic = camera.eval_side_view()
        self.client = Client(cfg.server, transport=cfg.transport, timeout=cfg.request_timeout_s)
        self._cloud_pool = ThreadPoolExecutor(1, thread_name_prefix="cloud")

    def close(self) -> None:
        self._cloud_pool.shutdown()
        self.world.close()
        self.client.close()

    def observe(self, rng: np.random.Generator, rgb: bool = False
                ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
        """Render the side view with noise; (40^3 wire-encoded TSDF, the noisy depth image,
        seconds spent on the 40^3 fusion, rgb or None)."""
        depth, image = camera.render(self.world.client, self.intrinsic, self.extrinsic, rgb=rgb)
        depth = noise.apply_noise(depth, self.cfg.noise, rng)
        t0 = time.perf_counter()
        grid40 = tsdf.fuse([depth], [self.extrinsic], self.intrinsic).get_grid()
        return grid40, depth, time.perf_counter() - t0, image

    def cloud_points(self, depth: np.ndarray) -> tuple[int, float]:
        """(points in the cropped 120^3 cloud of `depth`, seconds it took)."""
        t0 = time.perf_counter()
        cloud = tsdf.fuse([depth], [self.extrinsic], self.intrinsic,
                          resolution=tsdf.CLOUD_RESOLUTION).get_cloud()
        return len(cloud), time.perf_counter() - t0

    def detect(self, model: ModelRef, volume: np.ndarray, seed: int,
               retries: list[dict[str, Any]]) -> tuple[Any, float]:
        """One detect request with retry and backoff; (response, client-side latency ms)."""
        cfg = self.cfg
        options = cfg.detect_options()

        def call() -> tuple[Any, float]:
            t0 = time.perf_counter()
            resp = self.client.detect(volume, model=model.name, version=model.version,
                                      seed=seed, **options)
            return resp, 1000.0 * (time.perf_counter() - t0)

        def note(exc: BaseException, delay: float) -> None:
            retries.append({"error": f"{type(exc).__name__}: {exc}", "wait_s": delay,
                            "time": time.time()})
            tqdm.write(f"server: {type(exc).__name__}: {exc}; retrying in {delay:g} s",
                       file=sys.stderr)

        return retry_call(call, initial_s=cfg.retry_initial_s, max_s=cfg.retry_max_s,
                          budget_s=cfg.retry_budget_s, retryable=RETRYABLE, on_retry=note)

    def run(self, model: ModelRef, seed: int, round_id: int, capture: bool
            ) -> tuple[dict[str, Any], dict[str, bytes]]:
        """Play one round: (the record written to rounds/<model>/<seed>-<round>.json,
        {file name: npz bytes} of the first `figure_steps` steps when `capture`). Nothing
        is written here: the caller owns the output folder (workers may be remote).

        `phases_s` splits its wall time: scene generation, observation (render, noise, 40^3
        fusion), detect requests (client side, retries included) and grasp execution;
        `cloud` (the 120^3 fusion) runs during the detect requests."""
        cfg = self.cfg
        t_start = time.perf_counter()
        phases = dict.fromkeys(("scene", "observe", "cloud", "detect", "execute"), 0.0)
        s_seed = scene_seed(seed, round_id)
        spec = generate_scene(self.world, cfg.scene, cfg.num_objects, s_seed, cfg.object_set)
        phases["scene"] = time.perf_counter() - t_start
        objects = self.world.num_objects
        rng = np.random.default_rng(noise_seed(seed, round_id))
        rule = metrics.ConsecutiveFailures(cfg.max_consecutive_failures)
        steps: list[dict[str, Any]] = []
        retries: list[dict[str, Any]] = []
        requests: list[dict[str, Any]] = []
        snapshots: dict[str, bytes] = {}
        successes = 0
        # Every success removes an object and failures come at most `limit` in a row, so
        # a round has at most objects * (limit + 1) attempts; the cap only guards a
        # simulator that reports success without removing anything.
        step_cap = objects * (cfg.max_consecutive_failures + 1)
        end = "cleared"
        for step in range(step_cap + 1):
            if self.world.num_objects == 0:
                end = "cleared"
                break
            if rule.exhausted:
                end = "consecutive_failures"
                break
            if step == step_cap:
                end = "step_limit"
                break
            snap = capture and step < cfg.figure_steps
            t0 = time.perf_counter()
            volume, depth, integration_s, rgb = self.observe(rng, rgb=snap)
            phases["observe"] += time.perf_counter() - t0
            # The 120^3 cloud only decides whether the workspace looks empty (facts §7.1
            # step b); it is fused while the server works on the request, whose answer is
            # dropped when the cloud is empty, so the outcome is the same as in sequence.
            cloud = self._cloud_pool.submit(self.cloud_points, depth)
            t0 = time.perf_counter()
            resp, latency_ms = self.detect(model, volume, detect_seed(seed, round_id, step),
                                           retries)
            phases["detect"] += time.perf_counter() - t0
            cloud_points, cloud_s = cloud.result()
            phases["cloud"] += cloud_s
            if cloud_points == 0:
                end = "empty_cloud"
                break
            requests.append({"step": step, "latency_ms": latency_ms,
                             "server_ms": resp.timing_ms.get("total"),
                             "num_grasps": len(resp.grasps), "model_version": resp.model.version,
                             "model_digest": resp.model.digest})
            if not resp.grasps:
                if snap:
                    snapshots[f"{seed}-{round_id}-{step}.npz"] = self._snapshot(
                        seed, round_id, step, rgb, resp, "no grasp returned")
                end = "no_detection"
                break
            g = resp.grasps[0]
            pose = Transform.from_pose(g.position, g.orientation)
            t0 = time.perf_counter()
            outcome = self.gripper.execute(pose, remove=True, allow_contact=True)
            phases["execute"] += time.perf_counter() - t0
            success = bool(outcome.success)
            successes += int(success)
            rule.record(success)
            steps.append({
                "step": step,
                "position": [float(v) for v in g.position],
                "orientation": [float(v) for v in g.orientation],
                "width": None if g.width is None else float(g.width),
                "quality": float(g.quality),
                "center": [int(v) for v in g.center],
                "sample": int(g.sample),
                "success": success,
                "outcome": outcome.reason.name.lower(),
                "measured_width": float(outcome.width),
                "num_grasps": len(resp.grasps),
                "model_name": resp.model.name,
                "model_version": int(resp.model.version),
                "model_digest": resp.model.digest,
                "latency_ms": latency_ms,
                "server_timing_ms": dict(resp.timing_ms),
                "integration_s": integration_s,
                "objects_left": self.world.num_objects,
            })
            if snap:
                snapshots[f"{seed}-{round_id}-{step}.npz"] = self._snapshot(
                    seed, round_id, step, rgb, resp, outcome.reason.name.lower())
        return {
            "model": model.label, "model_name": model.name, "pinned_version": model.version,
            "seed": seed, "round": round_id, "scene_seed": s_seed,
            "scene": json.loads(spec.to_json()), "objects": objects,
            "attempts": len(steps), "successes": successes, "end": end, "steps": steps,
            "requests": requests, "retries": retries, "seconds": time.perf_counter() - t_start,
            "phases_s": phases,
        }, snapshots

    def _snapshot(self, seed: int, round_id: int, step: int, rgb: np.ndarray, resp: Any,
                  outcome: str) -> bytes:
        """The render and every returned grasp of one step (npz) for the Fig. 5 picture;
        grasps of models without a width are drawn fully open."""
        gs = resp.grasps
        buf = io.BytesIO()
        np.savez_compressed(
            buf, rgb=rgb, K=self.intrinsic.K, extrinsic=self.extrinsic.as_matrix(),
            positions=np.array([g.position for g in gs], dtype=np.float64).reshape(-1, 3),
            quats=np.array([g.orientation for g in gs], dtype=np.float64).reshape(-1, 4),
            widths=np.array([g.width if g.width is not None else MAX_OPENING for g in gs]),
            qualities=np.array([g.quality for g in gs]), chosen=0 if gs else -1,
            outcome=np.array(outcome), seed=seed, round=round_id, step=step)
        return buf.getvalue()


# --------------------------------------------------------------------------- workers

_RUNNER: RoundRunner | None = None


def _worker_init(cfg_dict: dict[str, Any]) -> None:
    global _RUNNER
    _RUNNER = RoundRunner(EvalConfig.from_dict(cfg_dict))


Task = tuple[ModelRef, int, int, bool]  # model, seed, round, capture the figure steps


def _worker_run(task: Task) -> dict[str, Any]:
    assert _RUNNER is not None, "worker not initialised"
    return _run_task(_RUNNER, task)


def _run_task(runner: RoundRunner, task: Task) -> dict[str, Any]:
    """Run a round; failures come back as a record instead of killing the pool."""
    model, seed, round_id, capture = task
    try:
        rec, snapshots = runner.run(model, seed, round_id, capture)
        return {"status": "ok", "record": rec, "snapshots": snapshots}
    except RETRYABLE as exc:
        status = "failed"
        error = exc
    except FATAL as exc:
        status = "fatal"
        error = exc
    return {"status": status, "model": model.label, "seed": seed, "round": round_id,
            "error": f"{type(error).__name__}: {error}", "time": time.time()}


class _RayRoundWorker:
    """A Ray actor holding one RoundRunner (one World, one client) for its lifetime."""

    def __init__(self, cfg_dict: dict[str, Any]) -> None:
        self.runner = RoundRunner(EvalConfig.from_dict(cfg_dict))

    def run(self, task: Task) -> dict[str, Any]:
        return _run_task(self.runner, task)


def _ray_results(cfg: EvalConfig, tasks: list[Task]) -> Iterator[dict[str, Any]]:
    """Results from `cfg.workers` Ray actors on the cluster at `cfg.ray_address` ("local"
    starts a private instance). Every actor must reach `cfg.server`."""
    from vgiga_sim.cluster import start_ray

    ray, started = start_ray(cfg.ray_address, cfg.workers, EvaluationError)
    from ray.util import ActorPool
    actors: list[Any] = []
    try:
        actor = ray.remote(num_cpus=1)(_RayRoundWorker)
        actors = [actor.remote(cfg.to_dict()) for _ in range(min(cfg.workers, len(tasks)))]
        yield from ActorPool(actors).map_unordered(lambda a, t: a.run.remote(t), tasks)
    finally:
        for a in actors:
            ray.kill(a)
        if started:
            ray.shutdown()


def _results(cfg: EvalConfig, tasks: list[Task]) -> Iterator[dict[str, Any]]:
    """Yield task results as they finish: in this process for one worker, from a pool of
    spawned processes (each with its own World and client), or from Ray actors."""
    if cfg.ray_address is not None and tasks:
        yield from _ray_results(cfg, tasks)
        return
    if cfg.workers == 1 or len(tasks) <= 1:
        runner = RoundRunner(cfg)
        try:
            for t in tasks:
                yield _run_task(runner, t)
        finally:
            runner.close()
        return
    # spawn, not fork: PyBullet and Open3D hold threads and native state that a forked
    # child must not inherit. A worker that dies (or fails to start) breaks the pool with
    # an error instead of being respawned forever.
    pool = ProcessPoolExecutor(min(cfg.workers, len(tasks)),
                               mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(cfg.to_dict(),))
    try:
        futures = [pool.submit(_worker_run, t) for t in tasks]
        for f in as_completed(futures):
            try:
                result = f.result()
            except BrokenProcessPool as exc:
                raise EvaluationError(f"a worker process died ({exc}); finished rounds are "
                                      "kept, rerun the same command to resume") from exc
            yield result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------------- the run


def check_scenes(cfg: RunSettings) -> str:
    """The object set the scenes draw from (the kind's test set by default); a clear error
    for an unknown scene kind or object set, before any server call."""
    try:
        object_set = get_scene_kind(cfg.scene).object_set(cfg.object_set)
        get_object_set(object_set)
    except KeyError as exc:
        raise EvaluationError(exc.args[0]) from None
    return object_set


def resolve_models(cfg: RunSettings) -> list[ModelRef]:
    """Check the requested models against the server (waiting for it to come up) and
    name the default model when none was given."""
    with Client(cfg.server, transport=cfg.transport, timeout=cfg.request_timeout_s) as client:
        listing = retry_call(lambda: client.models(), initial_s=cfg.retry_initial_s,
                             max_s=cfg.retry_max_s, budget_s=cfg.retry_budget_s,
                             retryable=RETRYABLE)
    available = {m.name: m for m in listing.models}
    specs = cfg.models or [listing.default_model]
    refs = []
    for spec in specs:
        name, version = parse_model_spec(spec)
        if name not in available:
            raise EvaluationError(f"the server has no model {name!r}; it serves: "
                                  f"{', '.join(sorted(available)) or 'nothing'}")
        versions = [v.version for v in available[name].versions]
        if version is not None and version not in versions:
            raise EvaluationError(f"model {name!r} has no version {version}; the server has "
                                  f"{versions}")
        serving = version if version is not None else max(versions, default=None)
        digest = next((v.digest for v in available[name].versions if v.version == serving),
                      None)
        refs.append(ModelRef(name, version, model_label(name, version), serving, digest))
    labels = [r.label for r in refs]
    if len(set(labels)) != len(labels):
        raise EvaluationError(f"a model is listed twice: {labels}")
    return refs


def check_options(cfg: RunSettings, models: list[ModelRef],
                  option_sets: Sequence[dict[str, Any]]) -> None:
    """Ask the server, once per model and set of detect options, whether it takes them,
    on an empty grid (nothing observed: no grasp centres, so no work), so that a value it
    refuses (num_samples over its range, say) is one clear error before any scene is built
    or simulated, not a failure after minutes of ground truth or rounds."""
    empty = np.zeros((40, 40, 40), np.float32)
    with Client(cfg.server, transport=cfg.transport, timeout=cfg.request_timeout_s) as client:
        for model in models:
            for options in option_sets:
                try:
                    retry_call(lambda m=model, o=options: client.detect(
                        empty, model=m.name, version=m.version, seed=0, **{"max_grasps": 1, **o}),
                        initial_s=cfg.retry_initial_s, max_s=cfg.retry_max_s,
                        budget_s=cfg.retry_budget_s, retryable=RETRYABLE)
                except errors.InvalidRequest as exc:
                    given = ", ".join(f"{k} {v}" for k, v in options.items())
                    raise EvaluationError(f"the server refuses the detect options ({given}) "
                                          f"for {model.label}: {exc}") from None


def _check_resume(cfg: EvalConfig, out: Path) -> None:
    path = out / "config.json"
    if not path.exists():
        return
    old = json.loads(path.read_text())
    changed = [f"{k}: was {old.get(k)!r}, now {getattr(cfg, k)!r}" for k in PROTOCOL_KEYS
               if old.get(k) != getattr(cfg, k)]
    if changed:
        raise EvaluationError(f"{out} holds rounds of a different protocol ({'; '.join(changed)})"
                              "; use another --out or the same settings")
    # A rerun may add seeds, rounds and models; one that leaves some out would rewrite the
    # logs, summary and report without the rounds already run.
    old_models = set(old.get("models") or ["(the default model)"])
    new_models = set(cfg.models or ["(the default model)"])
    dropped = [f"seeds {sorted(set(old.get('seeds', [])) - set(cfg.seeds))}"
               if set(old.get("seeds", [])) - set(cfg.seeds) else "",
               f"rounds {cfg.rounds}..{old['rounds'] - 1}"
               if old.get("rounds", 0) > cfg.rounds else "",
               f"models {sorted(old_models - new_models)}" if old_models - new_models else ""]
    dropped = [d for d in dropped if d]
    if dropped:
        raise EvaluationError(f"{out} holds a run of --seeds {old.get('seeds')} --rounds "
                              f"{old.get('rounds')} --model {old.get('models') or '(default)'}; "
                              f"this one leaves out {', '.join(dropped)}, so its report would "
                              "drop them: pass them too (a rerun may add seeds, rounds and "
                              "models) or use another --out")


def _check_round_version(path: Path, model: ModelRef, out: Path) -> None:
    """A finished round is reused on resume only if the version that answered it is the
    one the server answers with now: an unpinned model that got a new version would
    otherwise mix two checkpoints in one row of the table."""
    if model.serving is None:
        return
    rec = json.loads(path.read_text())
    old = sorted({int(q["model_version"]) for q in rec.get("requests", [])
                  if q.get("model_version") is not None})
    if old and old != [model.serving]:
        was = ", ".join(str(v) for v in old)
        raise EvaluationError(
            f"{out} holds rounds of {model.label} answered by version {was}, but the server "
            f"now answers with version {model.serving}; use another --out, or pin the old "
            f"version (--model {model.name}:{old[0]})")
    # every request records its digest; rounds written before that carry it in their steps
    digests = sorted({q["model_digest"] for q in rec.get("requests", []) + rec.get("steps", [])
                      if q.get("model_digest")})
    other = [d for d in digests if d != model.digest]
    if model.digest and other:
        raise EvaluationError(
            f"{out} holds rounds of {model.label} version {model.serving} answered by other "
            f"weights (digest {other[0][:12]}, now {model.digest[:12]}: the version was "
            "replaced); use another --out")


def _progress(total: int, enabled: bool) -> Any:
    # rate_noinv: always rounds/s (tqdm would switch to s/round below one round a second).
    return tqdm(total=total, unit="round", desc="clutter removal", disable=not enabled,
                file=sys.stderr, smoothing=0.1,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} "
                           "[{elapsed}<{remaining}, {rate_noinv_fmt}]")


def _store_round(out: Path, rec: dict[str, Any], snapshots: dict[str, bytes]) -> None:
    """Keep a finished round: its pictures, its file (what a rerun skips on), the logs."""
    for name, data in snapshots.items():
        atomic_write(out / "figures" / rec["model"] / name, data)
    atomic_write(round_path(out, rec["model"], rec["seed"], rec["round"]), json.dumps(rec))
    _append_lines(out / "grasps.jsonl", _grasp_lines(rec))
    csv_path = out / "rounds.csv"
    _append_lines(csv_path, _csv_text([_round_row(rec)],
                                      header=not csv_path.exists()).splitlines())


def run_evaluation(config: EvalConfig | dict[str, Any], merge: Sequence[Path] = ()
                   ) -> dict[str, Any]:
    """Run (or resume) the benchmark described by `config`; return the summary dict
    {model label: {"gsr": {"mean", "std", "val"}, "dr": {...}, ...}} also written to
    `out/summary.json` (Table I also shows the runs in the `merge` folders). Raises
    EvaluationError when the run cannot finish; the rounds that did finish stay on disk
    and a rerun with the same config picks up from there."""
    cfg = config if isinstance(config, EvalConfig) else EvalConfig.from_dict(config)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    _check_resume(cfg, out)
    check_scenes(cfg)
    models = resolve_models(cfg)
    check_options(cfg, models, [cfg.detect_options()])
    atomic_write(out / "config.json", json.dumps(cfg.to_dict(), indent=2))

    figure_seed, figure_round = cfg.seeds[0], 0
    tasks = []
    for model in models:
        for seed in cfg.seeds:
            for r in range(cfg.rounds):
                done = round_path(out, model.label, seed, r)
                if done.exists():
                    _check_round_version(done, model, out)
                    continue
                capture = (seed, r) == (figure_seed, figure_round) and cfg.figure_steps > 0
                tasks.append((model, seed, r, capture))

    failures: list[dict[str, Any]] = []
    failed_in_a_row = 0
    bar = _progress(len(tasks), cfg.progress)
    try:
        # Closed explicitly so that an abort stops the workers now, not when the
        # traceback is collected.
        with closing(_results(cfg, tasks)) as results:
            for result in results:
                if result["status"] == "ok":
                    _store_round(out, result["record"], result["snapshots"])
                    failed_in_a_row = 0
                    bar.update(1)
                    continue
                failures.append(result)
                _append_lines(out / "failures.jsonl", [json.dumps(result)])
                if result["status"] == "fatal":
                    raise EvaluationError(f"the server refused a request ({result['error']}); "
                                          "finished rounds are kept")
                failed_in_a_row += 1
                if failed_in_a_row >= cfg.max_failed_rounds:
                    raise EvaluationError(
                        f"{failed_in_a_row} rounds in a row could not reach the server (last: "
                        f"{result['error']}); finished rounds are kept in {out}, rerun the same "
                        "command to resume")
    finally:
        bar.close()
        summary = finish(out, cfg, models, merge)
    if failures:
        summary_failed = {f"{f['model']} seed {f['seed']} round {f['round']}": f["error"]
                          for f in failures}
        raise EvaluationError(f"{len(failures)} rounds failed and will be retried on the next "
                              f"run: {summary_failed}")
    return summary


def summarize(out: Path, cfg: EvalConfig, models: list[ModelRef]) -> dict[str, Any]:
    """Summary per model from the round files: GSR/DR per seed, mean ± population std."""
    summary: dict[str, Any] = {}
    for model in models:
        recs = load_rounds(out, model.label, cfg)
        per_seed: dict[int, list[metrics.RoundTally]] = {}
        for (seed, _), rec in sorted(recs.items()):
            per_seed.setdefault(seed, []).append(
                metrics.RoundTally(rec["objects"], rec["attempts"], rec["successes"]))
        if not per_seed:
            continue
        s = metrics.seed_summary(per_seed)
        ends: dict[str, int] = {}
        for rec in recs.values():
            ends[rec["end"]] = ends.get(rec["end"], 0) + 1
        s["per_seed"] = {
            str(seed): {"rounds": len(ts), "attempts": sum(t.attempts for t in ts),
                        "successes": sum(t.successes for t in ts),
                        "objects": sum(t.objects for t in ts)}
            for seed, ts in per_seed.items()}
        s["missing_rounds"] = len(cfg.seeds) * cfg.rounds - len(recs)
        reqs = [q for rec in recs.values() for q in rec["requests"]]
        s["versions"] = sorted({q["model_version"] for q in reqs})
        s["latency_ms_mean"] = float(np.mean([q["latency_ms"] for q in reqs])) if reqs else 0.0
        s["requests"] = len(reqs)
        s["round_seconds_mean"] = float(np.mean([rec["seconds"] for rec in recs.values()]))
        s["end_reasons"] = dict(sorted(ends.items()))
        summary[model.label] = s
    return summary


def finish(out: Path, cfg: EvalConfig, models: list[ModelRef], merge: Sequence[Path] = ()
           ) -> dict[str, Any]:
    """Rewrite the logs in (model, seed, round) order, the summary, table and report (whose
    Table I also shows the runs in the `merge` folders)."""
    object_set = check_scenes(cfg)
    grasp_lines: list[str] = []
    rows: list[dict[str, Any]] = []
    for model in models:
        for _, rec in sorted(load_rounds(out, model.label, cfg).items()):
            grasp_lines += _grasp_lines(rec)
            rows.append(_round_row(rec))
    atomic_write(out / "grasps.jsonl", "".join(line + "\n" for line in grasp_lines))
    atomic_write(out / "rounds.csv", _csv_text(rows, header=True))
    summary = summarize(out, cfg, models)
    for s in summary.values():
        s.update(scene=cfg.scene, object_set=object_set, noise=cfg.noise)
    atomic_write(out / "summary.json", json.dumps(summary, indent=2))
    if summary:
        report.write_table(out, merge)
    report.write_report(out, merge)
    return summary


def rebuild_report(cfg: EvalConfig, merge: Sequence[Path] = ()) -> dict[str, Any]:
    """Summary, logs, table and report from the round files under `cfg.out`, without a
    server: the models are the folders under rounds/ (in `cfg.models` order if given).
    Table I also shows the runs in the `merge` folders (e.g. the other scene kind)."""
    out = Path(cfg.out)
    saved = out / "config.json"
    if saved.exists():
        old = json.loads(saved.read_text())
        cfg = EvalConfig.from_dict({**old, "out": cfg.out, "models": cfg.models or old["models"]})
    if cfg.models:
        models = [ModelRef(*parse_model_spec(m), model_label(*parse_model_spec(m)))
                  for m in cfg.models]
    else:
        models = [ModelRef(p.name, None, p.name) for p in sorted((out / "rounds").glob("*"))
                  if p.is_dir()]
    if not models:
        raise EvaluationError(f"no finished rounds under {out / 'rounds'}")
    return finish(out, cfg, models, merge)


def format_summary(summary: dict[str, Any]) -> str:
    """One line per model: GSR and DR mean ± std over seeds."""
    lines = []
    for label, s in summary.items():
        lines.append(f"{label}: GSR {s['gsr']['mean']:.1f} ± {s['gsr']['std']:.1f} %, "
                     f"DR {s['dr']['mean']:.1f} ± {s['dr']['std']:.1f} % "
                     f"({s['rounds']} rounds, {s['attempts']} grasps)")
    return "\n".join(lines)
