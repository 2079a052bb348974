"""Service overhead benchmark: p50 / p99 latency and throughput of REST JSON, REST binary
and gRPC against the in-process pipeline, with 1 and 8 concurrent clients.

    python benchmarks/bench_service.py [--models DIR] [--requests 40] [--seconds 20]

Targets: REST binary and gRPC p50 with one client <= 1.10 x the in-process p50;
throughput with 8 clients >= 0.9 x the best in-process throughput (sequential or batched),
with no failed request. The server runs as a real `vgiga serve` subprocess on loopback;
the clients run in this process. One-client latencies are sampled interleaved (in-process,
REST binary, gRPC, REST JSON, in turn) so background load on a shared machine hits all of
them alike; throughput phases alternate in-process and service rounds for the same reason.
Without --models, a randomly initialised vgiga checkpoint (real format) is served: the
speed of a network does not depend on its weights.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from vgiga_client import Client
from vgiga_service.commands_impl import SPINCOUNT  # no torch import

# The OpenMP spin-wait `vgiga serve` sets, so that the in-process baseline runs the
# pipeline exactly as the server does (must be set before torch loads).
os.environ.setdefault("GOMP_SPINCOUNT", SPINCOUNT)

TRANSPORTS = ("rest-binary", "grpc", "rest-json")


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


def start_server(models: Path, args: list[str]) -> tuple[subprocess.Popen, dict]:
    cmd = [sys.executable, "-m", "vgiga_cli", "serve", "--models", str(models), "--host",
           "127.0.0.1", "--http-port", "0", "--grpc-port", "0", "--log-level", "warning", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    ports = None
    for line in proc.stdout:  # type: ignore[union-attr]
        event = json.loads(line) if line.startswith("{") else {}
        ports = ports or (event if event.get("event") == "listening" else None)
        if event.get("event") in ("ready", "loaded"):  # the models load after the ports open
            break
    if ports is None or proc.poll() is not None:
        proc.kill()
        raise RuntimeError(f"server did not start (exit {proc.poll()})")
    return proc, ports


def make_client(kind: str, ports: dict) -> Client:
    if kind == "grpc":
        return Client(f"grpc://127.0.0.1:{ports['grpc_port']}", timeout=120)
    return Client(f"http://127.0.0.1:{ports['http_port']}", timeout=120,
                  encoding="json" if kind == "rest-json" else "binary")


def run_clients(call_factory, clients: int, seconds: float) -> dict:
    """`clients` threads calling as fast as they can for `seconds`."""
    lat: list[float] = []
    fails: list[str] = []
    lock = threading.Lock()
    end = time.perf_counter() + seconds

    def worker(i: int) -> None:
        call = call_factory(i)
        k = 0
        while time.perf_counter() < end:
            t = time.perf_counter()
            try:
                call(i * 100_000 + k)
            except Exception as exc:  # a failure is a result here, counted and reported
                with lock:
                    fails.append(f"{type(exc).__name__}: {exc}")
                continue
            finally:
                k += 1
            with lock:
                lat.append(time.perf_counter() - t)

    t0 = time.perf_counter()
    if clients == 1:
        # on this thread: the in-process pipeline runs fastest on the thread whose OpenMP
        # team already exists (a second team makes libgomp stop spin-waiting)
        worker(0)
    else:
        with ThreadPoolExecutor(clients) as pool:
            list(pool.map(worker, range(clients)))
    wall = time.perf_counter() - t0
    return {"n": len(lat), "failed": len(fails), "first_failure": fails[0] if fails else None,
            "p50_ms": pct(lat, 50) * 1e3, "p99_ms": pct(lat, 99) * 1e3,
            "throughput": len(lat) / wall}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, default=None, help="model repository (default: a "
                    "temporary one with a random vgiga checkpoint)")
    ap.add_argument("--model", default="vgiga")
    ap.add_argument("--requests", type=int, default=40,
                    help="one-client samples per path (interleaved)")
    ap.add_argument("--seconds", type=float, default=15.0,
                    help="length of each throughput round")
    ap.add_argument("--rounds", type=int, default=3, help="throughput rounds per path")
    ap.add_argument("--num-samples", type=int, default=10)
    ap.add_argument("--max-grasps", type=int, default=32)
    ap.add_argument("--server-arg", action="append", default=[],
                    help="extra `vgiga serve` flag (repeat), e.g. --server-arg=--max-batch=4")
    ap.add_argument("--out", type=Path, default=None, help="also write the figures as JSON")
    a = ap.parse_args()

    from vgiga.checkpoint import load_model_version, save_random_checkpoint
    from vgiga.grasps import DetectParams, TsdfVolume
    from vgiga.synthetic import demo_tsdf

    tmp = tempfile.TemporaryDirectory()
    models = a.models
    if models is None:
        models = Path(tmp.name) / "models"
        save_random_checkpoint(models / a.model / "1", a.model, seed=0)
    version_dir = max((p for p in (models / a.model).iterdir() if p.name.isdigit()),
                      key=lambda p: int(p.name))
    model = load_model_version(version_dir)
    grid = demo_tsdf().astype(np.float32)
    vol = TsdfVolume(grid)
    fields = {"num_samples": a.num_samples, "max_grasps": a.max_grasps, "min_quality": 0.5}

    def params(seed: int) -> DetectParams:
        return DetectParams(seed=seed, **fields)

    for s in range(3):
        model.detect(vol, params(s))  # warm-up (allocator, thread pools)

    proc, ports = start_server(models, a.server_arg)
    try:
        results: dict = {"machine": {"cpus": os.cpu_count(), "load_avg": os.getloadavg(),
                                     "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
                                     "gomp_spincount": os.environ.get("GOMP_SPINCOUNT")},
                         "request": fields, "server_args": a.server_arg}
        clients = {k: make_client(k, ports) for k in TRANSPORTS}
        for c in clients.values():
            c.wait_ready(120)
            for s in range(3):
                c.detect(grid, seed=s, **fields)

        # --- one client, interleaved -------------------------------------------------
        lat: dict[str, list[float]] = {k: [] for k in ("in-process", *TRANSPORTS)}
        # Client-seen latency minus the server's own inference time: what the service adds,
        # much less sensitive to background load than a ratio of two p50s.
        overhead: dict[str, list[float]] = {k: [] for k in TRANSPORTS}
        fails = {k: 0 for k in lat}
        for i in range(a.requests):
            t = time.perf_counter()
            model.detect(vol, params(i))
            lat["in-process"].append(time.perf_counter() - t)
            for k in TRANSPORTS:
                t = time.perf_counter()
                try:
                    resp = clients[k].detect(grid, seed=i, **fields)
                except Exception:  # counted, the run goes on
                    fails[k] += 1
                    continue
                lat[k].append(time.perf_counter() - t)
                overhead[k].append(lat[k][-1] - resp.timing_ms["inference"] / 1e3)
        one = {k: {"p50_ms": pct(v, 50) * 1e3, "p99_ms": pct(v, 99) * 1e3,
                   "throughput": len(v) / sum(v) if v else 0.0, "failed": fails[k]}
               for k, v in lat.items()}
        for k in TRANSPORTS:
            one[k]["overhead_p50_ms"] = pct(overhead[k], 50) * 1e3
        results["one_client"] = one

        # --- throughput ------------------------------------------------------------------
        def inproc_batched(b: int):
            def factory(_: int):
                if b == 1:
                    return lambda seed: model.detect(vol, params(seed))
                return lambda seed: model.detect_batch([(vol, params(seed + j))
                                                        for j in range(b)])
            return factory

        def service_factory(kind: str):
            def factory(_: int):
                c = make_client(kind, ports)
                return lambda seed: c.detect(grid, seed=seed, **fields)
            return factory

        configs = {f"batch {b}": (inproc_batched(b), 1, b) for b in (1, 2, 4, 8)}
        configs.update({f"{n} threads": (inproc_batched(1), n, 1) for n in (2, 8)})

        def inproc_rate(key: str, seconds: float) -> float:
            factory, threads, per_call = configs[key]
            return run_clients(factory, threads, seconds)["throughput"] * per_call

        # Find the best in-process configuration, then alternate it with the service:
        # every service round sits between two in-process rounds and is compared with
        # their mean, so that a drift of the machine's speed (this VM's phases differ by up
        # to 1.6x within a minute) does not read as a loss or a gain of the service.
        scan = {k: inproc_rate(k, a.seconds / 3) for k in configs}
        best_key = max(scan, key=scan.get)
        bases: list[float] = [inproc_rate(best_key, a.seconds)]
        many: dict[str, list[dict]] = {k: [] for k in TRANSPORTS}
        for _ in range(a.rounds):
            done = {k: run_clients(service_factory(k), 8, a.seconds) for k in TRANSPORTS}
            bases.append(inproc_rate(best_key, a.seconds))
            for k, r in done.items():
                r["ratio"] = r["throughput"] / statistics.mean(bases[-2:])
                many[k].append(r)
        best = {"scan": scan, "best_config": best_key, "rounds": bases,
                "median": statistics.median(bases)}
        results["in_process_throughput"] = best
        eight = {}
        for k, rounds in many.items():
            eight[k] = {"throughput": statistics.median(r["throughput"] for r in rounds),
                        "ratio": statistics.median(r["ratio"] for r in rounds),
                        "p50_ms": statistics.median(r["p50_ms"] for r in rounds),
                        "p99_ms": max(r["p99_ms"] for r in rounds),
                        "failed": sum(r["failed"] for r in rounds),
                        "first_failure": next((r["first_failure"] for r in rounds
                                               if r["first_failure"]), None)}
        results["eight_clients"] = eight
        metrics = clients["rest-binary"]._t.http.request("GET", "/metrics").text  # type: ignore[union-attr]
        results["server_batches"] = [ln for ln in metrics.splitlines()
                                     if ln.startswith(("vgiga_batch_size_sum",
                                                       "vgiga_batch_size_count"))]
    finally:
        proc.terminate()
        proc.wait(60)
        tmp.cleanup()

    print(f"\nvgiga service benchmark: {os.cpu_count()} CPUs, load average at start "
          f"{results['machine']['load_avg'][0]:.1f}, OMP_WAIT_POLICY="
          f"{os.environ.get('OMP_WAIT_POLICY', 'unset')}, GOMP_SPINCOUNT="
          f"{os.environ.get('GOMP_SPINCOUNT')}; request num_samples={a.num_samples}, "
          f"max_grasps={a.max_grasps}")
    print(f"\none client ({a.requests} interleaved requests each)")
    print(f"{'path':<12} {'p50 ms':>9} {'p99 ms':>9} {'req/s':>8} {'failed':>7} "
          f"{'p50 / in-process':>17} {'added p50 ms':>13}")
    base = one["in-process"]["p50_ms"]
    for k, v in one.items():
        added = f"{v['overhead_p50_ms']:13.2f}" if "overhead_p50_ms" in v else f"{'-':>13}"
        print(f"{k:<12} {v['p50_ms']:9.1f} {v['p99_ms']:9.1f} {v['throughput']:8.2f} "
              f"{v['failed']:7d} {v['p50_ms'] / base:17.3f} {added}")
    print("\nin-process throughput scan (req/s): "
          + ", ".join(f"{k} {v:.2f}" for k, v in best["scan"].items())
          + f"; best: {best_key}, per round: "
          + ", ".join(f"{v:.2f}" for v in best["rounds"]))
    print(f"\neight clients ({a.rounds} rounds of {a.seconds:g} s, each between two in-process "
          f"rounds of {best_key}; medians)")
    print(f"{'path':<12} {'req/s':>8} {'p50 ms':>9} {'p99 ms':>9} {'failed':>7} "
          f"{'/ in-process':>13}")
    for k, v in eight.items():
        print(f"{k:<12} {v['throughput']:8.2f} {v['p50_ms']:9.1f} {v['p99_ms']:9.1f} "
              f"{v['failed']:7d} {v['ratio']:13.3f}")
    print("server batches: " + "; ".join(results["server_batches"]))
    checks = {
        "REST binary p50 <= 1.10 x in-process": one["rest-binary"]["p50_ms"] <= 1.10 * base,
        "gRPC p50 <= 1.10 x in-process": one["grpc"]["p50_ms"] <= 1.10 * base,
        "8-client throughput >= 0.9 x best in-process (REST binary)":
            eight["rest-binary"]["ratio"] >= 0.9,
        "8-client throughput >= 0.9 x best in-process (gRPC)": eight["grpc"]["ratio"] >= 0.9,
        "no failed request": all(v["failed"] == 0 for v in (*one.values(), *eight.values())),
    }
    print()
    for name, ok in checks.items():
        print(f"[{'PASS' if ok else 'FAIL'}] {name}")
    results["checks"] = checks
    if a.out:
        tmp_out = a.out.with_name(a.out.name + ".tmp")
        tmp_out.write_text(json.dumps(results, indent=2))
        os.replace(tmp_out, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
