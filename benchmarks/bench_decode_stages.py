"""Where the time of one factored detect goes, stage by stage (a diagnostic, not a test).

    python benchmarks/bench_decode_stages.py [--model models/vgiga-cvae/4] [--samples 10]
        [--repeats 15] [--threads 2] [--chunk-rows 4096 8192]

`bench_detect.py` prints four stages (encode, mask, decode, post-processing). This splits
the decode of a latent model the way `_LatentGrasp.sample_grasps` runs it, on the built-in
two-box scene: band mask, encoder, plane-feature gather, latent noise (the detector's
noise pool, into a kept buffer), latent statistics (the prior), the per-centre
projections, and the per-sample blocks, the last once per `--chunk-rows` value
(samples per block of the per-sample loop, `vgiga.models.CHUNK_ROWS`), interleaved so
that every value sees the same phases of the machine. Prints the median of each stage
(the first three repeats are warm-up) and checks that the stages give the samples
`sample_grasps` gives.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

import numpy as np
import torch

from vgiga import inference, models
from vgiga.checkpoint import load_model_version
from vgiga.synthetic import demo_tsdf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=Path("models/vgiga-cvae/4"))
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--chunk-rows", type=int, nargs="+", default=[models.CHUNK_ROWS])
    args = ap.parse_args()
    if args.repeats < 4:
        ap.error(f"--repeats must be at least 4 (the first 3 are warm-up), got {args.repeats}")
    torch.set_num_threads(args.threads)
    m = load_model_version(args.model)
    model, cfg = m.model, m.detector.cfg
    if not model.stochastic:
        print(f"{m.name}/{m.version} has no latent samples: use bench_detect.py")
        return 2
    values = np.asarray(demo_tsdf(), np.float32)
    n, latent = args.samples, model.cfg.latent_dim
    times: dict[str, list[float]] = {}

    @contextlib.contextmanager
    def clock(key: str):
        t = time.perf_counter()
        yield
        times.setdefault(key, []).append((time.perf_counter() - t) * 1e3)

    with torch.inference_mode():
        index = np.argwhere(inference.centre_mask(values, cfg))
        buf = torch.empty(len(index), n, latent)
        out = torch.empty(len(index), n, model.out_dim)
        for _ in range(args.repeats):
            with clock("band mask"):
                index = np.argwhere(inference.centre_mask(values, cfg))
            with clock("encode"):
                planes = model.encode(torch.from_numpy(values[None]))
            with clock("gather"):
                feats = inference.gather_features(planes, 0,
                                                  torch.from_numpy(index.astype(np.int64)))
            points = torch.from_numpy(inference.centre_points(index))
            with clock("noise"):
                eps = inference.parallel_normal(tuple(buf.shape), 0, out=buf)
            with clock("latent stats"):
                mu, logvar = model._sampling_stats(points, feats)
            with clock("scale"):
                scale = torch.exp(0.5 * logvar)
            with clock("project"):
                proj = model.grasp_decoder.project(points, feats, z_mean=mu)
            for rows in args.chunk_rows:
                chunk = max(64, rows // n)
                with clock(f"per-sample ({rows} rows)"):
                    for a in range(0, len(index), chunk):
                        b = min(len(index), a + chunk)
                        model.grasp_decoder.run_projected(proj[:, a:b], eps[a:b],
                                                          scale[a:b], out=out[a:b])
        ref = model.sample_grasps(points, feats, n, 1.0, None, eps=eps)
        q = torch.sigmoid(model._split_out(out)[0])
        same = torch.allclose(q, ref.quality, atol=1e-5)
    med = {k: float(np.median(v[3:])) for k, v in times.items()}
    print(f"{m.name}/{m.version}, {args.threads} threads, {len(index)} centres x {n} samples, "
          f"latent {latent}; median ms over {args.repeats - 3} repeats:")
    for k, v in med.items():
        print(f"  {k:24s} {v:7.2f}")
    first = f"per-sample ({args.chunk_rows[0]} rows)"
    total = sum(v for k, v in med.items() if not k.startswith("per-sample")) + med[first]
    print(f"  {'sum (first chunk size)':24s} {total:7.2f}   (post-processing not included)")
    print(f"stages give sample_grasps' samples: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
