"""Long-run memory of the server: resident set size after warm-up, over tens of thousands of
requests. Not a timed test: it prints the curve and the growth for a reader to judge.

    python benchmarks/bench_memory.py [--models DIR] [--requests 20000] [--warmup 500]
                                      [--clients 4] [--points 20]

A real `vgiga serve` runs on loopback (without --models, over a randomly initialised
vgiga checkpoint in the real format: memory does not depend on the weights' values).
`--clients` threads send small detects (REST binary, gRPC and REST JSON in turn), one
request in ten a bad one (422 / INVALID_ARGUMENT), and one in fifty cancelled by its
client (a deadline of 1 ms), so that the error and the dropped-work paths run as often as
in a long day of traffic. The server's VmRSS (/proc/<pid>/status) is read at `--points`
evenly spaced moments after warm-up; the last line gives the growth from the first point
to the last and its least-squares slope per 10 000 requests.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from vgiga_client import Client, VgigaError

SMALL = {"num_samples": 1, "max_grasps": 2, "min_quality": 0.0, "seed": 1}


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS")


def start(models: Path) -> tuple[subprocess.Popen, dict]:
    cmd = [sys.executable, "-m", "vgiga_cli", "serve", "--models", str(models), "--host",
           "127.0.0.1", "--http-port", "0", "--grpc-port", "0", "--log-level", "error"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    ports: dict = {}
    for line in proc.stdout:  # type: ignore[union-attr]
        event = json.loads(line) if line.startswith("{") else {}
        if event.get("event") == "listening":
            ports = event
        if event.get("event") == "ready":
            return proc, ports
    raise RuntimeError(f"the server did not become ready (exit {proc.poll()})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--requests", type=int, default=20000)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--points", type=int, default=20)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    models = args.models
    if models is None:
        from vgiga.checkpoint import save_random_checkpoint

        models = Path(tmp.name)
        save_random_checkpoint(models / "vgiga" / "1", "vgiga", seed=0)
    proc, ports = start(models)
    urls = [f"http://127.0.0.1:{ports['http_port']}", f"grpc://127.0.0.1:{ports['grpc_port']}"]
    from vgiga.synthetic import demo_tsdf

    grid = demo_tsdf().astype(np.float32)
    counter = {"sent": 0, "ok": 0, "refused": 0, "cancelled": 0, "other": 0}
    lock = threading.Lock()
    total = args.warmup + args.requests

    def client_loop(i: int) -> None:
        clients = [Client(urls[0], timeout=60), Client(urls[1], timeout=60),
                   Client(urls[0], timeout=60, encoding="json")]
        k = i
        while True:
            with lock:
                if counter["sent"] >= total:
                    break
                counter["sent"] += 1
                n = counter["sent"]
            c = clients[k % len(clients)]
            k += 1
            try:
                if n % 10 == 0:
                    c.detect(grid, **dict(SMALL, max_grasps=0))  # refused: 422
                elif n % 50 == 1:
                    c.detect(grid, timeout=0.001, **SMALL)
                else:
                    c.detect(grid, **SMALL)
                key = "ok"
            except VgigaError as exc:
                key = ("refused" if exc.code == "invalid_argument" else
                       "cancelled" if exc.code == "deadline_exceeded" else "other")
                if key == "other":
                    print(f"unexpected: {type(exc).__name__}: {exc}", flush=True)
            except Exception as exc:  # counted, and shown: the run must not stall on it
                key = "other"
                print(f"unexpected: {type(exc).__name__}: {exc}", flush=True)
            with lock:
                counter[key] += 1
        for c in clients:
            c.close()

    threads = [threading.Thread(target=client_loop, args=(i,)) for i in range(args.clients)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    curve: list[tuple[int, float]] = []
    marks = [args.warmup + round(j * args.requests / (args.points - 1))
             for j in range(args.points)]
    try:
        for mark in marks:
            while counter["ok"] + counter["refused"] + counter["cancelled"] + \
                    counter["other"] < mark and any(t.is_alive() for t in threads):
                time.sleep(0.05)
            curve.append((mark - args.warmup, rss_mb(proc.pid)))
            print(f"after {mark - args.warmup:6d} requests (+{args.warmup} warm-up): "
                  f"RSS {curve[-1][1]:7.1f} MB   ({time.monotonic() - t0:6.1f} s)", flush=True)
        for t in threads:
            t.join()
    finally:
        proc.terminate()
        proc.wait(30)
        tmp.cleanup()
    x = np.array([c[0] for c in curve], float)
    y = np.array([c[1] for c in curve], float)
    slope = float(np.polyfit(x, y, 1)[0]) * 10000 if len(x) > 1 else float("nan")
    print(f"requests: {counter}")
    print(f"RSS after warm-up: first {y[0]:.1f} MB, last {y[-1]:.1f} MB, max {y.max():.1f} MB; "
          f"growth {y[-1] - y[0]:+.1f} MB; slope {slope:+.2f} MB per 10 000 requests")
    return 0 if counter["other"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
