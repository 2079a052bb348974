"""The detect pipeline: determinism, temperature, frames, post-processing."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import platform
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import torch

from vgiga import inference
from vgiga.checkpoint import load_model_version, save_random_checkpoint
from vgiga.config import InferenceConfig
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.inference import (
    MALLOC_TUNING_ENV,
    NOISE_STREAMS,
    Detector,
    NoiseDraw,
    centre_mask,
    parallel_normal,
    postprocess,
)
from vgiga.rotations import symmetric_angle_np
from vgiga.synthetic import Box, analytic_tsdf, demo_tsdf


@pytest.fixture(scope="module")
def versions(tmp_path_factory):
    """Random checkpoints with decoders perturbed so that every layer (and z) matters."""
    root = tmp_path_factory.mktemp("models")
    out = {}
    # "vgiga-cvae-narrow": the shapes of experiments/fast-plain.toml (z enters the last block)
    fast = {"unet_start_filters": 16, "latent_dim": 16, "n_blocks": 3, "latent_block": 2}
    for key_name, name, shapes in (("giga", "giga", {}), ("vgiga", "vgiga", {}),
                                   ("vgiga-cvae", "vgiga-cvae", {}),
                                   ("vgiga-cvae-narrow", "vgiga-cvae", fast)):
        path = save_random_checkpoint(root / key_name / "1", name, seed=7, **shapes)
        m = load_model_version(path)
        g = torch.Generator().manual_seed(3)
        with torch.no_grad():
            for key, p in m.model.named_parameters():
                if not key.startswith("encoder."):
                    p.add_(torch.randn(p.shape, generator=g) * 0.15)
            # widths near 4 cm, so that the width filter keeps grasps
            head = (m.model.width_decoder.fc_out if name == "giga"
                    else m.model.grasp_decoder.fc_out)
            if m.predicts_width:
                head.weight[-1] *= 0.01
                head.bias[-1] = 0.04 / 0.3
        out[key_name] = m
    return out


def _key(res):
    return [(g.center, g.sample, round(g.quality, 6)) for g in res.grasps]


OTHER = analytic_tsdf([Box((0.15, 0.15, 0.075), (0.03, 0.02, 0.025), 0.7)])


@pytest.mark.parametrize("name", ["vgiga", "vgiga-cvae"])
def test_same_seed_same_grasps_other_seed_other_grasps(versions, name):
    m = versions[name]
    vol = TsdfVolume(demo_tsdf())
    p = DetectParams(num_samples=8, min_quality=0.0, max_grasps=50, seed=1)
    a, b = m.detect(vol, p), m.detect(vol, p)
    assert a.grasps == b.grasps and len(a.grasps) == 50
    c = m.detect(vol, dataclasses.replace(p, seed=2))
    assert [g.orientation for g in c.grasps] != [g.orientation for g in a.grasps]
    qs = [g.quality for g in a.grasps]
    assert qs == sorted(qs, reverse=True)


@pytest.mark.parametrize("name", ["giga", "vgiga", "vgiga-cvae"])
def test_detect_batch_equals_detect(versions, name):
    m = versions[name]
    items = [(TsdfVolume(demo_tsdf()), DetectParams(num_samples=5, min_quality=0.0, seed=4)),
             (TsdfVolume(OTHER, origin=(0.5, 0, 0)),
              DetectParams(num_samples=3, min_quality=0.0, seed=9, max_grasps=7))]
    batch = m.detect_batch(items)
    for (vol, p), res in zip(items, batch, strict=True):
        single = m.detect(vol, p)
        assert _key(single) == _key(res)
        np.testing.assert_allclose([g.orientation for g in single.grasps],
                                   [g.orientation for g in res.grasps], atol=1e-5)


def test_same_answer_in_another_process(versions):
    """Same request and seed in a fresh process: the same grasps (centres, samples,
    order) with the same numbers up to float summation order (torch's thread count in
    this test process may differ from the child's)."""
    m = versions["vgiga"]
    path = Path(m.path)
    code = (
        "import json; from pathlib import Path\n"
        "from vgiga.checkpoint import load_model_version\n"
        "from vgiga.grasps import DetectParams, TsdfVolume\n"
        "from vgiga.synthetic import demo_tsdf\n"
        f"m = load_model_version(Path({str(path)!r}))\n"
        "r = m.detect(TsdfVolume(demo_tsdf()), DetectParams(num_samples=10, min_quality=0.0,"
        " seed=5))\n"
        "print(json.dumps([[g.center, g.sample, g.quality, g.orientation] for g in r.grasps]))\n"
    )
    fresh = load_model_version(path)  # the saved (unperturbed) weights, as the child sees
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    child = json.loads(out)
    here = fresh.detect(TsdfVolume(demo_tsdf()), DetectParams(num_samples=10, min_quality=0.0,
                                                               seed=5)).grasps
    assert here and [(tuple(c), s) for c, s, _, _ in child] == [(g.center, g.sample)
                                                                for g in here]
    np.testing.assert_allclose([q for _, _, q, _ in child], [g.quality for g in here],
                               atol=1e-5)
    np.testing.assert_allclose([o for _, _, _, o in child], [g.orientation for g in here],
                               atol=1e-5)


def _spread(m, temperature):
    raw, _ = m.detector.raw_samples(
        TsdfVolume(demo_tsdf()), DetectParams(num_samples=12, temperature=temperature, seed=0))
    rot = raw.rotation.numpy()
    return np.mean([symmetric_angle_np(rot[:, 0], rot[:, s]).mean() for s in range(1, 12)]), raw


@pytest.mark.parametrize("name", ["vgiga", "vgiga-cvae"])
def test_temperature_zero_gives_identical_samples_and_spread_grows(versions, name):
    m = versions[name]
    s0, raw0 = _spread(m, 0.0)
    assert s0 < 1e-3  # identical up to float rounding (arccos magnifies 1e-7 to 1e-4 rad)
    assert torch.allclose(raw0.quality, raw0.quality[:, :1].expand_as(raw0.quality), atol=1e-6)
    assert torch.allclose(raw0.rotation, raw0.rotation[:, :1].expand_as(raw0.rotation),
                          atol=1e-6)
    s_lo, _ = _spread(m, 0.3)
    s_hi, _ = _spread(m, 1.5)
    assert 0 < s_lo < s_hi
    # de-duplication: at temperature 0 one grasp per centre survives
    res = m.detect(TsdfVolume(demo_tsdf()),
                   DetectParams(num_samples=8, temperature=0.0, min_quality=0.0, max_grasps=500))
    centres = [g.center for g in res.grasps]
    assert len(centres) == len(set(centres)) > 0


def test_origin_and_voxel_size_give_the_callers_frame(versions):
    m = versions["giga"]
    p = DetectParams(min_quality=0.0, max_grasps=20)
    base = m.detect(TsdfVolume(demo_tsdf()), p)
    moved = m.detect(TsdfVolume(demo_tsdf(), origin=(1.0, -2.0, 0.5), voxel_size=0.015), p)
    assert _key(base) == _key(moved) and base.grasps
    for a, b in zip(base.grasps, moved.grasps, strict=True):
        np.testing.assert_allclose(b.position, np.array([1.0, -2.0, 0.5])
                                   + (np.array(a.center) + 0.5) * 0.015)
        np.testing.assert_allclose(a.position, (np.array(a.center) + 0.5) * 0.0075)
        assert b.orientation == a.orientation
        assert b.width == pytest.approx(2 * a.width)


def test_mesh_on_request(versions):
    m = versions["giga"]
    res = m.detect(TsdfVolume(demo_tsdf(), origin=(1.0, 0, 0)),
                   DetectParams(include_mesh=True, min_quality=0.0))
    assert res.mesh is not None and "mesh_ms" in res.timing_ms
    v = res.mesh.vertices
    assert v.dtype == np.float32 and res.mesh.faces.dtype == np.int32 and len(v) > 100
    assert (v[:, 0] >= 1.0).all() and (v[:, 0] <= 1.3).all()
    assert res.mesh.faces.max() < len(v)


def test_width_absent_for_models_without_width(versions):
    res = versions["vgiga"].detect(TsdfVolume(demo_tsdf()), DetectParams(min_quality=0.0))
    assert res.grasps and all(g.width is None for g in res.grasps)
    res = versions["vgiga-cvae"].detect(TsdfVolume(demo_tsdf()), DetectParams(min_quality=0.0))
    assert all(g.width is not None and g.width > 0 for g in res.grasps)


def _quat_z(angle):
    return np.array([0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)])


@pytest.mark.parametrize(("make", "says"), [
    (lambda g: TsdfVolume(g[:39]), "shape (40, 40, 40), got (39, 40, 40)"),
    (lambda g: TsdfVolume(g[None]), "shape (40, 40, 40)"),
    (lambda g: TsdfVolume(g.tolist()), "got list"),
    (lambda g: TsdfVolume(np.where(g > 0.9, np.nan, g)), "NaN or infinite"),
    (lambda g: TsdfVolume(g * 3), "must lie in [0, 1]"),
    (lambda g: TsdfVolume(g, voxel_size=0.0), "voxel_size must be > 0"),
    (lambda g: TsdfVolume(g, origin=(0.0, float("nan"), 0.0)), "origin must be 3 finite"),
    (lambda g: DetectParams(num_samples=0), "num_samples must be >= 1"),
    (lambda g: DetectParams(num_samples=2.5), "num_samples must be an integer"),
    (lambda g: DetectParams(max_grasps=0), "max_grasps must be >= 1"),
    (lambda g: DetectParams(temperature=-1), "temperature must be >= 0"),
    (lambda g: DetectParams(min_quality=1.5), "min_quality must be in [0, 1]"),
    (lambda g: DetectParams(seed=-3), "seed must be >= 0"),
])
def test_in_process_inputs_are_checked_as_the_service_checks_them(make, says):
    """A researcher calling detect directly gets the contract's errors, not a torch
    traceback, a ZeroDivisionError or silently empty or negative results."""
    with pytest.raises(ValueError, match=re.escape(says)):
        make(demo_tsdf())


def test_postprocess_nms_threshold_dedup_and_ranking():
    cfg = InferenceConfig(smoothing_sigma=0.0, nms_window=4, dedup_angle_deg=10.0)
    mask = np.zeros((40, 40, 40), bool)
    index = np.array([[10, 10, 10], [11, 10, 10], [30, 30, 30], [20, 20, 20]])
    mask[tuple(index.T)] = True
    quality = np.array([[0.9, 0.9, 0.8], [0.95, 0.1, 0.1], [0.7, 0.3, 0.6], [0.4, 0.3, 0.2]])
    rot = np.stack([np.stack([_quat_z(0.0), _quat_z(0.05), _quat_z(1.0)])] * 4)
    rot[2, 2] = _quat_z(np.pi)  # a gripper flip of sample 0: a duplicate
    p = DetectParams(min_quality=0.5, max_grasps=10)
    out = postprocess(index, quality, rot, None, mask, p, cfg)
    # centre 0 is suppressed by its better neighbour 1; centre 3 is below min_quality;
    # at centre 2, sample 2 is a flip of sample 0
    assert out == [(pytest.approx(0.95), 1, 0), (pytest.approx(0.7), 2, 0)]
    assert symmetric_angle_np(rot[2, 0], rot[2, 2]) < 1e-6
    out = postprocess(index, quality, rot, None, mask, DetectParams(min_quality=0.0,
                                                                   max_grasps=2), cfg)
    assert len(out) == 2
    # the width filter drops samples whose width is out of range (grid-edge units)
    width = np.full(quality.shape, 0.04 / 0.3)
    width[1, 0] = 0.075 / 0.3
    out = postprocess(index, quality, rot, width, mask, p, cfg)
    assert (1, 0) not in [(r, s) for _, r, s in out] and out[0][1:] == (0, 0)
    width[1, :] = 0.075 / 0.3  # every sample of centre 1 dropped: no peak, no NaN there
    out = postprocess(index, quality, rot, width, mask,
                      DetectParams(min_quality=0.0), InferenceConfig(smoothing_sigma=1.0))
    assert all(np.isfinite(q) for q, _, _ in out) and 1 not in [r for _, r, _ in out]


def test_smoothing_is_normalised_over_the_band():
    cfg = InferenceConfig(smoothing_sigma=1.0, dedup_angle_deg=0.0)
    mask = np.zeros((40, 40, 40), bool)
    mask[10:20, 10:20, 10] = True
    index = np.argwhere(mask)
    quality = np.full((len(index), 1), 0.8)
    rot = np.tile(_quat_z(0.0), (len(index), 1, 1))
    out = postprocess(index, quality, rot, None, mask,
                      DetectParams(min_quality=0.0, max_grasps=1000), cfg)
    # a constant field stays constant (no darkening at the band's edge)
    assert out and all(q == pytest.approx(0.8, abs=1e-5) for q, _, _ in out)


def _full_grid_peaks(index, quality, mask, min_quality, cfg):
    """Steps 2-3 of the post-processing on the whole 40^3 grid (the reference the cropped
    filters of `postprocess` must reproduce): (smoothed score per row, peak rows)."""
    from scipy import ndimage

    best = quality.max(axis=1)
    vol = np.zeros(mask.shape, np.float32)
    vol[tuple(index.T)] = best
    num = ndimage.gaussian_filter(vol, cfg.smoothing_sigma, mode="nearest")
    den = ndimage.gaussian_filter(mask.astype(np.float32), cfg.smoothing_sigma, mode="nearest")
    smooth = np.where(mask, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)
    smooth[smooth < min_quality] = 0.0
    peaks = (ndimage.maximum_filter(smooth, size=cfg.nms_window) == smooth) & (smooth > 0)
    peaks &= vol > 0
    return smooth[tuple(index.T)], set(np.flatnonzero(peaks[tuple(index.T)]).tolist())


@pytest.mark.parametrize("seed", range(6))
def test_cropped_filters_equal_the_full_grid(seed):
    """The filters run on the band's bounding box; bands that touch the grid's faces, sit
    in a corner or fill a thin slab must give the full-grid scores and peaks exactly."""
    rng = np.random.default_rng(seed)
    cfg = InferenceConfig(smoothing_sigma=1.0, nms_window=4, dedup_angle_deg=0.0)
    mask = np.zeros((40, 40, 40), bool)
    lo = rng.integers(0, 30, 3) if seed % 2 else np.array([0, 0, rng.integers(0, 30)])
    hi = np.minimum(lo + rng.integers(3, 40, 3), 40)
    mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = rng.random(tuple(hi - lo)) < 0.6
    index = np.argwhere(mask)
    quality = rng.random((len(index), 3)).astype(np.float32)
    rot = np.tile(_quat_z(0.0), (len(index), 3, 1))
    p = DetectParams(min_quality=0.3, max_grasps=100000)
    out = postprocess(index, quality, rot, None, mask, p, cfg)
    smooth, peaks = _full_grid_peaks(index, quality, mask, p.min_quality, cfg)
    assert {row for _, row, _ in out} == peaks
    for q, row, s in out:
        assert q == float(quality[row, s] * (smooth[row] / quality[row].max()))


def test_inference_kernels_give_the_same_planes(versions):
    """The encoder's inference kernels (channels-last U-Net, conv_in through oneDNN) give
    the planes of the plain modules."""
    enc = versions["vgiga"].model.encoder
    assert enc.inference_kernels  # turned on by the Detector
    plain = copy.deepcopy(enc)
    plain.inference_kernels = False
    plain.to(memory_format=torch.contiguous_format)
    x = torch.from_numpy(np.stack([demo_tsdf(), OTHER]).astype(np.float32))
    with torch.inference_mode():
        np.testing.assert_allclose(enc(x).numpy(), plain(x).numpy(), atol=1e-5)
        np.testing.assert_allclose(enc._conv_in(x[:, None]).numpy(),
                                   plain.conv_in(x[:, None]).numpy(), atol=1e-6)


@pytest.mark.parametrize("name", ["giga", "vgiga", "vgiga-cvae"])
@pytest.mark.parametrize("factored", [True, False])
def test_a_grid_with_no_grasp_centre_gives_no_grasps(versions, name, factored):
    """A camera that saw nothing (every voxel 0, 'unobserved') or only the inside of an
    object has no band centre: no grasps, not an error, alone or in a batch."""
    m = versions[name]
    det = m.detector if factored else Detector(m.model, m.detector.cfg, factored=False)
    p = DetectParams(num_samples=10, min_quality=0.0, seed=1)
    for values in (np.zeros((40, 40, 40), np.float32), np.full((40, 40, 40), 0.25, np.float32)):
        assert not centre_mask(values, det.cfg).any()
        res = det.detect(TsdfVolume(values), dataclasses.replace(p, include_mesh=True))
        assert res.grasps == []
    real = (TsdfVolume(demo_tsdf()), p)
    batch = det.detect_batch([(TsdfVolume(np.zeros((40, 40, 40), np.float32)), p), real])
    assert batch[0].grasps == [] and _key(batch[1]) == _key(det.detect(*real))
    assert batch[1].grasps


@pytest.mark.parametrize("name", ["giga", "vgiga-cvae", "vgiga-cvae-narrow"])
def test_fast_detect_equals_the_straightforward_detector(versions, name):
    m = versions[name]
    slow = Detector(m.model, m.detector.cfg, factored=False)
    for vol in (TsdfVolume(demo_tsdf()), TsdfVolume(OTHER)):
        p = DetectParams(num_samples=6, min_quality=0.0, max_grasps=40, seed=2)
        fast, ref = m.detect(vol, p), slow.detect(vol, p)
        assert fast.grasps and [(g.center, g.sample) for g in fast.grasps] == [
            (g.center, g.sample) for g in ref.grasps]
        np.testing.assert_allclose([g.quality for g in fast.grasps],
                                   [g.quality for g in ref.grasps], atol=1e-5)


def test_noise_is_the_fixed_streams_whoever_draws_them():
    """The noise is NOISE_STREAMS seeded torch streams over blocks of centres (the
    definition every shipped result was measured with), whichever threads draw them."""
    shape, seed = (1003, 7, 16), 42
    bounds = np.linspace(0, shape[0], NOISE_STREAMS + 1).astype(int)
    seeds = np.random.SeedSequence(seed).generate_state(NOISE_STREAMS, dtype=np.uint64)
    expected = torch.cat([
        torch.empty((b - a, *shape[1:])).normal_(
            generator=torch.Generator().manual_seed(int(s) & 0x7FFF_FFFF_FFFF_FFFF))
        for a, b, s in zip(bounds[:-1], bounds[1:], seeds, strict=True)])
    assert torch.equal(parallel_normal(shape, seed), expected)
    assert torch.equal(NoiseDraw(shape, seed).result(), expected)  # all in this thread
    draw = NoiseDraw(shape, seed)
    with ThreadPoolExecutor(max_workers=3) as pool:
        for _ in range(3):
            pool.submit(draw.draw_some)
        got = draw.result()
    assert torch.equal(got, expected)


def test_noise_into_a_buffer_is_the_same_noise():
    shape = (37, 5, 8)
    buf = torch.full(shape, 7.0)
    out = parallel_normal(shape, 11, out=buf)
    assert out is buf
    assert torch.equal(buf, parallel_normal(shape, 11))
    with pytest.raises(ValueError, match="noise buffer of shape"):
        parallel_normal((37, 5, 9), 11, out=buf)


def test_kept_noise_buffer_never_leaks_between_calls(versions):
    """The detector's per-thread noise buffer is reused across calls of other sizes and
    threads: every answer equals the one a fresh detector gives."""
    m = versions["vgiga-cvae"]
    calls = [(TsdfVolume(demo_tsdf()), DetectParams(num_samples=10, min_quality=0.0, seed=3)),
             (TsdfVolume(OTHER), DetectParams(num_samples=3, min_quality=0.0, seed=4)),
             (TsdfVolume(demo_tsdf()), DetectParams(num_samples=12, min_quality=0.0, seed=5))]
    expected = [_key(Detector(m.model, m.detector.cfg).detect(v, p)) for v, p in calls]
    det = Detector(m.model, m.detector.cfg)
    assert [_key(det.detect(v, p)) for v, p in calls + calls[:1]] == expected + expected[:1]
    with ThreadPoolExecutor(max_workers=3) as pool:
        got = list(pool.map(lambda vp: _key(det.detect(*vp)), calls * 2))
    assert got == expected * 2


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc only")
def test_allocator_tuning_is_on_by_default_and_can_be_turned_off():
    code = ("from vgiga.inference import retain_freed_memory as r; "
            "print(r(), r())")
    env = {k: v for k, v in os.environ.items() if k != MALLOC_TUNING_ENV}
    on = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                        check=True, env=env).stdout.split()
    off = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**env, MALLOC_TUNING_ENV: "0"}).stdout.split()
    assert on == ["True", "True"] and off == ["False", "False"]


@pytest.mark.parametrize("dilation", [0, 1, 2, 3])
def test_band_mask_equals_scipys_masked_dilation(dilation):
    """The band of docs/model_core.md ('outside' dilated, never into 'inside') as scipy computes
    it, on the demo scene and on random volumes."""
    from scipy import ndimage

    cfg = dataclasses.replace(InferenceConfig(), mask_dilation=dilation)
    rng = np.random.default_rng(dilation)
    vols = [demo_tsdf(), OTHER] + [rng.choice([0.0, 0.3, 0.8], size=(40, 40, 40), p=[0.5, 0.2, 0.3])
                                   .astype(np.float32) for _ in range(3)]
    for v in vols:
        outside = v > cfg.tsdf_mask_threshold
        inside = (v > 1e-3) & (v < cfg.tsdf_mask_threshold)
        ref = (ndimage.binary_dilation(outside, iterations=dilation, mask=~inside)
               if dilation else outside.copy())
        b, bz = cfg.border_xy_voxels, cfg.border_z_voxels
        ref[:b], ref[40 - b:], ref[:, :b], ref[:, 40 - b:], ref[:, :, :bz] = (False,) * 5
        got = centre_mask(v, cfg)
        assert got.sum() > 0 and np.array_equal(got, ref)


@pytest.mark.parametrize("overlap", [True, False])
def test_noise_overlapped_with_the_encoder_gives_the_same_grasps(versions, monkeypatch,
                                                                 overlap):
    """Drawing the noise on the lane while the encoder runs on one thread fewer is a
    schedule, not a different computation; the torch thread count is restored."""
    m = versions["vgiga-cvae"]
    items = [(TsdfVolume(demo_tsdf()), DetectParams(num_samples=10, min_quality=0.0, seed=6)),
             (TsdfVolume(OTHER), DetectParams(num_samples=4, min_quality=0.0, seed=8))]
    monkeypatch.setattr(inference, "overlap_noise", lambda normals: False)
    expected = [_key(r) for r in m.detect_batch(items)]
    monkeypatch.setattr(inference, "overlap_noise", lambda normals: overlap)
    threads = torch.get_num_threads()
    for workers in (1, 2):
        torch.set_num_threads(workers)
        try:
            assert [_key(r) for r in m.detect_batch(items)] == expected
            assert [_key(m.detect(*it)) for it in items] == expected
            assert torch.get_num_threads() == workers
        finally:
            torch.set_num_threads(threads)


def test_a_failed_detect_leaves_the_noise_lane_and_buffer_clean(versions, monkeypatch):
    """An error after the lane started drawing (here: in the encoder) propagates, and the
    next detect in the same thread (same kept buffer) gets exactly its own noise."""
    m = versions["vgiga-cvae"]
    vol, p = TsdfVolume(demo_tsdf()), DetectParams(num_samples=10, min_quality=0.0, seed=6)
    expected = _key(m.detect(vol, p))
    monkeypatch.setattr(inference, "overlap_noise", lambda normals: True)
    det = Detector(m.model, m.detector.cfg)
    real = m.model.encode

    def broken(x):
        raise RuntimeError("encoder failed")

    monkeypatch.setattr(m.model, "encode", broken)
    with pytest.raises(RuntimeError, match="encoder failed"):
        det.detect(vol, dataclasses.replace(p, seed=99))
    monkeypatch.setattr(m.model, "encode", real)
    assert _key(det.detect(vol, p)) == expected


SHIPPED = Path(__file__).resolve().parents[2] / "models"
EXAMPLES = Path(__file__).resolve().parents[2] / "client" / "examples"


@pytest.mark.quick
@pytest.mark.parametrize("model", ["giga/4", "vgiga-cvae/5"])
@pytest.mark.parametrize("scene", ["tsdf_pile_seed0.npy", "tsdf_packed_seed0.npy"])
def test_occupancy_grid_is_the_full_evaluation(model, scene):
    """The mesh's coarse-to-fine occupancy: the full grid through the per-cell tables is
    the decoder's own forward at every voxel centre, and the coarse-to-fine grid has the
    same sign everywhere and the exact value at both ends of every edge that crosses the
    level, so marching cubes gives the same mesh; it evaluates under half the voxels."""
    from skimage import measure

    version = load_model_version(SHIPPED / model)
    tsdf = np.load(EXAMPLES / scene).astype(np.float32)
    r = inference.R
    with torch.inference_mode():
        planes = version.model.encode(torch.from_numpy(tsdf)[None])
        points = torch.from_numpy(inference.centre_points(inference._ALL_CENTRES))[None]
        reference = version.model.occupancy_logits(planes, points).reshape(r, r, r).numpy()
    exact = inference.occupancy_grid(version.model, planes[:, 0], exact=True)
    np.testing.assert_allclose(exact, reference, atol=1e-4)
    calls = []
    dec = version.model.occ_decoder
    real = dec.centre_logits
    dec.centre_logits = lambda t, i, n: calls.append(len(i)) or real(t, i, n)
    fast = inference.occupancy_grid(version.model, planes[:, 0])
    assert sum(calls) < r ** 3 / 2
    assert ((fast > 0) == (exact > 0)).all()
    assert inference.crossing_error(fast, exact) == 0.0
    pos = exact > 0
    if model == "vgiga-cvae/5" and "packed" in scene:
        assert pos.sum() > 100  # a surface to compare
    if not pos.any():
        return  # no surface (the shipped heads call the example pile free): no mesh
    v_fast, f_fast, _, _ = measure.marching_cubes(fast, level=0.0)
    v_exact, f_exact, _, _ = measure.marching_cubes(exact, level=0.0)
    np.testing.assert_array_equal(f_fast, f_exact)
    np.testing.assert_allclose(v_fast, v_exact, atol=1e-5)


def test_occupancy_grid_refuses_a_latent_decoder(versions):
    dec = versions["vgiga"].model.occ_decoder
    assert dec.fc_z is None  # the occupancy decoder never takes z
    from vgiga.networks import LocalDecoder

    with pytest.raises(ValueError, match="latent"):
        LocalDecoder(96, 32, 2, 1, z_dim=4).centre_logits(torch.zeros(3, 1600, 64),
                                                          torch.zeros(1, 3, dtype=torch.long), 40)
