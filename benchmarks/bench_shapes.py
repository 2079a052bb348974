"""Detect latency of candidate network shapes beside a reference model, interleaved.

    python benchmarks/bench_shapes.py [--reference models/vgiga-cvae/4] [--repeats 12]
        [--threads 2] [--samples 10] [--model NAME] [--shape LABEL=KEY=VALUE,KEY=VALUE ...]

Each `--shape` is a label and `ModelConfig` overrides of `--model`'s defaults (the keys
`vgiga train --set` takes), e.g. `l16=latent_dim=16` or
`b4=latent_dim=16,n_blocks=4,latent_block=1`; without any, a built-in list of the
decoder candidates of experiments/README.md is timed. Every shape is a seeded, randomly
initialised version directory (the cost of a network does not depend on its weights;
how many grasps survive NMS does, so post-processing of an untrained shape is not the
trained model's). Round-robin over the reference and the shapes for `--repeats` rounds
on the built-in two-box scene, so that every model sees the same phases of this shared
VM; prints each one's p50 of the whole detect, its ratio to the reference's p50 and its
per-stage medians. The ratio is the figure to compare across runs; the milliseconds
are this minute's.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from vgiga.checkpoint import load_model_version, save_random_checkpoint
from vgiga.config import ConfigError, ModelConfig, from_dict, to_dict
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.models import default_config
from vgiga.synthetic import demo_tsdf
from vgiga.train_cli import parse_overrides

DEFAULT_SHAPES = [
    "version4-shape=",
    "l16=latent_dim=16",
    "l16-z2=latent_dim=16,latent_block=1",
    "b4=latent_dim=16,n_blocks=4,latent_block=1",
    "mid=latent_dim=16,n_blocks=3,latent_block=2",
]


def parse_shape(model: str, text: str) -> tuple[str, ModelConfig]:
    """`LABEL=KEY=VALUE[,KEY=VALUE...]` as a label and `model`'s default config with those
    overrides, parsed and checked the way `vgiga train --set` does."""
    label, sep, rest = text.partition("=")
    if not sep or not label:
        raise ConfigError(f"--shape {text!r}: expected LABEL=KEY=VALUE[,KEY=VALUE...] "
                          "(or LABEL= for the defaults)")
    try:
        overrides = parse_overrides([item for item in rest.split(",") if item])
        cfg = from_dict(ModelConfig, {**to_dict(default_config(model)), **overrides})
    except ConfigError as e:
        raise ConfigError(f"--shape {label}: {e}") from e
    if cfg.name != model:
        raise ConfigError(f"--shape {label}: name={cfg.name!r}: the model is --model "
                          f"({model!r})")
    return label, cfg


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", type=Path, default=Path("models/vgiga-cvae/4"))
    ap.add_argument("--model", default="vgiga-cvae", help="registry name of the shapes")
    ap.add_argument("--shape", action="append", default=None)
    ap.add_argument("--repeats", type=int, default=12)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--samples", type=int, default=10)
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error(f"--repeats must be at least 1, got {args.repeats}")
    torch.set_num_threads(args.threads)
    try:
        shapes = [parse_shape(args.model, s) for s in (args.shape or DEFAULT_SHAPES)]
    except ConfigError as e:
        ap.error(str(e))
    models = {"reference": load_model_version(args.reference)}
    with tempfile.TemporaryDirectory() as tmp:
        for label, cfg in shapes:
            try:
                path = save_random_checkpoint(Path(tmp) / label / "1", args.model, seed=0,
                                              **{k: v for k, v in to_dict(cfg).items()
                                                 if k != "name"})
            except ValueError as e:  # a combination the networks refuse (ConfigError too)
                ap.error(f"--shape {label}: {e}")
            models[label] = load_model_version(path)
        vol = TsdfVolume(demo_tsdf())
        params = DetectParams(num_samples=args.samples, seed=0, min_quality=0.5)
        for m in models.values():
            m.detector.detect(vol, params)  # warm-up
        total: dict[str, list[float]] = {k: [] for k in models}
        stages: dict[str, dict[str, list[float]]] = {k: {} for k in models}
        for _ in range(args.repeats):
            for label, m in models.items():
                t = time.perf_counter()
                res = m.detector.detect(vol, params)
                total[label].append((time.perf_counter() - t) * 1e3)
                for s, v in res.timing_ms.items():
                    if s != "total_ms":
                        stages[label].setdefault(s.removesuffix("_ms"), []).append(v)
    ref = float(np.median(total["reference"]))
    print(f"reference {args.reference}, {args.threads} threads, n = {args.samples}, "
          f"{args.repeats} interleaved rounds; median ms")
    for label, m in models.items():
        p50 = float(np.median(total[label]))
        st = " ".join(f"{s}={np.median(v):5.1f}" for s, v in stages[label].items())
        n_par = sum(p.numel() for p in m.model.parameters())
        print(f"  {label:<16} p50 {p50:6.1f}  x{p50 / ref:4.2f}  {st}  {n_par} parameters")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
