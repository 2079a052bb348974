"""Depth-noise models and the standard camera views."""

from __future__ import annotations

import numpy as np
import pytest

from vgiga_proto import grid
from vgiga_sim.camera import (
    CIRCLE_ORIGIN,
    datagen_views,
    eval_circle_views,
    eval_side_view,
    random_side_view,
)
from vgiga_sim.noise import NOISE_MODELS, apply_noise

pytestmark = pytest.mark.quick

DEPTH = np.full((480, 640), 0.6, dtype=np.float32)


@pytest.mark.parametrize("kind", sorted(NOISE_MODELS))
def test_sim_noise_is_seeded_and_changes_the_image(kind: str) -> None:
    a = apply_noise(DEPTH, kind, np.random.default_rng(1))
    b = apply_noise(DEPTH, kind, np.random.default_rng(1))
    c = apply_noise(DEPTH, kind, np.random.default_rng(2))
    assert a.dtype == np.float32 and a.shape == DEPTH.shape
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, DEPTH)


def test_sim_noise_statistics() -> None:
    rng = np.random.default_rng(0)
    norm = apply_noise(DEPTH, "norm", rng) - DEPTH
    assert norm.std() == pytest.approx(0.005, rel=0.02) and abs(norm.mean()) < 1e-4
    # dex: one global scale per image, Gamma(1000, 0.001): mean 1, std ~0.032.
    small = DEPTH[:48, :64]
    scales = [np.median(apply_noise(small, "dex", rng)) / 0.6 for _ in range(300)]
    assert np.mean(scales) == pytest.approx(1.0, abs=0.01)
    assert np.std(scales) == pytest.approx(0.032, abs=0.008)
    # dex's additive field is drawn at 1/4 resolution: neighbouring pixels correlate.
    fields = [apply_noise(small, "dex", rng) for _ in range(10)]
    field = next(f - np.median(f) for f in fields if np.ptp(f) > 0.01)
    assert np.corrcoef(field[:, :-1].ravel(), field[:, 1:].ravel())[0, 1] > 0.8
    # trans resamples from jittered neighbours: on alternating columns many pixels flip.
    stripes = np.tile(np.array([1.0, 0.0], dtype=np.float32), (48, 32))
    shuffled = apply_noise(stripes, "trans", np.random.default_rng(0))
    assert 0.05 < np.mean(np.abs(shuffled - stripes) > 0.5) < 0.9


def test_sim_no_noise_and_unknown_noise() -> None:
    rng = np.random.default_rng(0)
    for kind in (None, "", "none"):
        assert apply_noise(DEPTH, kind, rng) is DEPTH
    with pytest.raises(ValueError, match="dex"):
        apply_noise(DEPTH, "gauss", rng)


def _eye(extrinsic) -> np.ndarray:
    return extrinsic.inverse().translation


def _looks_at(extrinsic, target: np.ndarray) -> bool:
    cam = extrinsic.apply(target)
    return bool(np.linalg.norm(cam[:2]) < 1e-9 and cam[2] > 0)


def test_sim_eval_side_view_matches_giga() -> None:
    view = eval_side_view()
    np.testing.assert_allclose(_eye(view), [0.15, 0.15 - 0.6 * np.sin(np.pi / 3), 0.40],
                               atol=1e-12)
    assert _looks_at(view, np.array([0.15, 0.15, 0.10]))
    # Image "down" (+y of the camera) points down in the world.
    assert view.rotation.inv().apply([0.0, 1.0, 0.0])[2] < 0


def test_sim_datagen_views_are_seeded_and_in_range() -> None:
    views = datagen_views(np.random.default_rng(3), 50)
    again = datagen_views(np.random.default_rng(3), 50)
    assert [v.to_list() for v in views] == [v.to_list() for v in again]
    for view in views:
        offset = _eye(view) - CIRCLE_ORIGIN
        r = np.linalg.norm(offset)
        assert 0.48 <= r <= 0.72
        assert np.arccos(offset[2] / r) <= np.pi / 4 + 1e-9
        assert _looks_at(view, CIRCLE_ORIGIN)


def test_sim_circle_and_random_side_views() -> None:
    circle = eval_circle_views(6)
    assert len(circle) == 6
    for view in circle:
        offset = _eye(view) - CIRCLE_ORIGIN
        assert np.linalg.norm(offset) == pytest.approx(2 * grid.SIZE)
        assert np.arccos(offset[2] / np.linalg.norm(offset)) == pytest.approx(np.pi / 6)
    rng = np.random.default_rng(0)
    for _ in range(20):
        eye = _eye(random_side_view(rng))
        assert eye[1] < 0.15  # always seen from the -y side
