"""Observation views (`--view side|random|multi`): where the cameras are, and that a
dataset records the cameras its TSDF was fused from."""

from __future__ import annotations

import io

import numpy as np
import pytest

from vgiga_sim import camera
from vgiga_sim.datagen import GenerateConfig, SceneMaker
from vgiga_sim.transform import Transform


def _eye_and_forward(extrinsic: Transform) -> tuple[np.ndarray, np.ndarray]:
    pose = extrinsic.inverse()
    return pose.translation, pose.rotation.apply([0.0, 0.0, 1.0])


def test_side_view_is_the_evaluation_side_view() -> None:
    (view,) = camera.observation_views("side", np.random.default_rng(0))
    np.testing.assert_allclose(view.as_matrix(), camera.eval_side_view().as_matrix())


@pytest.mark.parametrize("kind", ["random", "multi"])
def test_cap_views_lie_on_the_cap_and_look_at_the_workspace(kind: str) -> None:
    rng = np.random.default_rng(3)
    target = camera.SIDE_VIEW_ORIGIN
    seen_theta = []
    for _ in range(50):
        views = camera.observation_views(kind, rng)
        assert len(views) == (1 if kind == "random" else camera.MULTI_VIEWS)
        for v in views:
            eye, forward = _eye_and_forward(v)
            offset = eye - target
            r = np.linalg.norm(offset)
            assert 0.48 - 1e-9 <= r <= 0.72 + 1e-9
            theta = np.arccos(offset[2] / r)
            assert 0.0 <= theta <= camera.CAP_THETA_MAX + 1e-9
            seen_theta.append(theta)
            np.testing.assert_allclose(forward, -offset / r, atol=1e-9)  # looks at it
    assert max(seen_theta) > 0.8 * camera.CAP_THETA_MAX and min(seen_theta) < 0.3


def test_multi_views_are_spread_around_the_workspace() -> None:
    views = camera.observation_views("multi", np.random.default_rng(1))
    azimuths = sorted(np.arctan2(*(_eye_and_forward(v)[0] - camera.SIDE_VIEW_ORIGIN)[1::-1])
                      for v in views)
    gaps = np.diff([*azimuths, azimuths[0] + 2 * np.pi])
    np.testing.assert_allclose(gaps, 2 * np.pi / camera.MULTI_VIEWS, atol=1e-9)


def test_unknown_view_is_refused_with_the_known_ones() -> None:
    with pytest.raises(ValueError, match="side, random, multi"):
        camera.observation_views("top", np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown view"):
        GenerateConfig("pile", view="top").resolved()


def test_dataset_records_the_cameras_of_its_tsdf() -> None:
    maker = SceneMaker(GenerateConfig("pile", None, master_seed=7, num_scenes=1,
                                      grasps_per_scene=2, occ_points=200, noise="none",
                                      view="multi"))
    try:
        result = maker.make(0)
    finally:
        maker.close()
    with np.load(io.BytesIO(result.npz)) as d:
        assert d["observe_extrinsics"].shape == (camera.MULTI_VIEWS, 7)
        np.testing.assert_array_equal(d["side_extrinsic"], d["observe_extrinsics"][0])
        assert (d["tsdf"] > 0).mean() > 0.01
