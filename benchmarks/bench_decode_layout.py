"""Per-sample stage of the factored decode, point-major rows (the layout up to 9b02df9)
against the sample-major rows `LocalDecoder.run_projected` uses (a diagnostic, not a test).

    python benchmarks/bench_decode_layout.py [--model models/vgiga-cvae/4] [--samples 10]
        [--repeats 60] [--threads 2] [--chunk-rows 8192 16384]

On the built-in two-box scene, in one process, interleaved repeat by repeat: the point-
major loop ((centres, n, hidden) rows, a centre's term added as a broadcast over the
middle dimension) at 8192 rows per block, and the sample-major one at every
`--chunk-rows` value. Prints each variant's median / p10 / p90 (the first 5 repeats are
warm-up), the paired ratio against point-major at the first chunk size, and whether the
outputs are identical bit for bit (they must be: the row order changes no row's
arithmetic).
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
from vgiga.networks import LocalDecoder
from vgiga.synthetic import demo_tsdf

WARM_UP = 5


def point_major(dec: LocalDecoder, proj: torch.Tensor, z: torch.Tensor, out: torch.Tensor):
    """The per-sample blocks with point-major rows: proj (N, K + 1, H), z (N, S, latent)
    already scaled, out (N, S, out_dim)."""
    n, s, latent = z.shape
    hidden = proj.shape[-1]
    assert dec.fc_z is not None
    flat = torch.mm(z.reshape(n * s, latent), dec.fc_z.weight.t())
    h = flat.view(n, s, hidden)
    relu_buf = torch.empty_like(flat)
    mid = torch.empty_like(flat)
    for j, block in enumerate(dec.blocks[dec.z_block:]):
        h += proj[:, j : j + 1]
        torch.clamp_min(flat, 0.0, out=relu_buf)
        torch.addmm(block.fc0.bias, relu_buf, block.fc0.weight.t(), out=mid)
        mid.relu_()
        flat.addmm_(mid, block.fc1.weight.t())
    h += proj[:, -1:]
    flat.relu_()
    torch.addmm(dec.fc_out.bias, flat, dec.fc_out.weight.t(),
                out=out.view(n * s, dec.fc_out.out_features))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", type=Path, default=Path("models/vgiga-cvae/4"))
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--chunk-rows", type=int, nargs="+", default=[8192, 16384])
    args = ap.parse_args()
    if args.repeats <= WARM_UP:
        ap.error(f"--repeats must be above {WARM_UP} (the first {WARM_UP} are warm-up)")
    torch.set_num_threads(args.threads)
    m = load_model_version(args.model)
    model, cfg = m.model, m.detector.cfg
    if not model.stochastic:
        print(f"{m.name}/{m.version} has no latent samples")
        return 2
    dec = model.grasp_decoder
    values = np.asarray(demo_tsdf(), np.float32)
    s = args.samples
    with torch.inference_mode():
        index = np.argwhere(inference.centre_mask(values, cfg))
        planes = model.encode(torch.from_numpy(values[None]))
        feats = inference.gather_features(planes, 0, torch.from_numpy(index.astype(np.int64)))
        points = torch.from_numpy(inference.centre_points(index))
        eps = inference.parallel_normal((len(index), s, model.cfg.latent_dim), 0)
        mu, logvar = model._sampling_stats(points, feats)
        scale = torch.exp(0.5 * logvar)
        terms = dec.project(points, feats, z_mean=mu)  # (K + 1, N, H)
        rows_pm = terms.transpose(0, 1).contiguous()  # (N, K + 1, H)
        n = len(index)
        ref = torch.empty(n, s, model.out_dim)
        outs = {rows: torch.empty_like(ref) for rows in args.chunk_rows}

        def run_pm(rows: int = args.chunk_rows[0]) -> None:
            c = max(64, rows // s)
            for a in range(0, n, c):
                b = min(n, a + c)
                point_major(dec, rows_pm[a:b], scale[a:b].unsqueeze(1) * eps[a:b], ref[a:b])

        def run_sm(rows: int) -> None:
            c = max(64, rows // s)
            for a in range(0, n, c):
                b = min(n, a + c)
                dec.run_projected(terms[:, a:b], eps[a:b], scale[a:b], out=outs[rows][a:b])

        variants = {f"point-major {args.chunk_rows[0]}": run_pm}
        for rows in args.chunk_rows:
            variants[f"sample-major {rows}"] = lambda rows=rows: run_sm(rows)
        times: dict[str, list[float]] = {k: [] for k in variants}
        for _ in range(args.repeats):
            for name, fn in variants.items():
                t = time.perf_counter()
                fn()
                times[name].append((time.perf_counter() - t) * 1e3)
    print(f"{m.name}/{m.version}, {args.threads} threads, {n} centres x {s} samples; "
          f"ms over {args.repeats - WARM_UP} repeats:")
    for name, v in times.items():
        w = np.asarray(v[WARM_UP:])
        print(f"  {name:22s} median {np.median(w):7.2f}  p10 {np.percentile(w, 10):7.2f}  "
              f"p90 {np.percentile(w, 90):7.2f}")
    base = np.asarray(times[f"point-major {args.chunk_rows[0]}"][WARM_UP:])
    same = True
    for rows in args.chunk_rows:
        ratio = np.asarray(times[f"sample-major {rows}"][WARM_UP:]) / base
        ident = torch.equal(outs[rows], ref)
        same &= ident
        print(f"  sample-major {rows} / point-major {args.chunk_rows[0]}: paired median "
              f"{np.median(ratio):.3f}, faster in {int((ratio < 1).sum())} of {len(ratio)}; "
              f"identical outputs: {ident}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
