"""Depth-image noise models of GIGA (docs/simulation.md): `dex`, `trans`, `norm`, or `none`.

All act on metric depth images (H, W) float32 in metres and draw from the numpy
Generator they are given (not the global RNG), so a seed reproduces the noise.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import ndimage

DEX_GAMMA_SHAPE = 1000.0
DEX_GAMMA_SCALE = 0.001
DEX_FIELD_PROBABILITY = 0.5
DEX_FIELD_DOWNSAMPLE = 4
SIGMA = 0.005  # m, Gaussian noise of `norm`, `trans` and the dex field
TRANS_PIXEL_SIGMA = 1.0  # px


def _resize_bilinear(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear resize mapping pixel centres onto pixel centres, zero outside (like
    scikit-image's resize with order 1, mode "constant", no anti-aliasing)."""
    rows = (np.arange(shape[0]) + 0.5) * image.shape[0] / shape[0] - 0.5
    cols = (np.arange(shape[1]) + 0.5) * image.shape[1] / shape[1] - 0.5
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    return ndimage.map_coordinates(image, [rr, cc], order=1, mode="constant", cval=0.0)


def dex_noise(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """DexNet-style: scale by one Gamma(1000, 0.001) factor, then with probability 0.5
    add a Gaussian field (sigma 5 mm) drawn at 1/4 resolution and upsampled."""
    out = depth * rng.gamma(DEX_GAMMA_SHAPE, DEX_GAMMA_SCALE)
    if rng.random() < DEX_FIELD_PROBABILITY:
        h, w = depth.shape
        field = rng.normal(0.0, SIGMA, size=(h // DEX_FIELD_DOWNSAMPLE, w // DEX_FIELD_DOWNSAMPLE))
        out = out + _resize_bilinear(field, (h, w))
    return out.astype(np.float32)


def trans_noise(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Resample every pixel from a neighbour jittered by N(0, 1 px) per axis (rounded,
    clipped to the image), then add N(0, 5 mm^2) per pixel."""
    h, w = depth.shape
    rr, cc = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    rr = np.clip(np.round(rr + rng.normal(0.0, TRANS_PIXEL_SIGMA, size=(h, w))), 0, h - 1)
    cc = np.clip(np.round(cc + rng.normal(0.0, TRANS_PIXEL_SIGMA, size=(h, w))), 0, w - 1)
    out = depth[rr.astype(np.intp), cc.astype(np.intp)]
    return (out + rng.normal(0.0, SIGMA, size=(h, w))).astype(np.float32)


def norm_noise(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Add N(0, 5 mm^2) per pixel."""
    return (depth + rng.normal(0.0, SIGMA, size=depth.shape)).astype(np.float32)


NOISE_MODELS: dict[str, Callable[[np.ndarray, np.random.Generator], np.ndarray]] = {
    "dex": dex_noise,
    "trans": trans_noise,
    "norm": norm_noise,
}


def apply_noise(depth: np.ndarray, kind: str | None, rng: np.random.Generator) -> np.ndarray:
    """Apply noise model `kind` ("dex", "trans", "norm"; None, "" or "none" = no noise)."""
    if kind in (None, "", "none"):
        return depth
    if kind not in NOISE_MODELS:
        raise ValueError(f"unknown depth noise {kind!r}; choose one of "
                         f"{', '.join(['none', *NOISE_MODELS])}")
    return NOISE_MODELS[kind](np.asarray(depth, dtype=np.float32), rng)
