"""One clutter-removal round, played by a worker that owns a World, a camera, a gripper
and a client."""

from __future__ import annotations

import io
import json
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from vgiga_client import Client, DepthView
from vgiga_proto.grid import MAX_OPENING
from vgiga_sim import camera, metrics, noise, tsdf, viewer_rounds
from vgiga_sim.evaluate.server import RETRYABLE, retry_call, say_retry
from vgiga_sim.evaluate.settings import (
    EvalConfig,
    ModelRef,
    detect_seed,
    noise_seed,
    scene_seed,
    view_seed,
)
from vgiga_sim.gripper import Gripper
from vgiga_sim.scenes import generate_scene
from vgiga_sim.transform import Transform
from vgiga_sim.world import World

# With --input depth the world frame is the caller's frame, and the grid's corner is its
# origin (the simulator's workspace convention).
WORKSPACE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
             "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


class RoundRunner:
    """A World, the side-view camera, a gripper and a client: what one worker owns."""

    def __init__(self, cfg: EvalConfig) -> None:
        self.cfg = cfg
        self.world = World(0)
        self.gripper = Gripper(self.world)
        self.intrinsic = camera.CameraIntrinsic()
        self.extrinsic = camera.eval_side_view()  # the current observation's first camera
        self.views = [self.extrinsic]
        self.client = Client(cfg.server, transport=cfg.transport, timeout=cfg.request_timeout_s)
        self._cloud_pool = ThreadPoolExecutor(1, thread_name_prefix="cloud")

    def close(self) -> None:
        self._cloud_pool.shutdown()
        self.world.close()
        self.client.close()

    def observe(self, rng: np.random.Generator, rgb: bool = False,
                view_rng: np.random.Generator | None = None
                ) -> tuple[np.ndarray, list[np.ndarray], float, np.ndarray | None]:
        """Render the views of `cfg.view` (drawn from `view_rng`; the side view needs none)
        with noise; (40^3 wire-encoded TSDF, the noisy depth images, seconds spent on the
        40^3 fusion, rgb of the first view or None). Sets `self.views` (T_cam_world)."""
        self.views = camera.observation_views(self.cfg.view, view_rng)
        self.extrinsic = self.views[0]
        depths, image = [], None
        for i, view in enumerate(self.views):
            depth, img = camera.render(self.world.client, self.intrinsic, view, rgb=rgb and i == 0)
            depths.append(noise.apply_noise(depth, self.cfg.noise, rng))
            image = img if i == 0 else image
        t0 = time.perf_counter()
        grid40 = tsdf.fuse(depths, self.views, self.intrinsic).get_grid()
        return grid40, depths, time.perf_counter() - t0, image

    def cloud_points(self, depths: list[np.ndarray], views: list[Transform]
                     ) -> tuple[int, float]:
        """(points in the cropped 120^3 cloud of `depths`, seconds it took)."""
        t0 = time.perf_counter()
        cloud = tsdf.fuse(depths, views, self.intrinsic,
                          resolution=tsdf.CLOUD_RESOLUTION).get_cloud()
        return len(cloud), time.perf_counter() - t0

    def depth_views(self, depths: list[np.ndarray]) -> list[DepthView]:
        """The observation as a robot would send it: each depth image (beyond the far
        plane as no return, the pixels the harness's fusion skips) with the camera's
        pose in the world frame, which is the grid frame (workspace = identity)."""
        intr = {"fx": self.intrinsic.fx, "fy": self.intrinsic.fy, "cx": self.intrinsic.cx,
                "cy": self.intrinsic.cy, "width": self.intrinsic.width,
                "height": self.intrinsic.height}
        out = []
        for depth, view in zip(depths, self.views, strict=True):
            pose = view.inverse()
            out.append(DepthView(intr, (pose.translation, pose.quat),
                                 np.where(depth <= camera.FAR, depth, 0.0).astype(np.float32)))
        return out

    def detect(self, model: ModelRef, volume: np.ndarray, seed: int,
               retries: list[dict[str, Any]], depths: list[np.ndarray] | None = None
               ) -> tuple[Any, float]:
        """One detect request with retry and backoff; (response, client-side latency ms).
        With `cfg.input` "depth" it sends `depths` (the images `volume` was fused from)."""
        cfg = self.cfg
        options = cfg.detect_options()

        def call() -> tuple[Any, float]:
            t0 = time.perf_counter()
            if cfg.input == "depth":
                resp = self.client.detect_views(self.depth_views(depths or []), WORKSPACE,
                                                model=model.name, version=model.version,
                                                seed=seed, **options)
            else:
                resp = self.client.detect(volume, model=model.name, version=model.version,
                                          seed=seed, **options)
            return resp, 1000.0 * (time.perf_counter() - t0)

        def note(exc: BaseException, delay: float) -> None:
            retries.append({"error": f"{type(exc).__name__}: {exc}", "wait_s": delay,
                            "time": time.time()})
            say_retry(exc, delay)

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
        view_rng = np.random.default_rng(view_seed(seed, round_id))
        rule = metrics.ConsecutiveFailures(cfg.max_consecutive_failures)
        steps: list[dict[str, Any]] = []
        retries: list[dict[str, Any]] = []
        requests: list[dict[str, Any]] = []
        snapshots: dict[str, bytes] = {}
        views: list[dict[str, Any]] = []  # what the viewer steps through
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
            volume, depths, integration_s, rgb = self.observe(rng, rgb=snap, view_rng=view_rng)
            phases["observe"] += time.perf_counter() - t0
            # The 120^3 cloud only decides whether the workspace looks empty (docs/simulation.md,
            # benchmark); it is fused while the server works on the request, whose answer is
            # dropped when the cloud is empty, so the outcome is the same as in sequence.
            cloud = self._cloud_pool.submit(self.cloud_points, depths, self.views)
            t0 = time.perf_counter()
            resp, latency_ms = self.detect(model, volume, detect_seed(seed, round_id, step),
                                           retries, depths)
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
                views.append(viewer_rounds.step_entry(step, volume, resp, None,
                                                      "no grasp returned"))
                if snap:
                    snapshots[f"{seed}-{round_id}-{step}.npz"] = self._snapshot(
                        seed, round_id, step, rgb, resp, "no grasp returned")
                end = "no_detection"
                break
            g = resp.grasps[0]
            pose = Transform.from_pose(g.position, g.orientation)
            aimed = self.world.nearest_object(np.asarray(g.position, float))
            names = {b: inst.model.name for b, inst in self.world.objects.items()}
            t0 = time.perf_counter()
            outcome = self.gripper.execute(pose, remove=True, allow_contact=True)
            phases["execute"] += time.perf_counter() - t0
            success = bool(outcome.success)
            successes += int(success)
            rule.record(success)
            views.append(viewer_rounds.step_entry(step, volume, resp, 0,
                                                  outcome.reason.name.lower()))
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
                # the object nearest the grasp centre before the grasp (None: nothing within
                # 5 cm), and the one lifted (None: nothing held)
                "target": None if aimed is None else aimed.model.name,
                "lifted": names.get(outcome.grasped_body) if success else None,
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
        rec = {
            "model": model.label, "model_name": model.name, "pinned_version": model.version,
            "seed": seed, "round": round_id, "scene_seed": s_seed,
            "scene": json.loads(spec.to_json()), "objects": objects,
            "attempts": len(steps), "successes": successes, "end": end, "steps": steps,
            "requests": requests, "retries": retries, "seconds": time.perf_counter() - t_start,
            "phases_s": phases,
        }
        version = requests[-1]["model_version"] if requests else model.version
        snapshots[viewer_rounds.round_file_name(seed, round_id)] = viewer_rounds.round_document(
            rec, views, cfg.scene, [viewer_rounds.camera_entry(self.extrinsic, self.intrinsic)],
            cfg.detect_options(), version)
        return rec, snapshots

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
