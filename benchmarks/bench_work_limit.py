"""What one detect costs as its grasp-sample count grows: the figures behind the server's
`VGIGA_MAX_SAMPLES` default (docs/api.md, "One request's work is bounded").

    python benchmarks/bench_work_limit.py [--model models/vgiga-cvae/4] [--samples 10 24 64]
        [--repeats 2] [--threads 2] [--scenes 'DIR/*/tsdf.npy'] [--batch 3]

For each n, in ascending order: detect on a grid whose far free space is sent as 0.9
(every voxel inside the border is a band centre, the worst case), printing the centres,
the samples (centres x n), the best wall time of `--repeats`, the rise of the process's
peak resident memory over its level after a warm-up at n = 1 on the same grid (peak
RSS only grows, so each row's rise includes the rows before it: read the last row, or
compare rows), and both per 10^6 samples. With `--scenes`, also the band-centre counts
of those grids (e.g. the `tsdf.npy` files that `vgiga scene --out DIR` writes). With
`--batch B`, last, one `detect_batch` of B worst-case requests at the largest n whose
samples fit 2^20 (the server's default `VGIGA_MAX_SAMPLES`; B = its `VGIGA_MAX_BATCH`):
the most one worker computes at once under the defaults.
"""

from __future__ import annotations

import argparse
import glob
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

from vgiga.checkpoint import load_model_version
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.inference import centre_mask, samples_needed


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=Path("models/vgiga-cvae/4"))
    ap.add_argument("--samples", type=int, nargs="+", default=[10, 24, 64])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--scenes", default=None, help="glob of (40, 40, 40) .npy grids")
    ap.add_argument("--batch", type=int, default=0, help="also one batch of this many")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    m = load_model_version(args.model)
    cfg = m.detector.cfg
    if args.scenes:
        files = sorted(glob.glob(args.scenes))
        if not files:
            print(f"error: no file matches {args.scenes!r}", file=sys.stderr)
            return 2
        counts = [int(centre_mask(np.load(f).astype(np.float32), cfg).sum()) for f in files]
        print(f"{len(files)} scene grids: band centres min {min(counts)}, median "
              f"{int(np.median(counts))}, max {max(counts)}")
    grid = np.full((40, 40, 40), 0.9, np.float32)
    vol = TsdfVolume(grid)
    centres = int(centre_mask(grid, cfg).sum())
    m.detect(vol, DetectParams(num_samples=1))
    base = _peak_mib()
    print(f"model {args.model}, {torch.get_num_threads()} threads; far field sent as 0.9: "
          f"{centres} band centres; peak RSS after a warm-up detect {base:.0f} MiB")
    print(f"{'n':>3} {'samples':>9} {'best ms':>8} {'RSS rise MiB':>12} {'s / 1e6':>8} "
          f"{'MiB / 1e6':>9}")
    for n in sorted(args.samples):
        params = DetectParams(num_samples=n)
        samples = samples_needed(m.model, centres, params)
        best = float("inf")
        for _ in range(args.repeats):
            t = time.perf_counter()
            m.detect(vol, params)
            best = min(best, time.perf_counter() - t)
        rise = _peak_mib() - base
        print(f"{n:>3} {samples:>9} {best * 1e3:>8.0f} {rise:>12.0f} "
              f"{best / samples * 1e6:>8.2f} {rise / samples * 1e6:>9.0f}")
    if args.batch > 0:
        limit = 2**20
        n = max(k for k in range(1, 65)
                if samples_needed(m.model, centres, DetectParams(num_samples=k)) <= limit)
        items = [(vol, DetectParams(num_samples=n, seed=s)) for s in range(args.batch)]
        before = _peak_mib()
        t = time.perf_counter()
        m.detect_batch(items, max_samples=limit)
        print(f"one batch of {args.batch} at n = {n} "
              f"({samples_needed(m.model, centres, items[0][1])} samples each): "
              f"{time.perf_counter() - t:.1f} s; peak RSS {_peak_mib():.0f} MiB (was "
              f"{before:.0f}, {base:.0f} after the warm-up)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
