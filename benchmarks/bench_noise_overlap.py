"""Interleaved A/B of the detector's noise schedule, in one process.

    python benchmarks/bench_noise_overlap.py [--model models/vgiga-cvae/4] [--samples 1 10 32]
        [--repeats 30] [--threads 2]

For each n: the same `detect` alternately with the latent noise drawn on the noise lane
while the encoder runs on one torch thread fewer ("overlap", `vgiga.inference.
overlap_noise` forced on) and drawn on the noise pool after the encoder ("after", forced
off), on the built-in demo scene; prints the p50 of each, their ratio, the encode and
decode stage medians, and whether both schedules gave the same grasps. The detector's
own choice (`overlap_noise`) is printed beside them. Interleaving puts both schedules
in the same phase of a machine whose speed drifts.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from vgiga import inference
from vgiga.checkpoint import load_model_version
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.synthetic import demo_tsdf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=Path("models/vgiga-cvae/4"))
    ap.add_argument("--samples", type=int, nargs="+", default=[1, 10, 32])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    m = load_model_version(args.model)
    vol = TsdfVolume(demo_tsdf())
    auto = inference.overlap_noise
    print(f"model {m.name}/{m.version}, {args.threads} torch threads, demo scene")
    print(f"{'n':>3} {'normals':>8} {'auto':>7} {'overlap p50':>12} {'after p50':>10} "
          f"{'ratio':>6}  encode / decode ms (overlap | after)  same grasps")
    try:
        for n in args.samples:
            params = DetectParams(num_samples=n, seed=0, min_quality=0.5)
            times: dict[bool, list[float]] = {True: [], False: []}
            stages: dict[bool, dict[str, list[float]]] = {True: {}, False: {}}
            keys: dict[bool, list] = {}
            for _ in range(args.repeats + 2):
                for on in (True, False):
                    inference.overlap_noise = (lambda normals, on=on: on)
                    t = time.perf_counter()
                    res = m.detect(vol, params)
                    times[on].append((time.perf_counter() - t) * 1e3)
                    for s, v in res.timing_ms.items():
                        stages[on].setdefault(s, []).append(v)
                    keys[on] = [(g.center, g.sample, round(g.quality, 5)) for g in res.grasps]
            latent = m.model.cfg.latent_dim if m.stochastic else 0
            normals = int(inference.centre_mask(np.asarray(vol.values),
                                                m.detector.cfg).sum()) * n * latent
            inference.overlap_noise = auto
            med = {on: float(np.median(times[on][2:])) for on in (True, False)}
            st = {on: f"{np.median(stages[on]['encode_ms'][2:]):.1f} / "
                      f"{np.median(stages[on]['decode_ms'][2:]):.1f}" for on in (True, False)}
            choice = "overlap" if m.stochastic and auto(normals) else "after"
            print(f"{n:>3} {normals / 1e6:7.1f}M {choice:>7} "
                  f"{med[True]:12.1f} {med[False]:10.1f} {med[True] / med[False]:6.2f}  "
                  f"{st[True]} | {st[False]:<22} {keys[True] == keys[False]}")
    finally:
        inference.overlap_noise = auto
    return 0


if __name__ == "__main__":
    sys.exit(main())
