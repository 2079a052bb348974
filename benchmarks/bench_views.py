"""Detect from depth: what fusing a camera view costs, on its own and in a detect.

    python benchmarks/bench_views.py [--repeats 200] [--requests 30] [--models models]
                                     [--model NAME] [--no-server]

Prints, for the recorded 640 x 480 example view (client/examples/depth/):
- fusion: p50 / p90 of `vgiga_proto.fusion.TsdfFusion.integrate` of the view into a fresh
  40^3 volume (the fusion alone; target: p50 <= 10 ms on the 2-core machine), and its CPU
  time, in a process whose allocator is tuned as the server's is;
- request: p50 of the service's whole depth path before inference
  (`contract.request_from_json`: base64, PNG or raw decoding, the checks, fusion) for the
  PNG form and the raw float32 form, against the TSDF request's;
- detect: a real server on the shipped models (subprocess, loopback), the same scene sent
  as the harness's TSDF and as the depth PNG, alternating request by request so that
  background load hits both; p50 of each (client side, REST) and their ratio (target:
  depth <= 1.25 x TSDF).
"""

from __future__ import annotations

import argparse
import base64
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "client" / "examples" / "depth"


def _p(ts: list[float], q: float) -> float:
    return float(np.percentile(ts, q)) * 1000.0


def _time(fn, repeats: int, cpu: list[float] | None = None) -> list[float]:
    """Wall times of `repeats` calls (and, into `cpu`, this process's CPU time of each:
    what the call costs whatever else the machine runs)."""
    out = []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
        if cpu is not None:
            cpu.append(time.process_time() - c0)
    return out


def _load_example() -> tuple[np.ndarray, dict, dict, dict, bytes]:
    from vgiga_service.views import decode_png16

    png = (EXAMPLE / "depth.png").read_bytes()
    intr = json.loads((EXAMPLE / "intrinsics.json").read_text())
    cam = json.loads((EXAMPLE / "camera_pose.json").read_text())
    ws = json.loads((EXAMPLE / "workspace.json").read_text())
    depth = decode_png16(png, "depth").astype(np.float32) * np.float32(0.001)
    depth[depth == 0] = np.nan
    return depth, intr, cam, ws, png


def bench_fusion(repeats: int) -> None:
    from vgiga.inference import retain_freed_memory
    from vgiga_proto.fusion import Intrinsics, TsdfFusion, cam_from_grid, pose_matrix
    from vgiga_service.contract import request_from_json

    # The server's process keeps freed memory (the model core tunes glibc's malloc when a
    # detector is built); measured without it, every fusion's temporaries are fresh pages
    # (about twice the CPU time on the development machine).
    tuned = retain_freed_memory()

    depth, intr, cam, ws, png = _load_example()
    k = Intrinsics(**intr)
    pose = cam_from_grid(
        pose_matrix([cam["position"][a] for a in "xyz"], [cam["orientation"][a] for a in "xyzw"]),
        pose_matrix([ws["position"][a] for a in "xyz"], [ws["orientation"][a] for a in "xyzw"]))
    cpu: list[float] = []
    ts = _time(lambda: TsdfFusion().integrate(depth, k, pose), repeats, cpu)
    load = Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"
    print(f"fusion of one {k.width}x{k.height} view into 40^3: p50 {_p(ts, 50):.2f} ms, "
          f"p90 {_p(ts, 90):.2f} ms, CPU time p50 {_p(cpu, 50):.2f} ms ({repeats} runs, "
          f"load average {load}, malloc tuned as in the server: {tuned}; target p50 <= 10 ms)")
    raw = np.nan_to_num(depth, nan=0.0).astype("<f4")
    bodies = {
        "png (uint16 mm)": {"depth": {"shape": list(depth.shape), "dtype": "uint16",
                                      "encoding": "png", "data": base64.b64encode(png).decode()},
                            "depth_scale": 0.001},
        "raw float32 m": {"depth": {"shape": list(depth.shape), "dtype": "float32",
                                    "data": base64.b64encode(raw.tobytes()).decode()}},
    }
    grid = np.zeros((40, 40, 40), np.float32)
    grid[:, :, :8] = 0.5
    tsdf_body = {"tsdf": {"shape": [40, 40, 40], "dtype": "float32",
                          "data": base64.b64encode(grid.tobytes()).decode()}}
    ts = _time(lambda: request_from_json(tsdf_body), max(20, repeats // 4))
    print(f"request parse, TSDF body: p50 {_p(ts, 50):.2f} ms")
    for name, image in bodies.items():
        body = {"views": [dict(image, intrinsics=intr, camera_pose=cam)], "workspace": ws}
        ts = _time(lambda b=body: request_from_json(b), max(20, repeats // 4))
        print(f"request parse + checks + fusion, depth {name}: p50 {_p(ts, 50):.2f} ms")


def bench_detect(models: str, model: str | None, requests: int) -> None:
    from vgiga_client import Client, DepthView
    from vgiga_sim.camera import CameraIntrinsic, eval_side_view, render
    from vgiga_sim.scenes import SceneSpec, build_scene
    from vgiga_sim.tsdf import fuse
    from vgiga_sim.world import World

    _, intr, cam, ws, png = _load_example()
    with World(0) as world:
        build_scene(world, SceneSpec.load(ROOT / "client" / "examples" / "scene_pile_seed0.json"))
        depth, _ = render(world.client, CameraIntrinsic(), eval_side_view())
    grid = fuse([depth], [eval_side_view()]).get_grid()
    proc = subprocess.Popen(
        [sys.executable, "-m", "vgiga_cli", "serve", "--models", models, "--host", "127.0.0.1",
         "--http-port", "0", "--grpc-port", "0", "--log-level", "warning"],
        stdout=subprocess.PIPE, text=True)
    try:
        ports = json.loads(next(line for line in proc.stdout if line.startswith("{")))
        view = DepthView(intr, cam, png, depth_scale=0.001)
        times: dict[str, list[float]] = {"tsdf": [], "depth": []}
        with Client(f"http://127.0.0.1:{ports['http_port']}", timeout=120) as c:
            c.wait_ready(120)
            calls = {"tsdf": lambda: c.detect(grid, model=model, seed=0),
                     "depth": lambda: c.detect_views(view, ws, model=model, seed=0)}
            for fn in calls.values():  # warm both paths
                fn()
            for i in range(2 * requests):
                name = ("tsdf", "depth")[(i + i // 2) % 2]  # t d d t t d d t ...
                t0 = time.perf_counter()
                calls[name]()
                times[name].append(time.perf_counter() - t0)
        a, b = _p(times["tsdf"], 50), _p(times["depth"], 50)
        print(f"detect ({model or 'default model'}, REST, {requests} each, alternating): "
              f"TSDF p50 {a:.1f} ms, depth PNG p50 {b:.1f} ms, ratio depth / TSDF "
              f"{b / a:.3f} (target <= 1.25)")
    finally:
        proc.terminate()
        proc.wait(30)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--requests", type=int, default=30)
    p.add_argument("--models", default=str(ROOT / "models"))
    p.add_argument("--model", default=None)
    p.add_argument("--no-server", action="store_true", help="only the fusion figures")
    args = p.parse_args()
    bench_fusion(args.repeats)
    if not args.no_server:
        bench_detect(args.models, args.model, args.requests)


if __name__ == "__main__":
    main()
