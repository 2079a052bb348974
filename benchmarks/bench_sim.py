"""Simulator speed and memory: the figures that set the data-generation targets.

Prints, per scene kind: scene build time, render time (one side view and six
data-generation views), 40^3 and 120^3 fusion times; grasp-trial times split by how the
trial ended (fail early on contact vs close-and-lift), the outcome mix of GIGA-style
trials (cloud points, depth U(-5, 55) mm, 6 yaws, state restored per trial), the implied
labelled grasp points per second for one worker, and the peak RSS of this process.
Times are CPU seconds of this process (time.process_time), so that other jobs on a
shared machine do not inflate them; the wall time of the whole run is printed last.

    python benchmarks/bench_sim.py [--scenes 4] [--points 60]
"""

from __future__ import annotations

import argparse
import resource
import time
from collections import defaultdict

import numpy as np
from scipy.spatial.transform import Rotation

from vgiga_sim.camera import CameraIntrinsic, datagen_views, eval_side_view, render
from vgiga_sim.gripper import Gripper, Outcome
from vgiga_sim.scenes import generate_scene
from vgiga_sim.transform import Transform
from vgiga_sim.tsdf import fuse
from vgiga_sim.world import World

YAWS = np.arange(6) * np.pi / 6


def grasp_frame(point: np.ndarray, normal: np.ndarray, depth: float) -> Transform:
    """Grasp at `depth` (m) outside the surface, approaching along -normal (yaw 0)."""
    z = -normal / np.linalg.norm(normal)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.99 else np.array([0.0, 1.0, 0.0])
    y = np.cross(z, ref)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return Transform(Rotation.from_matrix(np.column_stack([x, y, z])), point + depth * normal)


def bench_kind(kind: str, n_scenes: int, n_points: int, seed: int) -> dict:
    t = defaultdict(list)
    trials: dict[Outcome, list[float]] = defaultdict(list)
    points_with_success = 0
    points = 0
    intr = CameraIntrinsic()
    rng = np.random.default_rng(seed)
    with World(seed) as world:
        for s in range(n_scenes):
            t0 = time.process_time()
            generate_scene(world, kind, int(rng.poisson(4) + 1), seed + s)
            t["build"].append(time.process_time() - t0)
            t0 = time.process_time()
            side, _ = render(world.client, intr, eval_side_view())
            t["render side view"].append(time.process_time() - t0)
            views = datagen_views(rng, 6)
            t0 = time.process_time()
            depths = [render(world.client, intr, v)[0] for v in views]
            t["render 6 views"].append(time.process_time() - t0)
            t0 = time.process_time()
            fuse([side], [eval_side_view()]).get_grid()
            t["fuse 40^3 (1 view) + grid"].append(time.process_time() - t0)
            t0 = time.process_time()
            cloud = fuse(depths, views, resolution=120).get_cloud()
            t["fuse 120^3 (6 views) + cloud"].append(time.process_time() - t0)
            gripper = Gripper(world)
            state = world.save_state()
            candidates = np.flatnonzero(cloud.normals[:, 2] > -0.1)
            for _ in range(n_points if len(candidates) else 0):
                i = rng.choice(candidates)
                base = grasp_frame(cloud.points[i], cloud.normals[i], rng.uniform(-0.005, 0.055))
                any_success = False
                for yaw in YAWS:
                    world.restore_state(state)
                    pose = Transform(base.rotation * Rotation.from_euler("z", yaw),
                                     base.translation)
                    t0 = time.process_time()
                    out = gripper.execute(pose)
                    trials[out.reason].append(time.process_time() - t0)
                    any_success |= out.success
                points += 1
                points_with_success += any_success
            world.remove_state(state)
    return {"times": t, "trials": trials, "points": points,
            "points_with_success": points_with_success}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4, help="scenes per kind")
    parser.add_argument("--points", type=int, default=60, help="grasp points per scene")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    wall, cpu = time.perf_counter(), time.process_time()
    for kind in ("pile", "packed"):
        r = bench_kind(kind, args.scenes, args.points, args.seed)
        print(f"== {kind}: {args.scenes} scenes, {r['points']} grasp points x 6 yaws")
        for name, values in r["times"].items():
            print(f"  {name:32s} {1e3 * np.mean(values):8.1f} ms CPU (mean)")
        trials = r["trials"]
        n = sum(len(v) for v in trials.values())
        early = trials[Outcome.COLLISION_PREGRASP] + trials[Outcome.COLLISION_APPROACH]
        lifted = trials[Outcome.SUCCESS] + trials[Outcome.SLIPPED_OR_EMPTY]
        for label, values in (("fail early on contact", early), ("close and lift", lifted),
                              ("all trials", early + lifted)):
            if values:
                print(f"  trial: {label:24s} {1e3 * np.mean(values):8.2f} ms CPU mean, "
                      f"{100 * len(values) / n:5.1f} % of trials")
        for outcome in Outcome:
            print(f"  outcome {outcome.name:20s} {100 * len(trials[outcome]) / max(n, 1):5.1f} %")
        print(f"  grasp points with a successful yaw: "
              f"{100 * r['points_with_success'] / max(r['points'], 1):.1f} %")
        per_scene = sum(np.mean(v) for v in r["times"].values())
        trial_time = np.mean(early + lifted) if n else float("nan")
        rate = 120 / (per_scene + 120 * 6 * trial_time)
        print(f"  implied rate, 1 worker, 120 points/scene: {rate:.1f} labelled points/s")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS of this simulator process: {peak_mb:.0f} MB")
    print(f"whole run: {time.process_time() - cpu:.1f} s CPU, "
          f"{time.perf_counter() - wall:.1f} s wall")


if __name__ == "__main__":
    main()
