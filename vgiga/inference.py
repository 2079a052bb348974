"""The detect pipeline the service calls: TSDF -> ranked grasps in the caller's frame.

Per request: the encoder runs once (on the stacked batch for `detect_batch`); grasp
centres are the voxel centres of the near-surface band (GIGA's detector: 'outside' voxels
dilated, never into 'inside', minus the border); every centre's features are read from
the planes once, its latent-independent decoder terms computed once, and its n latent
samples decoded as one batched matmul. Post-processing (numpy, GIGA's constants adapted to n
samples per centre):

1. a sample's quality is zeroed where its predicted width is out of range;
2. centre score S = best sample quality; smoothed with a Gaussian (sigma voxels)
   normalised over the band (a centre's smoothed score only averages band centres);
3. centres with smoothed score < min_quality are dropped; NMS keeps centres that are
   the maximum of their `nms_window`^3 neighbourhood;
4. each sample at a kept centre gets quality q_s * S_smoothed / S, so the best sample
   carries the centre's smoothed score (for n = 1 this is exactly GIGA's score);
   samples below min_quality are dropped, and a sample within `dedup_angle_deg` of a
   better one at the same centre (modulo the gripper flip) is a duplicate;
5. rank by quality (ties: centre index, then sample), keep `max_grasps`.

Before step 1, a calibrated model (`vgiga calibrate`) maps every sample's quality through
its config's Platt scaling, sigmoid(a * logit(q) + b), a > 0 (the order of the samples is
kept; min_quality then reads as a validated success probability).

Frames: the grid's axes are the caller's axes; position = origin + (i + 0.5) * voxel
size. The network sees normalised coordinates only, so a voxel size other than the
training one (0.0075 m) means the scene is read as a scaled copy of a training scene:
widths scale with it (width_m = width_grid_units * R * voxel_size), and the width filter
bounds of the config (metres at 0.0075 m) scale the same way.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import os
import platform
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import torch
from scipy import ndimage

from vgiga.config import InferenceConfig
from vgiga.grasps import DetectParams, DetectResult, Mesh, TsdfVolume
from vgiga.models import GraspModel
from vgiga.networks import PLANES, sample_planes
from vgiga.rotations import symmetric_angle_np
from vgiga_proto import grid

R = grid.RESOLUTION


# Latent noise is drawn in NOISE_STREAMS independent, seeded streams (one per block of
# centres): torch's normal generator is serial, and at n = 10 the 64-d noise of ~10^4
# centres costs as much as all the decoder's matmuls. The streams are fixed, so the noise
# depends on (seed, shape) only, not on threads or scheduling: any thread may draw any
# stream (`NoiseDraw`). `parallel_normal` draws them on a small pool; the detector starts
# them on one lane while the encoder runs (`overlap_noise`).
NOISE_STREAMS = 4
_NOISE_POOL = ThreadPoolExecutor(max_workers=2, thread_name_prefix="vgiga-noise")
_NOISE_LANE = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vgiga-noise-lane")


class NoiseDraw:
    """Standard normal noise of `shape` (N, S, L), a function of (seed, shape) only, drawn
    stream by stream by whichever threads call `draw_some` (each stream exactly once);
    `result` draws what is left in the calling thread, waits for the rest and returns it.
    Written into `out` (contiguous, of that shape) when given."""

    def __init__(self, shape: tuple[int, int, int], seed: int,
                 out: torch.Tensor | None = None) -> None:
        if out is None:
            out = torch.empty(shape)
        elif tuple(out.shape) != tuple(shape) or not out.is_contiguous():
            raise ValueError(f"noise buffer of shape {tuple(out.shape)}, expected {shape}")
        self.out = out
        self._bounds = np.linspace(0, shape[0], NOISE_STREAMS + 1).astype(int)
        self._seeds = np.random.SeedSequence(seed).generate_state(NOISE_STREAMS,
                                                                  dtype=np.uint64)
        self._next = 0
        self._lock = threading.Lock()
        self._done = [threading.Event() for _ in range(NOISE_STREAMS)]
        self._error: BaseException | None = None

    def draw_some(self) -> None:
        """Draw streams nobody has claimed yet, in this thread, until none is left."""
        while True:
            with self._lock:
                k = self._next
                self._next += 1
            if k >= NOISE_STREAMS:
                return
            try:
                a, b = self._bounds[k], self._bounds[k + 1]
                if b > a:
                    g = torch.Generator().manual_seed(int(self._seeds[k]) & 0x7FFF_FFFF_FFFF_FFFF)
                    # grad mode is per thread, and `out` may be an inference tensor
                    with torch.inference_mode():
                        self.out[a:b].normal_(generator=g)
            except BaseException as exc:  # handed to the thread that waits in `result`
                self._error = exc
            finally:
                self._done[k].set()

    def result(self) -> torch.Tensor:
        self.draw_some()
        for done in self._done:
            done.wait()
        if self._error is not None:
            raise self._error
        return self.out


def parallel_normal(shape: tuple[int, int, int], seed: int,
                    out: torch.Tensor | None = None) -> torch.Tensor:
    """`NoiseDraw(shape, seed, out)` drawn on the noise pool (two threads)."""
    draw = NoiseDraw(shape, seed, out)
    list(_NOISE_POOL.map(lambda _: draw.draw_some(), range(2)))
    return draw.result()


# A Detector keeps its latent-noise buffer between calls (one per calling thread) up to
# this size: a fresh tensor handed back to the kernel after each call costs a page fault
# per 4 KiB on the next (~3300 for the 13 MB of n = 10, 3-6 ms). `retain_freed_memory`
# already keeps blocks up to 32 MiB; the buffer also covers larger draws (n = 32: 43 MB)
# and processes that opt out of the allocator tuning.
NOISE_BUFFER_MAX_BYTES = 64 * 2**20


MALLOC_TUNING_ENV = "VGIGA_MALLOC_TUNING"  # "0": leave the C allocator's settings alone
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameters, <malloc.h>
_MALLOC_TUNED: bool | None = None


def retain_freed_memory() -> bool:
    """Make glibc's malloc keep freed memory in the process instead of handing it back
    to the kernel (process-wide; once; True when in effect).

    A detect allocates and frees ~10^2 tensors of 0.1-13 MB. With glibc's default
    thresholds, blocks of that size are mmap'ed or trimmed off the heap top when freed,
    so the next detect touches fresh pages: 2 000-24 000 minor page faults per n = 10
    detect at ~1.2 us each measured on the development machine (55-80 ms instead of
    50). With allocations up to 32 MiB served from the heap (M_MMAP_THRESHOLD, glibc's
    documented maximum) and no trimming below 1 GiB of free heap top (M_TRIM_THRESHOLD),
    a steady stream of detects reuses the same pages. The cost: the process keeps its
    high-water heap (a few hundred MiB for a server). Set VGIGA_MALLOC_TUNING=0 to opt
    out; a no-op where the C library is not glibc."""
    global _MALLOC_TUNED
    if _MALLOC_TUNED is None:
        _MALLOC_TUNED = False
        if os.environ.get(MALLOC_TUNING_ENV, "1") != "0" and platform.libc_ver()[0] == "glibc":
            try:
                libc = ctypes.CDLL(None)
                _MALLOC_TUNED = bool(libc.mallopt(_M_MMAP_THRESHOLD, 32 * 2**20)
                                     and libc.mallopt(_M_TRIM_THRESHOLD, 2**30))
            except (OSError, AttributeError):
                pass
    return _MALLOC_TUNED


def _dilate6(v: np.ndarray) -> np.ndarray:
    """One binary dilation of the 3D mask `v` by the 6-neighbour cross, zeros beyond the
    border: scipy.ndimage.binary_dilation's default structure and border, in 0.1 ms where
    scipy takes ~0.7 ms per iteration on a 40^3 grid."""
    out = v.copy()
    out[1:] |= v[:-1]
    out[:-1] |= v[1:]
    out[:, 1:] |= v[:, :-1]
    out[:, :-1] |= v[:, 1:]
    out[:, :, 1:] |= v[:, :, :-1]
    out[:, :, :-1] |= v[:, :, 1:]
    return out


OVERLAP_MIN_NORMALS = 2_000_000  # latent normals per scene worth overlapping


def overlap_noise(normals_per_scene: float) -> bool:
    """Whether the detector starts drawing the latent noise on its lane while the encoder
    runs on one torch thread fewer: on one or two torch threads with a second CPU, when
    a scene needs at least OVERLAP_MIN_NORMALS normals. There the encoder's parallel
    speed-up (1.5-1.7x on two threads) is worth less than a core drawing the serial
    noise meanwhile: at n = 10 (3.4 M normals) 65.2 -> 57.7 ms on the development
    machine (`benchmarks/bench_noise_overlap.py`); the encoder loses ~9 ms on one thread, in
    which the pool draws ~2.4 M normals, so smaller draws (n = 1: 0.3 M) lose. With more
    threads the encoder and the noise pool each gain more from running alone."""
    return (normals_per_scene >= OVERLAP_MIN_NORMALS and torch.get_num_threads() <= 2
            and (os.cpu_count() or 1) >= 2)


def centre_mask(values: np.ndarray, cfg: InferenceConfig) -> np.ndarray:
    """Boolean (R, R, R) mask of the grasp centres considered (docs/model_core.md)."""
    th = cfg.tsdf_mask_threshold
    outside = values > th
    inside = (values > 1e-3) & (values < th)
    valid = outside.copy()
    free = ~inside
    for _ in range(cfg.mask_dilation):
        valid |= _dilate6(valid) & free
    b = cfg.border_xy_voxels
    valid[:b] = False
    valid[R - b:] = False
    valid[:, :b] = False
    valid[:, R - b:] = False
    valid[:, :, : cfg.border_z_voxels] = False
    return valid


def centre_points(index: np.ndarray) -> np.ndarray:
    """Normalised coordinates (N, 3) of voxel centres `index` (N, 3)."""
    return (index.astype(np.float32) + 0.5) / R - 0.5


def gather_features(planes: torch.Tensor, b: int, index: torch.Tensor) -> torch.Tensor:
    """Plane features (N, 3C) at voxel centres `index` (N, 3) of batch item b.

    A voxel-centre query lands exactly on a feature-cell centre, where bilinear sampling
    returns that cell's value, so this equals `networks.sample_planes` there. One row
    gather from a (3 R^2, C) table of the three planes' cells: row p R^2 + i_a R + i_c is
    cell (i_a, i_c) of plane p, and the (N, 3) rows of a centre, read in the planes'
    order, are its (3C) feature vector."""
    n_planes, _, c, h, w = planes.shape
    table = planes[:, b].permute(0, 2, 3, 1).reshape(n_planes * h * w, c)
    rows = torch.stack([p * h * w + index[:, a] * w + index[:, k]
                        for p, (_, (a, k)) in enumerate(PLANES)], dim=1)
    return table.index_select(0, rows.reshape(-1)).view(index.shape[0], n_planes * c)


# coarse-to-fine occupancy for the mesh: the first level's stride (voxels), and how far from
# the level (logit 0) a value must be, with every neighbour at its level on its side, to
# leave the voxels between it and them unevaluated
MESH_STRIDE = 4
MESH_MARGIN = 1.0


def occupancy_grid(model: GraspModel, planes: torch.Tensor, exact: bool = False,
                   level: float = 0.0) -> np.ndarray:
    """Occupancy logits minus `level` (R, R, R) at the voxel centres of one scene's planes
    (3, C, R, R), whose zero crossing is the mesh, computed coarse to fine: the centres
    of every MESH_STRIDE-th voxel first; at each finer level (half the stride), exactly,
    the centres near a value of the level above within MESH_MARGIN of zero or near a
    sign change (both within the 3^3 neighbourhood there); at the voxels, also every
    voxel next to an evaluated one of the other sign, until none
    is left. The others take the value above them, of the same sign as every value around
    it. Both ends of every edge of the grid that crosses the level are then exact, so
    marching cubes gives the mesh of the full evaluation, except where a structure too
    thin for the coarse levels falls between their centres with a field far from the
    level (`benchmarks/bench_mesh.py` counts such voxels). `exact` evaluates every voxel
    (the reference)."""
    dec = model.occ_decoder
    with torch.inference_mode():
        tables = dec.cell_tables(planes)

        def at(index: np.ndarray) -> np.ndarray:
            return dec.centre_logits(tables, torch.from_numpy(index), R)[:, 0].numpy() - level

        if exact:
            return at(_ALL_CENTRES).reshape(R, R, R)
        stride = MESH_STRIDE
        n = R // stride
        field = at(np.argwhere(np.ones((n, n, n), bool)) * stride).reshape(n, n, n)
        known = np.ones((n, n, n), bool)
        up = np.ones((2, 2, 2), np.float32)
        while stride > 1:
            unsure = (ndimage.binary_dilation(np.abs(field) < MESH_MARGIN, _CUBE)
                      | ((ndimage.maximum_filter(field, 3, mode="nearest") > 0)
                         & (ndimage.minimum_filter(field, 3, mode="nearest") < 0)))
            stride //= 2
            field = np.kron(field, up)
            was = known
            known = np.zeros(field.shape, bool)
            known[::2, ::2, ::2] = was
            todo = np.kron(unsure, up).astype(bool) & ~known
            field[todo] = at(np.argwhere(todo) * stride)
            known |= todo
        while True:  # the voxels: grow across sign changes at the edge of the evaluated
            pos = field > 0
            grow = np.zeros_like(known)
            for a, b in _EDGE_ENDS:
                cross = pos[a] != pos[b]
                grow[a] |= cross & known[b]
                grow[b] |= cross & known[a]
            todo = grow & ~known
            if not todo.any():
                return field
            field[todo] = at(np.argwhere(todo))
            known |= todo


def crossing_error(field: np.ndarray, exact: np.ndarray) -> float:
    """Largest |field - exact| at either end of a grid edge whose ends' signs differ in
    `exact` (0 when `occupancy_grid` is exact where marching cubes reads it)."""
    worst = 0.0
    pos = exact > 0
    for a, b in _EDGE_ENDS:
        cross = pos[a] != pos[b]
        for end in (a, b):
            d = np.abs(field[end] - exact[end])[cross]
            if d.size:
                worst = max(worst, float(d.max()))
    return worst


def _edge_ends(axis: int) -> tuple[tuple[slice, ...], tuple[slice, ...]]:
    lo = tuple(slice(0, -1) if i == axis else slice(None) for i in range(3))
    hi = tuple(slice(1, None) if i == axis else slice(None) for i in range(3))
    return lo, hi


# the grid's edges along each axis, as the index of their two ends
_EDGE_ENDS = tuple(_edge_ends(axis) for axis in range(3))
_CUBE = np.ones((3, 3, 3), bool)
_ALL_CENTRES = np.stack(np.meshgrid(*[np.arange(R)] * 3, indexing="ij"), -1).reshape(-1, 3)


def _smooth(score: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return score
    num = ndimage.gaussian_filter(score, sigma, mode="nearest")
    den = ndimage.gaussian_filter(mask.astype(np.float32), sigma, mode="nearest")
    return np.where(mask, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)


def _filter_box(mask: np.ndarray, index: np.ndarray, reach: int) -> tuple[slice, ...]:
    """Bounding box of the True voxels of `mask` and of the rows of `index`, grown by
    `reach` voxels on every side and clipped to the grid."""
    lo, hi = index.min(axis=0), index.max(axis=0)
    for axis in range(mask.ndim):
        hit = np.flatnonzero(mask.any(axis=tuple(a for a in range(mask.ndim) if a != axis)))
        if hit.size:
            lo[axis], hi[axis] = min(lo[axis], hit[0]), max(hi[axis], hit[-1])
    return tuple(slice(max(0, int(a) - reach), min(n, int(b) + 1 + reach))
                 for a, b, n in zip(lo, hi, mask.shape, strict=True))


def width_masked(q: np.ndarray, width: np.ndarray | None, cfg: InferenceConfig
                 ) -> np.ndarray:
    """Step 1, in place on `q` (N, S): a sample whose predicted width (grid-edge units)
    is out of the config's range scores 0."""
    if width is not None:
        w_m = width * grid.SIZE  # the bounds are metres at the training grid edge
        q[(w_m < cfg.width_min_m) | (w_m > cfg.width_max_m)] = 0.0
    return q


def postprocess(
    index: np.ndarray,
    quality: np.ndarray,
    rotation: np.ndarray,
    width: np.ndarray | None,
    mask: np.ndarray,
    params: DetectParams,
    cfg: InferenceConfig,
) -> list[tuple[float, int, int]]:
    """Steps 1-5 above on raw samples (N centres x S samples) -> [(quality, centre row,
    sample)] ranked. `width` in grid-edge units."""
    q = width_masked(quality.astype(np.float32, copy=True), width, cfg)
    if index.shape[0] == 0:
        return []
    best = q.max(axis=1)
    # The filters run on the bounding box of the band (and the centres) grown by their
    # reach: everything beyond it is zero in every input, so the box edges (mode
    # 'nearest' for the Gaussian, 'reflect' for the maximum) see the same zeros the full
    # grid has there, and the result is the full-grid result, bit for bit.
    reach = max(int(4.0 * cfg.smoothing_sigma + 0.5), cfg.nms_window) + 1
    box = _filter_box(mask, index, reach)
    local = index - np.array([b.start for b in box])
    at = (local[:, 0], local[:, 1], local[:, 2])
    vol = np.zeros(tuple(b.stop - b.start for b in box), np.float32)
    vol[at] = best
    smooth = _smooth(vol, mask[box], cfg.smoothing_sigma)
    smooth[smooth < params.min_quality] = 0.0
    # a centre whose own samples were all dropped is no peak, whatever its neighbours
    peaks = (ndimage.maximum_filter(smooth, size=cfg.nms_window) == smooth) & (smooth > 0)
    peaks &= vol > 0
    keep_rows = np.flatnonzero(peaks[at])
    centre_smooth = smooth[at]
    # (K, S, S): sample pairs of each kept centre within the de-duplication angle
    rk = rotation[keep_rows]
    close = symmetric_angle_np(rk[:, :, None], rk[:, None, :]) < np.deg2rad(cfg.dedup_angle_deg)
    out: list[tuple[float, int, int]] = []
    for k, row in enumerate(keep_rows):
        factor = centre_smooth[row] / best[row]
        qs = q[row] * factor
        order = np.lexsort((np.arange(qs.shape[0]), -qs))
        kept: list[int] = []
        for s in order:
            if qs[s] < params.min_quality:
                break
            if kept and close[k, kept, s].any():
                continue
            kept.append(int(s))
            out.append((float(qs[s]), int(row), int(s)))
    out.sort(key=lambda t: (-t[0], t[1], t[2]))
    return out[: params.max_grasps]


QUALITY_EPS = 1e-6  # qualities are clipped to [eps, 1 - eps] before a logit


def calibrate_quality(q: torch.Tensor, scale: float, bias: float) -> torch.Tensor:
    """sigmoid(scale * logit(q) + bias), with q clipped away from 0 and 1 first."""
    q = q.clamp(QUALITY_EPS, 1.0 - QUALITY_EPS)
    return torch.sigmoid(scale * torch.log(q / (1.0 - q)) + bias)


def calibrated(samples, cfg: InferenceConfig):
    """`samples` with the config's quality calibration applied (identity: unchanged)."""
    if cfg.quality_logit_scale == 1.0 and cfg.quality_logit_bias == 0.0:
        return samples
    return dataclasses.replace(samples, quality=calibrate_quality(
        samples.quality, cfg.quality_logit_scale, cfg.quality_logit_bias))


class CancelledError(RuntimeError):
    """A detect stopped part-way because its caller said so (`cancelled`): the service's
    client deadline passed, and nobody waits for the answer any more."""


class WorkLimitError(ValueError):
    """`detect_batch` refused items that would decode more grasp samples than its
    `max_samples` allows (band centres x samples per centre). Raised after the band masks
    and before any network runs; `over` maps each refused item's index in the batch to
    its (centres, samples), and every other item is within the limit."""

    def __init__(self, over: dict[int, tuple[int, int]], limit: int) -> None:
        self.over = over
        self.limit = limit
        i, (centres, samples) = next(iter(over.items()))
        super().__init__(f"item {i}: {centres} grasp centres x {samples // max(centres, 1)} "
                         f"samples = {samples} samples, over the limit of {limit}")


def _checker(cancelled: Callable[[], bool] | None) -> Callable[[], None] | None:
    if cancelled is None:
        return None

    def check() -> None:
        if cancelled():
            raise CancelledError("the detect was cancelled by its caller")

    return check


def samples_needed(model: GraspModel, centres: int, params: DetectParams) -> int:
    """Grasp samples one detect decodes: every band centre, n samples each (1 for a
    deterministic model)."""
    return centres * (params.num_samples if model.stochastic else 1)


class Detector:
    """Inference for one loaded model. Thread-safe: local generators, and the only state
    kept between calls is a per-thread scratch buffer for the latent noise. Creating one
    tunes the process's C allocator once (`retain_freed_memory`).

    `factored=False` is the straightforward computation (bilinear feature sampling at
    every centre, the full decoder for every sample), kept as the reference that tests
    and `benchmarks/bench_detect.py` compare the fast path against."""

    def __init__(self, model: GraspModel, cfg: InferenceConfig, factored: bool = True) -> None:
        self.model = model.eval()
        self.cfg = cfg
        self.factored = factored
        self._scratch = threading.local()
        retain_freed_memory()
        if factored:
            model.encoder.use_inference_kernels()

    def detect(self, vol: TsdfVolume, params: DetectParams, max_samples: int | None = None,
               cancelled: Callable[[], bool] | None = None) -> DetectResult:
        return self.detect_batch([(vol, params)], max_samples, cancelled)[0]

    def detect_batch(self, items: Sequence[tuple[TsdfVolume, DetectParams]],
                     max_samples: int | None = None,
                     cancelled: Callable[[], bool] | None = None) -> list[DetectResult]:
        """Each item's result equals its `detect`. With `max_samples`, raises
        `WorkLimitError` before any network runs when an item would decode more grasp
        samples than that (its band centres x num_samples): time and memory grow with
        that count (~2 s and ~300 MiB per 10^6 samples on the 2-core development
        machine: `benchmarks/bench_work_limit.py`), and a grid that sends its far field
        as ~1 has up to ~43 000 centres where a camera's view of a table has ~5 000-8 000.

        `cancelled` is asked after the encoder and between blocks of samples (a few
        milliseconds apart); when it says true the detect stops with `CancelledError`, so
        that a request nobody waits for does not hold the caller's thread to its end."""
        if not items:
            return []
        check = _checker(cancelled)
        with torch.inference_mode():
            t0 = time.perf_counter()
            values = [np.asarray(v.values, np.float32) for v, _ in items]
            masks = [centre_mask(v, self.cfg) for v in values]
            indexes = [np.argwhere(m) for m in masks]
            params = [p for _, p in items]
            if max_samples is not None:
                need = [samples_needed(self.model, len(ix), p)
                        for ix, p in zip(indexes, params, strict=True)]
                over = {i: (len(indexes[i]), k) for i, k in enumerate(need) if k > max_samples}
                if over:
                    raise WorkLimitError(over, max_samples)
            t_mask = (time.perf_counter() - t0) * 1e3 / len(items)
            t0 = time.perf_counter()
            normals = sum(len(ix) * p.num_samples for ix, p in zip(indexes, params, strict=True))
            overlap = (self.factored and self.model.stochastic and overlap_noise(
                normals * self.model.cfg.latent_dim / len(items)))
            noise, lane = self._noise_plan(indexes, params, overlap)
            try:
                planes = self._encode(torch.from_numpy(np.stack(values)), overlap)
                t_enc = (time.perf_counter() - t0) * 1e3 / len(items)
                return [self._one(planes, b, vol, p, {"encode_ms": t_enc, "mask_ms": t_mask},
                                  masks[b], indexes[b], noise[b], check)
                        for b, (vol, p) in enumerate(items)]
            except BaseException:
                if lane is not None:
                    lane.result()  # it writes into this thread's kept buffer: let it end
                raise

    def _encode(self, x: torch.Tensor, overlap: bool) -> torch.Tensor:
        """The encoder, on one torch thread fewer while the noise lane draws (`overlap`).

        torch's intra-op thread count is per thread once a thread has made its first torch
        call; set_num_threads changes the calling thread's count and the process default
        that new threads take. So this window lowers that default for a moment too: a
        thread that makes its first torch call in it keeps one thread fewer (the service's
        workers take their count at start for this reason)."""
        threads = torch.get_num_threads()
        if not overlap or threads < 2:
            return self.model.encode(x)
        torch.set_num_threads(threads - 1)
        try:
            return self.model.encode(x)
        finally:
            torch.set_num_threads(threads)

    def _noise_plan(self, indexes: Sequence[np.ndarray], params: Sequence[DetectParams],
                    overlap: bool
                    ) -> tuple[list[Callable[[], torch.Tensor] | None], Future | None]:
        """Per item, a function that returns its latent noise (None for a deterministic
        model): with `overlap` the noise lane starts drawing it here (so that it runs
        while the encoder does) and the function draws what is left in the calling
        thread; else the function draws it on the noise pool. Written into this thread's
        kept buffer when all of it fits. Also returns the lane's job (None without
        `overlap`)."""
        if not self.model.stochastic:
            return [None] * len(indexes), None
        latent = self.model.cfg.latent_dim
        shapes = [(len(ix), p.num_samples, latent) for ix, p in zip(indexes, params,
                                                                    strict=True)]
        sizes = [a * b * c for a, b, c in shapes]
        bufs: list[torch.Tensor | None] = [None] * len(shapes)
        if sum(sizes) * 4 <= NOISE_BUFFER_MAX_BYTES:
            buf = getattr(self._scratch, "noise", None)
            if buf is None or buf.numel() < sum(sizes):
                buf = torch.empty(sum(sizes))
                self._scratch.noise = buf
            starts = np.cumsum([0, *sizes])
            bufs = [buf[a : a + n].view(shape)
                    for a, n, shape in zip(starts, sizes, shapes, strict=False)]
        if not overlap:
            return [functools.partial(parallel_normal, shape, int(p.seed), out)
                    for shape, p, out in zip(shapes, params, bufs, strict=True)], None
        draws = [NoiseDraw(shape, int(p.seed), out)
                 for shape, p, out in zip(shapes, params, bufs, strict=True)]
        lane = _NOISE_LANE.submit(lambda: [d.draw_some() for d in draws])
        return [d.result for d in draws], lane

    def _one(self, planes, b, vol: TsdfVolume, params: DetectParams,
             timing: dict[str, float], mask: np.ndarray, index: np.ndarray,
             noise: Callable[[], torch.Tensor] | None, check: Callable[[], None] | None = None):
        t = time.perf_counter()
        if check is not None:
            check()
        samples = self.sample(planes, b, index, params, noise, check)
        timing["decode_ms"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        quality = samples.quality.numpy()
        rotation = samples.rotation.numpy()
        width = None if samples.width is None else samples.width.numpy()
        ranked = postprocess(index, quality, rotation, width, mask, params, self.cfg)
        rows = np.array([r for _, r, _ in ranked], dtype=np.int64)
        picks = np.array([s for _, _, s in ranked], dtype=np.int64)
        rot = rotation[rows, picks].astype(np.float64).reshape(-1, 4)
        rot /= np.linalg.norm(rot, axis=1)[:, None]
        result = DetectResult(
            positions=grid.voxel_centers(index[rows], np.asarray(vol.origin, np.float64),
                                         vol.voxel_size).reshape(-1, 3),
            orientations=rot,
            widths=None if width is None else (width[rows, picks] * (R * vol.voxel_size)
                                               ).astype(np.float64),
            qualities=np.clip(np.array([q for q, _, _ in ranked], dtype=np.float64), 0.0, 1.0),
            centers=index[rows].astype(np.int64).reshape(-1, 3), samples=picks,
            timing_ms=timing)
        timing["postprocess_ms"] = (time.perf_counter() - t) * 1e3
        if params.include_mesh:
            t = time.perf_counter()
            result.mesh = self.mesh(planes[:, b : b + 1], vol)
            timing["mesh_ms"] = (time.perf_counter() - t) * 1e3
        timing["total_ms"] = sum(timing.values())
        return result

    def raw_samples(self, vol: TsdfVolume, params: DetectParams):
        """Every sample at every band centre before post-processing, with the centres'
        voxel index: (GraspSamples, index (N, 3))."""
        with torch.inference_mode():
            planes = self.model.encode(torch.from_numpy(np.asarray(vol.values, np.float32))[None])
            index = np.argwhere(centre_mask(np.asarray(vol.values, np.float32), self.cfg))
            return self.sample(planes, 0, index, params), index

    def sample(self, planes: torch.Tensor, b: int, index: np.ndarray, params: DetectParams,
               noise: Callable[[], torch.Tensor] | None = None,
               check: Callable[[], None] | None = None):
        """Raw grasp samples (N centres x S) at voxel `index` (N, 3) of batch item b; the
        latent noise from `noise()` (`_noise_plan`), drawn here when not given; `check()`
        between blocks of samples (it raises to stop)."""
        points = torch.from_numpy(centre_points(index))
        if self.factored:
            feats = gather_features(planes, b, torch.from_numpy(index.astype(np.int64)))
        else:
            feats = sample_planes(planes[:, b : b + 1], points[None])[0]
        n = params.num_samples if self.model.stochastic else 1
        eps = None
        if self.model.stochastic:
            if noise is None:
                noise = self._noise_plan([index], [params], overlap=False)[0][0]
            eps = noise()
        out = self.model.sample_grasps(points, feats, n, float(params.temperature), None,
                                       factored=self.factored, eps=eps, between_blocks=check)
        return calibrated(out, self.cfg)

    def mesh(self, planes: torch.Tensor, vol: TsdfVolume) -> Mesh | None:
        """Marching cubes of the occupancy head at the voxel centres (level: the config's
        `mesh_logit_level`, 0 = probability 0.5), in the caller's frame. None when the
        field has no surface."""
        from skimage import measure

        logits = occupancy_grid(self.model, planes[:, 0], level=self.cfg.mesh_logit_level)
        if not (logits.min() < 0.0 < logits.max()):
            return None
        verts, faces, _, _ = measure.marching_cubes(logits, level=0.0)
        verts = grid.voxel_centers(verts, np.asarray(vol.origin), vol.voxel_size)
        return Mesh(vertices=verts.astype(np.float32), faces=faces.astype(np.int32))
