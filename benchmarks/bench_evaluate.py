"""Clutter-removal evaluation speed: rounds per minute with 1 and 2 workers,
and where a round's time goes (simulator vs inference). A benchmark, not a test: it prints.

Starts a real `vgiga serve` on loopback (over --models, or over a temporary repository
with a random-initialised `vgiga` checkpoint), runs `run_evaluation` (the code behind
`vgiga evaluate`: spawned workers, real PyBullet, Open3D and client) into temporary
folders with W = 1 and W = 2 on the same rounds, and prints:
- rounds per minute, overall (including worker start-up) and steady state (from the
  first finished round to the last);
- per round, the wall time split into scene generation, observation (render + noise +
  40^3 fusion), detect requests (client-side latency; the 120^3 cloud fusion runs
  meanwhile) and grasp execution, and the simulator's share against inference;
- the server's own time per request (from its timing_ms).

    python benchmarks/bench_evaluate.py [--models DIR] [--model NAME] [--rounds 4]
        [--seeds 0 1] [--scene pile]

A random-initialised model fails most grasps, so its rounds are short (2 failures); a
trained model makes longer rounds with more close-and-lift executions. Numbers depend on
the machine and on what else runs on it: `uptime` is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "service"))
from serverproc import start_server, write_version

from vgiga_sim.evaluate import run_evaluation


def run(url: str, out: Path, args: argparse.Namespace, workers: int) -> tuple[float, list[dict]]:
    t0 = time.perf_counter()
    run_evaluation({"server": url, "out": str(out), "rounds": args.rounds, "seeds": args.seeds,
                    "models": [args.model] if args.model else [], "workers": workers,
                    "scene": args.scene, "progress": False, "figure_steps": 0,
                    "min_quality": args.min_quality})
    wall = time.perf_counter() - t0
    recs = [json.loads(p.read_text()) for p in sorted((out / "rounds").rglob("*.json"))]
    return wall, recs


def report(title: str, wall: float, recs: list[dict], done_at: list[float]) -> None:
    n = len(recs)
    print(f"\n== {title}: {n} rounds, {sum(r['attempts'] for r in recs)} grasps, "
          f"{sum(len(r['requests']) for r in recs)} requests, {wall:.1f} s wall")
    print(f"rounds/min: {60 * n / wall:.1f} overall incl. start-up", end="")
    if len(done_at) > 1 and done_at[-1] > done_at[0]:
        print(f", {60 * (len(done_at) - 1) / (done_at[-1] - done_at[0]):.1f} steady state")
    else:
        print()
    phases = {k: np.array([r["phases_s"][k] for r in recs]) for k in recs[0]["phases_s"]}
    total = np.array([r["seconds"] for r in recs])
    print("per round (mean s): " + ", ".join(f"{k} {v.mean():.2f}" for k, v in phases.items())
          + f", total {total.mean():.2f}")
    sim = sum(phases[k].sum() for k in ("scene", "observe", "execute"))
    print(f"simulator side {sim / total.sum():.0%} of round time, detect requests "
          f"{phases['detect'].sum() / total.sum():.0%} (the 120^3 cloud fusion, "
          f"{phases['cloud'].mean():.2f} s per round, overlaps the requests)")
    lat = np.array([q["latency_ms"] for r in recs for q in r["requests"]])
    server = np.array([q["server_ms"] for r in recs for q in r["requests"]], dtype=float)
    print(f"detect latency (client) mean {lat.mean():.0f} ms, median {np.median(lat):.0f} ms; "
          f"server's own time mean {np.nanmean(server):.0f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=None, help="model repository (default: random vgiga)")
    ap.add_argument("--model", default=None, help="model name (default: the server's default)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--scene", default="pile")
    ap.add_argument("--min-quality", type=float, default=None,
                    help="default: 0.9 (GIGA) with --models, 0.0 for the random model, whose "
                         "qualities sit near 0.5 and would end every round at once")
    args = ap.parse_args()
    if args.min_quality is None:
        args.min_quality = 0.9 if args.models else 0.0
    print(f"machine: {os.cpu_count()} CPUs; uptime: {os.popen('uptime').read().strip()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        repo = Path(args.models) if args.models else tmp / "models"
        if not args.models:
            write_version(repo, "vgiga", 1, seed=0)
        server = start_server(repo, tmp / "server.log")
        try:
            for workers in (1, 2):
                out = tmp / f"w{workers}"
                wall, recs = run(server.url, out, args, workers)
                done = sorted(p.stat().st_mtime for p in (out / "rounds").rglob("*.json"))
                report(f"W = {workers}", wall, recs, done)
        finally:
            server.stop()


if __name__ == "__main__":
    main()
