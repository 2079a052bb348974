"""Detect latency of the model core on this machine's CPU.

    python benchmarks/bench_detect.py [--model models/vgiga/4] [--tsdf scene.npz]
                                      [--repeats 30] [--threads N] [--samples 1 10 32]

Prints, for one TSDF and n = 1, 10, 32 (--samples) latent samples per centre: p50 / p90 of the
whole `detect` (encoder, band mask, sampling, post-processing), the per-stage medians,
the median process CPU time (all threads; with --threads 1 a load-independent measure of
the work) and minor page faults per detect, the same for the straightforward computation
(bilinear sampling at every centre and the full decoder for every sample) with a check
that both give the same grasps, peak RSS, the FLOPs of one detect (torch's FLOP counter:
convolutions and matmuls) and the fraction of the CPU's peak they reach (peak = cores x
the nominal clock of /proc/cpuinfo x 64 fp32 FLOPs per cycle for AVX-512 with two FMA
units, 32 with AVX2, 16 on AMD Zen 1 / Zen+, whose AVX2 units are 128 bits wide; a boost
clock can exceed it) and of the large-sgemm rate measured at start (%sgemm: the machine's
practical peak in that minute), and the sgemm floor: the time those FLOPs would take at
that sgemm rate (a lower bound for any schedule of this network on this machine, before
the latent noise and the post-processing).

Without --model a seeded, randomly initialised vgiga checkpoint is used (the cost of a
network does not depend on its weights; the number of grasps that survive NMS does, so
pass a trained model for the post-processing figure). Without --tsdf the built-in
two-box scene (`vgiga.synthetic.demo_tsdf`) is used. The target: n = 10 p50
<= 60 ms on the 2-core development machine. Timings on a shared machine are noisy: the
run interleaves the fast and the straightforward path so background load hits both.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from vgiga.checkpoint import load_model_version, save_random_checkpoint
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.inference import Detector, retain_freed_memory
from vgiga.synthetic import demo_tsdf


def _addmm_inplace_flops(self_shape, a_shape, b_shape, *args, **kwargs) -> int:
    return 2 * a_shape[0] * a_shape[1] * b_shape[1]


# torch's FLOP counter knows addmm but not its in-place form, which the factored
# decoder uses for the residual update
INPLACE_MM = {torch.ops.aten.addmm_: _addmm_inplace_flops}


def _cpuinfo() -> tuple[str, float, str, int, int, str]:
    """flags, clock (MHz), vendor, family, model and model name of the first CPU."""
    flags, mhz, vendor, family, model, name = "", 0.0, "", -1, -1, ""
    with open("/proc/cpuinfo") as f:
        for line in f:
            key, _, value = (part.strip() for part in line.partition(":"))
            if key == "flags" and not flags:
                flags = value
            elif key == "cpu MHz" and not mhz:
                mhz = float(value)
            elif key == "vendor_id" and not vendor:
                vendor = value
            elif key == "cpu family" and family < 0:
                family = int(value)
            elif key == "model" and model < 0:
                model = int(value)
            elif key == "model name" and not name:
                name = value
    return flags, mhz, vendor, family, model, name


def cpu_identity() -> str:
    """The CPU as a stable string (not the clock, which can move): vendor, family, model,
    model name, and whether it has AVX-512."""
    flags, _, vendor, family, model, name = _cpuinfo()
    avx512 = " avx512f" if "avx512f" in flags.split() else ""
    return f"{vendor} family {family} model {model} ({name}){avx512}"


def cpu_peak_gflops(threads: int) -> tuple[float, str]:
    flags, mhz, vendor, family, model, _ = _cpuinfo()
    # FP32 FLOP per cycle and core: two FMA units of the widest vector length. AMD's Zen 1
    # and Zen+ (family 23, models below 0x30) run AVX2 on 128-bit units: half the rate.
    per_cycle = 64 if "avx512f" in flags else 32 if "avx2" in flags else 8
    if vendor == "AuthenticAMD" and family == 23 and model < 0x30:
        per_cycle = 16
    return threads * mhz / 1e3 * per_cycle, (
        f"{threads} cores x {mhz / 1e3:.2f} GHz x {per_cycle} FLOP/cycle")


def measured_sgemm_gflops() -> float:
    a = torch.randn(2048, 2048)
    a @ a
    best = min(_timed(lambda: a @ a) for _ in range(5))
    return 2 * 2048**3 / best / 1e9


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=None, help="model version directory")
    ap.add_argument("--tsdf", type=Path, default=None, help="npz with a (40,40,40) 'tsdf'")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--samples", type=int, nargs="+", default=[1, 10, 32],
                    help="latent samples per centre (n) to measure")
    ap.add_argument("--json", type=Path, default=None,
                    help="also write the figures to this JSON file")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.model is None:
        tmp = tempfile.mkdtemp()
        args.model = save_random_checkpoint(Path(tmp) / "vgiga" / "1", "vgiga", seed=0)
    m = load_model_version(args.model)
    if args.tsdf is None:
        values = demo_tsdf()
    else:
        with np.load(args.tsdf) as z:
            values = z["tsdf"].astype(np.float32)
    vol = TsdfVolume(values)
    fast = m.detector
    slow = Detector(m.model, m.detector.cfg, factored=False)
    _, index = fast.raw_samples(vol, DetectParams(num_samples=1))
    peak, peak_desc = cpu_peak_gflops(args.threads)
    print(f"model {m.name}/{m.version} ({m.card.get('model')}), torch {torch.__version__}, "
          f"{args.threads} threads, {len(index)} grasp centres in the band")
    sgemm = measured_sgemm_gflops()
    print(f"CPU {cpu_identity()}: peak {peak:.0f} GFLOP/s ({peak_desc}); measured sgemm "
          f"{sgemm:.0f} GFLOP/s")
    report: dict[str, object] = {
        "model": f"{m.name}/{m.version}", "threads": args.threads, "cpu": cpu_identity(),
        "centres": len(index),
        "sgemm_gflops": sgemm, "peak_gflops": peak, "time": time.time(), "rows": []}
    print("C allocator keeps freed memory (vgiga.inference.retain_freed_memory): "
          f"{'on' if retain_freed_memory() else 'off'}")
    print(f"{'n':>3} {'path':>16} {'p50 ms':>8} {'p90 ms':>8} {'cpu ms':>7} {'faults':>6}  "
          f"stages (median ms){'':>30} GFLOP  %peak %sgemm floor ms  grasps")
    for n in args.samples:
        params = DetectParams(num_samples=n, seed=0, min_quality=0.5)
        for det in (fast, slow):
            det.detect(vol, params)
        res_fast = fast.detect(vol, params)
        res_slow = slow.detect(vol, params)
        same = [(g.center, g.sample) for g in res_fast.grasps] == [
            (g.center, g.sample) for g in res_slow.grasps] and np.allclose(
            [g.quality for g in res_fast.grasps], [g.quality for g in res_slow.grasps],
            atol=1e-5)
        times: dict[str, list[float]] = {"fast": [], "slow": []}
        cpu: dict[str, list[float]] = {"fast": [], "slow": []}
        faults: dict[str, list[int]] = {"fast": [], "slow": []}
        stages: dict[str, dict[str, list[float]]] = {"fast": {}, "slow": {}}
        for _ in range(args.repeats):
            for key, det in (("fast", fast), ("slow", slow)):
                f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                t, c = time.perf_counter(), time.process_time()
                res = det.detect(vol, params)
                times[key].append((time.perf_counter() - t) * 1e3)
                cpu[key].append((time.process_time() - c) * 1e3)
                faults[key].append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
                for s, v in res.timing_ms.items():
                    stages[key].setdefault(s, []).append(v)
        for key, det in (("fast", fast), ("slow", slow)):
            with FlopCounterMode(display=False, custom_mapping=INPLACE_MM) as fc:
                det.detect(vol, params)
            gflop = fc.get_total_flops() / 1e9
            p50, p90 = np.percentile(times[key], [50, 90])
            st = " ".join(f"{s.removesuffix('_ms')}={np.median(v):.1f}"
                          for s, v in stages[key].items() if s != "total_ms")
            label = "factored" if key == "fast" else "straightforward"
            report["rows"].append({
                "n": n, "path": label, "p50_ms": p50, "p90_ms": p90,
                "cpu_ms": float(np.median(cpu[key])), "faults": float(np.median(faults[key])),
                "stages_ms": {s: float(np.median(v)) for s, v in stages[key].items()},
                "gflop": gflop, "sgemm_floor_ms": 1e3 * gflop / sgemm, "same_grasps": same})
            print(f"{n:>3} {label:>16} {p50:8.1f} {p90:8.1f} {np.median(cpu[key]):7.1f} "
                  f"{np.median(faults[key]):6.0f}  "
                  f"{st:<48} {gflop:5.2f} "
                  f"{100 * gflop / (p50 / 1e3) / peak:5.1f} "
                  f"{100 * gflop / (p50 / 1e3) / sgemm:6.1f} {1e3 * gflop / sgemm:8.1f}  "
                  f"{len(res_fast.grasps)}")
        print(f"{'':>3} {'same grasps':>16} {same}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {rss:.0f} MiB (whole process, both paths)")
    if args.json is not None:
        report["peak_rss_mib"] = rss
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(report, indent=1))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
