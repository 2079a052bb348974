"""Data-generation speed and memory. A benchmark, not a test: it prints.

Runs `vgiga generate` (the real runner, spawned workers, real PyBullet and Open3D) into a
temporary folder, once with 1 worker and once with 2, and prints:
- labelled grasp points per second (a point = its whole 6-yaw sweep), steady state
  (from the first finished scene to the last) and overall (including worker start-up),
  and per CPU-second of a worker (unaffected by other jobs on a shared machine);
- time per trial, split into trials that fail on contact before closing and trials that
  close and lift, with their shares;
- the positive fraction (grasp points with a successful yaw, and single trials);
- where a scene's time goes (build, render + fuse, occupancy, trials);
- resident memory of each worker after each scene over the long run, and its peak.

    python benchmarks/bench_datagen.py [--scenes1 8] [--scenes2 40] [--scene pile]

Numbers depend on the machine and on what else runs on it: `uptime` is printed too.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from vgiga_sim.datagen import GenerateConfig, SceneResult
from vgiga_sim.datagen_runner import generate

MB = 1 << 20


def run(config: GenerateConfig, workers: int) -> tuple[float, list[tuple[float, SceneResult]]]:
    """Generate into a temporary folder; (wall seconds, [(finish time, result)])."""
    done: list[tuple[float, SceneResult]] = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        generate(config, Path(tmp) / "data", workers=workers, progress=False,
                 on_scene=lambda r: done.append((time.perf_counter() - t0, r)))
        return time.perf_counter() - t0, done


def report(title: str, wall: float, done: list[tuple[float, SceneResult]]) -> None:
    points = sum(r.counts["grasp_points"] for _, r in done)
    print(f"\n== {title}: {len(done)} scenes, {points} grasp points, {wall:.1f} s wall")
    if len(done) > 1:
        steady = sum(r.counts["grasp_points"] for _, r in done[1:]) / (done[-1][0] - done[0][0])
        print(f"labelled grasp points/s: {steady:.1f} steady state (after the first scene), "
              f"{points / wall:.1f} overall incl. start-up")
    cpu = sum(r.stats["cpu_s"] for _, r in done)
    print(f"per worker: {points / cpu:.1f} labelled grasp points per CPU-second of a worker "
          f"(what one worker makes on a core of its own)")
    early = np.concatenate([r.stats["early_trial_s"] for _, r in done])
    full = np.concatenate([r.stats["full_trial_s"] for _, r in done])
    trials = len(early) + len(full)
    print(f"trials: {trials}; failing on contact before closing: {len(early)} "
          f"({len(early) / trials:.1%}), mean {1e3 * early.mean():.2f} ms, median "
          f"{1e3 * np.median(early):.2f} ms; closing and lifting: {len(full)} "
          f"({len(full) / trials:.1%}), mean {1e3 * full.mean():.0f} ms")
    print(f"  of the trial time: {early.sum() / (early.sum() + full.sum()):.0%} in early "
          f"failures, {full.sum() / (early.sum() + full.sum()):.0%} in close-and-lift")
    pos = sum(r.counts["positives"] for _, r in done)
    pos_trials = sum(r.counts["positive_trials"] for _, r in done)
    print(f"positive fraction: {pos / points:.1%} of grasp points, {pos_trials / trials:.1%} "
          f"of trials")
    parts = ("build_s", "render_s", "occupancy_s", "trials_s")
    mean = {k: np.mean([r.stats[k] for _, r in done]) for k in parts}
    total = sum(mean.values())
    print("per scene (mean s): " + ", ".join(
        f"{k[:-2]} {v:.2f} ({v / total:.0%})" for k, v in mean.items())
        + f"; {np.mean([r.stats['objects'] for _, r in done]):.1f} objects")
    by_worker: dict[int, list[SceneResult]] = defaultdict(list)
    for _, r in done:
        by_worker[r.stats["pid"]].append(r)
    for n, results in enumerate(by_worker.values()):
        rss = [r.stats["rss_bytes"] / MB for r in results]
        picks = sorted({0, 1, len(rss) // 2, len(rss) - 1})
        print(f"worker {n}: {len(results)} scenes; RSS after scene "
              + ", ".join(f"{i + 1}: {rss[i]:.0f} MB" for i in picks)
              + f"; peak {max(r.stats['peak_rss_bytes'] for r in results) / MB:.0f} MB; "
              f"growth from scene 2 to last {rss[-1] - rss[min(1, len(rss) - 1)]:+.0f} MB")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes1", type=int, default=8, help="scenes with 1 worker")
    parser.add_argument("--scenes2", type=int, default=40, help="scenes with 2 workers")
    parser.add_argument("--scene", default="pile", help="scene kind")
    parser.add_argument("--grasps-per-scene", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores; load average before: "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    for workers, scenes in ((1, args.scenes1), (2, args.scenes2)):
        if scenes < 1:
            continue
        config = GenerateConfig(args.scene, None, args.seed, scenes, args.grasps_per_scene)
        wall, done = run(config, workers)
        report(f"W={workers} ({args.scene}, {args.grasps_per_scene} grasp points/scene)",
               wall, done)
    print(f"\nload average after: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
