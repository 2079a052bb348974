"""The n = 10 detect benchmark repeated over time, for a machine whose speed drifts.

    python benchmarks/bench_detect_phases.py [--model models/vgiga-cvae/4 [--model ...]]
        [--minutes 60] [--every 120] [--log runs/bench_phases.jsonl] [--target-ms 60]

The development machine is a shared VM whose speed moves by up to 2x within minutes (the
single-threaded numpy post-processing alone takes 3.5 ms in one minute and 7 ms in the
next), so one `bench_detect.py` run measures one phase. This runs `bench_detect.py
--samples 10` in a fresh process every `--every` seconds for `--minutes`, appends each
run's figures to the JSON-lines `--log` (an interrupted run loses nothing: rerun with the
same log and it carries on counting), and prints one line per run and a summary over the
runs in the log of the same model version, thread count and CPU (other runs in a shared
log are left out of it, and the summary says how many): the median and range of the
factored path's p50, how many runs meet `--target-ms` (the target: n = 10 p50 <= 60 ms),
and the factored / straightforward ratio (both measured interleaved in each run, so the
ratio is the phase-independent figure). Given several `--model`s, each cycle runs each of
them, one after the other, and the end adds every model's p50 over the first model's in
the same cycle (the machine's phase mostly cancels in that ratio too).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def one_run(model: Path, repeats: int, threads: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.json"
        subprocess.run([sys.executable, str(HERE / "bench_detect.py"), "--model", str(model),
                        "--samples", "10", "--repeats", str(repeats), "--threads",
                        str(threads), "--json", str(out)], check=True,
                       stdout=subprocess.DEVNULL)
        return json.loads(out.read_text())


def row(run: dict, path: str) -> dict:
    return next(r for r in run["rows"] if r["path"] == path and r["n"] == 10)


def summary(runs: list[dict], target: float) -> str:
    fast = np.array([row(r, "factored")["p50_ms"] for r in runs])
    slow = np.array([row(r, "straightforward")["p50_ms"] for r in runs])
    same = all(row(r, "factored")["same_grasps"] for r in runs)
    return (f"{len(runs)} runs: factored n = 10 p50 median {np.median(fast):.1f} ms "
            f"(range {fast.min():.1f}-{fast.max():.1f}); {int((fast <= target).sum())} of "
            f"{len(runs)} runs <= {target:g} ms; straightforward median {np.median(slow):.1f} "
            f"ms; ratio median {np.median(fast / slow):.2f} (range "
            f"{(fast / slow).min():.2f}-{(fast / slow).max():.2f}); same grasps in every "
            f"run: {same}")


def same_setup(run: dict, like: dict) -> bool:
    """Whether a logged run measured the model version of `like` with its thread count on
    its CPU (`bench_detect.py`'s "cpu": vendor, family, model and name, not the clock;
    runs logged before that field are not counted)."""
    return all(run.get(k) == like[k] for k in ("model", "threads", "cpu"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, action="append", default=None,
                    help="model version directory (repeatable; default models/vgiga-cvae/4)")
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--every", type=float, default=120.0, help="seconds between run starts")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--log", type=Path, default=Path("runs/bench_phases.jsonl"))
    ap.add_argument("--target-ms", type=float, default=60.0)
    args = ap.parse_args()
    models = args.model or [Path("models/vgiga-cvae/4")]
    if len({m.resolve() for m in models}) < len(models):
        ap.error("--model: each model version once")
    args.log.parent.mkdir(parents=True, exist_ok=True)
    end = time.time() + args.minutes * 60
    cycles: list[list[dict]] = []
    while True:
        start = time.time()
        cycle = []
        for model in models:
            run = one_run(model, args.repeats, args.threads)
            with args.log.open("a") as f:
                f.write(json.dumps(run) + "\n")
            cycle.append(run)
            fast, slow = row(run, "factored"), row(run, "straightforward")
            print(f"{time.strftime('%H:%M:%S', time.localtime(run['time']))} {run['model']} "
                  f"sgemm {run['sgemm_gflops']:4.0f} GFLOP/s  factored p50 "
                  f"{fast['p50_ms']:6.1f} ms  straightforward {slow['p50_ms']:6.1f} ms  "
                  f"ratio {fast['p50_ms'] / slow['p50_ms']:.2f}  same grasps "
                  f"{fast['same_grasps']}", flush=True)
        cycles.append(cycle)
        if time.time() + args.every > end:
            break
        time.sleep(max(0.0, start + args.every - time.time()))
    logged = [json.loads(line) for line in args.log.read_text().splitlines() if line.strip()]
    for like in cycles[-1]:
        runs = [r for r in logged if same_setup(r, like)]
        if len(runs) < len(logged):
            print(f"({len(logged) - len(runs)} runs in {args.log} of another model, thread "
                  "count or CPU are left out)")
        print(f"{like['model']}, {like['threads']} threads: " + summary(runs, args.target_ms))
    for i in range(1, len(models)):
        rel = np.array([row(c[i], "factored")["p50_ms"] / row(c[0], "factored")["p50_ms"]
                        for c in cycles])
        print(f"{cycles[0][i]['model']} / {cycles[0][0]['model']}, factored p50 in the same "
              f"cycle, {len(rel)} cycles of this run: median {np.median(rel):.2f} (range "
              f"{rel.min():.2f}-{rel.max():.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
