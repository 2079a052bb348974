"""`vgiga calibrate`: Platt scaling of a model's grasp quality on its validation split.

Detect drops centres whose score (the best sample quality at the centre, docs/model_core.md with
n samples) is below `min_quality`, so `min_quality` only means the same thing for every
model if each model's score is a calibrated success probability. `giga` and `vgiga` learn
the centre's label directly; `vgiga-cvae`'s quality is the outcome of one sampled yaw, so
its centre score is conservative by construction (most successful centres succeed at only
some yaws). Calibration fits two numbers, score' = sigmoid(a * logit(score) + b), a > 0,
by maximum likelihood on the centre scores detect would compute at the labelled grasp
points of the *validation* scenes of the model's own training run (the same seeded split
as `vgiga train`, read from the model card), and writes a new model version: the same
weights (same digest), the calibration in `config.json`'s inference section, and the fit
and its before/after figures in the model card. The ranking of grasps is unchanged; what
moves is which centres pass `min_quality`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vgiga.config import ConfigError, InferenceConfig
from vgiga.grasps import DetectParams

DEFAULT_SAMPLES = DetectParams().num_samples
DEFAULT_TEMPERATURE = DetectParams().temperature


def centre_scores(model, arrays, rows: np.ndarray, num_samples: int, temperature: float,
                  seed: int, cfg: InferenceConfig | None = None,
                  chunk: int = 4096) -> np.ndarray:
    """The detect centre score (best of `num_samples` sample qualities, uncalibrated,
    after detect's step 1 width filter of `cfg`) at each grasp point `rows` of
    `arrays`, one encoder pass per scene. The
    labelled points are not voxel centres, so detect's smoothing over neighbouring
    centres is not applied: the fit calibrates the score it smooths."""
    from vgiga.inference import parallel_normal, width_masked
    from vgiga.networks import sample_planes
    from vgiga_proto import grid

    cfg = cfg or InferenceConfig()
    scores = np.zeros(rows.size, np.float64)
    scenes = arrays.grasp_scene[rows]
    n = num_samples if model.stochastic else 1
    with torch.inference_mode():
        for s in np.unique(scenes):
            sel = np.flatnonzero(scenes == s)
            tsdf = torch.from_numpy(arrays.tsdf[s].astype(np.float32))[None]
            planes = model.encode(tsdf)
            pos = grid.world_to_normalized(arrays.pos[rows[sel]].astype(np.float64))
            for lo in range(0, sel.size, chunk):
                part = sel[lo : lo + chunk]
                points = torch.from_numpy(pos[lo : lo + chunk].astype(np.float32))
                feats = sample_planes(planes, points[None])[0]
                eps = None
                if model.stochastic:
                    eps = parallel_normal((part.size, n, model.cfg.latent_dim),
                                          int(seed) + int(s))
                out = model.sample_grasps(points, feats, n, float(temperature), None,
                                          eps=eps)
                q = width_masked(out.quality.double().numpy(),
                                 None if out.width is None else out.width.double().numpy(),
                                 cfg)
                scores[part] = q.max(axis=1)
    return scores


def _logit(p: np.ndarray) -> np.ndarray:
    from vgiga.inference import QUALITY_EPS

    p = np.clip(p, QUALITY_EPS, 1 - QUALITY_EPS)
    return np.log(p / (1 - p))


def fit_platt(scores: np.ndarray, labels: np.ndarray, l2: float = 1e-4,
              iters: int = 100) -> tuple[float, float]:
    """Maximum-likelihood (a, b) of P(label) = sigmoid(a * logit(score) + b): Newton's
    method with a backtracking line search on the (tiny-ridge) log loss, from the
    identity (1, 0), so steps never increase the loss and separable data stays finite."""
    x = _logit(np.asarray(scores, np.float64))
    y = np.asarray(labels, np.float64)
    if x.size < 2 or y.min() == y.max():
        raise ConfigError("calibration needs validation grasp points of both labels "
                          f"(got {int(y.sum())} positive of {y.size})")
    design = np.stack([x, np.ones_like(x)], 1)

    def loss(w: np.ndarray) -> float:
        z = design @ w
        # log(1 + e^z) - y z, stably
        return float(np.mean(np.logaddexp(0.0, z) - y * z) + 0.5 * l2 * w[0] ** 2)

    w = np.array([1.0, 0.0])
    cur = loss(w)
    for _ in range(iters):
        p = 0.5 * (1.0 + np.tanh(0.5 * (design @ w)))
        grad = design.T @ (p - y) / y.size + np.array([l2 * w[0], 0.0])
        hess = (design.T * (p * (1 - p))) @ design / y.size + np.diag([l2, 1e-9])
        step = np.linalg.solve(hess, grad)
        t = 1.0
        while t > 1e-8:
            cand = w - t * step
            new = loss(cand)
            if new <= cur:
                break
            t *= 0.5
        else:
            break
        converged = abs(cur - new) < 1e-12
        w, cur = cand, new
        if converged:
            break
    if not (np.all(np.isfinite(w)) and w[0] > 0):
        raise ConfigError(f"calibration fit gave scale {w[0]:.4g} (needs > 0: the model's "
                          "quality does not rank the validation points)")
    return float(w[0]), float(w[1])


def apply_platt(scores: np.ndarray, a: float, b: float) -> np.ndarray:
    """The mapping detect applies (`vgiga.inference.calibrate_quality`), on numpy."""
    from vgiga.inference import calibrate_quality

    return calibrate_quality(torch.from_numpy(np.asarray(scores, np.float64)), a, b).numpy()


def calibration_figures(scores: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Accuracy / precision / recall at 0.5, Brier score, mean log loss."""
    y = np.asarray(labels) >= 0.5
    p = np.clip(np.asarray(scores, np.float64), 1e-6, 1 - 1e-6)
    pred = p >= 0.5
    tp = int((pred & y).sum())
    return {
        "acc": float((pred == y).mean()),
        "precision": tp / int(pred.sum()) if pred.any() else 0.0,
        "recall": tp / int(y.sum()) if y.any() else 0.0,
        "brier": float(np.mean((p - y) ** 2)),
        "log_loss": float(-np.mean(np.where(y, np.log(p), np.log(1 - p)))),
    }


def _check_training_data(src: Path, card: dict, dataset: Path) -> None:
    """`dataset` holds the scenes the model was trained on (its validation split is only
    defined there), by the manifest its card recorded: wherever the folder lies now and
    whatever it is called, before any of it is read."""
    from vgiga.dataset import DatasetError, read_json, same_data

    record = card.get("training_data") or {}
    name = record.get("dataset")
    mpath = dataset / "manifest.json"
    if not mpath.is_file():
        raise DatasetError(f"{dataset}: no manifest.json (is this a vgiga dataset directory?)")
    if "manifest" in record:
        if not same_data(record["manifest"], read_json(mpath)):
            raise ConfigError(f"{src} was trained on dataset {name!r}, and {dataset} holds "
                              "other scenes (its manifest.json differs from the one in the "
                              "model card): the validation split is only defined on the "
                              "model's own training data")
    elif name and name != dataset.resolve().name:  # a card from before the manifest record
        raise ConfigError(f"{src} was trained on dataset {name!r}, not "
                          f"{dataset.resolve().name!r}: its validation split is only defined "
                          "on its own training data")


def calibrate(src: Path, dataset: Path, out: Path, selection: str | None = None,
              val_fraction: float | None = None, seed: int | None = None,
              num_samples: int = DEFAULT_SAMPLES, temperature: float = DEFAULT_TEMPERATURE,
              progress: bool = True, occupancy_datasets: list[Path] | None = None
              ) -> dict[str, Any]:
    """Fit the calibration of model version `src` on `dataset` (its training data: the
    split is the run's, from the model card) and write the calibrated version to `out`.
    With `occupancy_datasets` (fresh scenes: validation objects and seeds), also the mesh
    level of the best occupancy IoU on their samples (`vgiga.occupancy.fit_mesh_level`),
    in the card as `mesh_level`. Returns the card's `quality_calibration` entry."""
    from vgiga.checkpoint import (
        CheckpointConfig,
        CheckpointError,
        export_model,
        load_model_version,
        version_target,
    )
    from vgiga.dataset import read_dataset, split_rows

    src, out = Path(src), Path(out)
    try:  # the new version's place is checked before the fit, not after
        version_target(out.parent.parent, out.parent.name, out.name)
    except CheckpointError as exc:
        raise CheckpointError(f"--out {out}: must be a model version directory "
                              f"REPO/NAME/VERSION: {exc.reason}") from None
    if out.exists():
        raise FileExistsError(f"{out} exists; a model version is written once")
    loaded = load_model_version(src)
    tcfg = loaded.card.get("train_config") or {}
    selection = selection if selection is not None else tcfg.get("selection")
    val_fraction = val_fraction if val_fraction is not None else tcfg.get("val_fraction")
    seed = seed if seed is not None else tcfg.get("seed")
    if val_fraction is None or seed is None:
        raise ConfigError(f"{src}: the model card has no train_config (val_fraction, seed);"
                          " pass --val-fraction and --seed of the run's split")
    _check_training_data(src, loaded.card, Path(dataset))
    arrays = read_dataset(Path(dataset), selection)
    _, val_rows = split_rows(arrays, float(val_fraction), int(seed))
    if val_rows.size == 0:
        raise ConfigError("the validation split is empty (val_fraction 0?)")
    if progress:
        print(f"calibrate: {val_rows.size} validation grasp points in "
              f"{np.unique(arrays.grasp_scene[val_rows]).size} scenes", flush=True)
    scores = centre_scores(loaded.model, arrays, val_rows, num_samples, temperature,
                           int(seed), loaded.checkpoint_config.inference)
    labels = arrays.label[val_rows].astype(np.float64)
    a, b = fit_platt(scores, labels)
    after = apply_platt(scores, a, b)
    entry = {
        "method": "Platt scaling of the detect centre score: sigmoid(a * logit(q) + b)",
        "scale": a, "bias": b,
        "raw_quality_at_0.5": float(1 / (1 + math.exp(b / a))),
        "fit_on": {"dataset": Path(dataset).resolve().name, "selection": selection,
                   "split": f"validation (val_fraction {val_fraction}, seed {seed})",
                   "grasp_points": int(val_rows.size), "positives": int(labels.sum()),
                   "num_samples": num_samples, "temperature": temperature},
        "before": calibration_figures(scores, labels),
        "after": calibration_figures(after, labels),
        "calibrated_from": f"{loaded.name}/{loaded.version}",
    }
    inference = dataclasses.replace(loaded.checkpoint_config.inference,
                                    quality_logit_scale=a, quality_logit_bias=b)
    card = {k: v for k, v in loaded.card.items() if k not in ("name", "version", "sha256")}
    card["quality_calibration"] = entry
    if occupancy_datasets:
        from vgiga.occupancy import fit_mesh_level

        level = fit_mesh_level(loaded.model, [Path(d) for d in occupancy_datasets])
        inference = dataclasses.replace(inference, mesh_logit_level=level["logit"])
        card["mesh_level"] = {"method": "occupancy logit of the best IoU on the samples of "
                                        "fresh validation scenes", **level}
        if progress:
            print(f"calibrate: mesh level logit {level['logit']:.3f} (probability "
                  f"{level['probability']:.3f}), occupancy IoU {level['before']['iou']:.3f}"
                  f" -> {level['after']['iou']:.3f}", flush=True)
    inference.validate()
    written = export_model(loaded.model, CheckpointConfig(loaded.checkpoint_config.model,
                                                          inference), out, card)
    load_model_version(written).verify()
    return entry


def calibrate_command(args: Any) -> int:
    import sys

    from vgiga.checkpoint import CheckpointError
    from vgiga.dataset import DatasetError

    try:
        entry = calibrate(Path(args.model_dir), Path(args.dataset), Path(args.out),
                          args.selection, args.val_fraction, args.seed, args.num_samples,
                          args.temperature,
                          occupancy_datasets=getattr(args, "occupancy_dataset", None))
    except (ConfigError, CheckpointError, DatasetError, FileExistsError,
            FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: entry[k] for k in ("scale", "bias", "raw_quality_at_0.5",
                                            "before", "after")}, indent=1))
    print(f"wrote {args.out}")
    return 0
