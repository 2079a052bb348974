"""`vgiga_proto.fusion` (numpy, used by the simulator and the service) against Open3D's
UniformTSDFVolume, the fusion VGN, GIGA and this project's earlier data were made with.

The numpy fusion repeats Open3D's float32 operations in Open3D's order (including its
running sum along z), and on these scenes the two volumes come out bit for bit the same.
The stated tolerance, what the tests require: equal weights and raw TSDF values (in
units of the 3 cm truncation) within 1e-4 (3 micrometres) on at least 99.9 % of the
voxels, wire grids within 1e-3 on average, and 120^3 zero-crossing clouds with the same
points in the same order within 1e-4 m for 99 % of them.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from vgiga_proto import grid
from vgiga_proto.fusion import TRUNCATION_VOXELS, Intrinsics, TsdfFusion
from vgiga_sim.camera import FAR, CameraIntrinsic, datagen_views, eval_side_view, render
from vgiga_sim.noise import apply_noise
from vgiga_sim.scenes import generate_scene
from vgiga_sim.tsdf import fuse
from vgiga_sim.world import World


def _open3d_fuse(depths: list[np.ndarray], extrinsics: list[np.ndarray], intr: CameraIntrinsic,
                 resolution: int) -> o3d.pipelines.integration.UniformTSDFVolume:
    """The harness's fusion before it moved to vgiga_proto, as the reference."""
    volume = o3d.pipelines.integration.UniformTSDFVolume(
        length=grid.SIZE, resolution=resolution,
        sdf_trunc=TRUNCATION_VOXELS * grid.SIZE / resolution,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor)
    o3d_intr = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy,
                                                 intr.cx, intr.cy)
    for depth, extrinsic in zip(depths, extrinsics, strict=True):
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.zeros_like(depth)), o3d.geometry.Image(depth),
            depth_scale=1.0, depth_trunc=FAR, convert_rgb_to_intensity=False)
        volume.integrate(rgbd, o3d_intr, extrinsic)
    return volume


@pytest.fixture(scope="module")
def pile_views():
    """A pile scene seen from the evaluation side view and six data-generation views,
    with the evaluation's depth noise on the side view."""
    intr = CameraIntrinsic()
    with World(0) as world:
        generate_scene(world, "pile", 5, 11, "blocks")
        rng = np.random.default_rng(5)
        views = [eval_side_view(), *datagen_views(rng, 6)]
        depths = [render(world.client, intr, v)[0] for v in views]
    depths[0] = apply_noise(depths[0], "dex", np.random.default_rng(1))
    return intr, depths, views


def test_fusion_matches_open3d_tsdf_and_weights_one_and_seven_views(pile_views) -> None:
    intr, depths, views = pile_views
    for n in (1, 7):
        ref = _open3d_fuse(depths[:n], [v.as_matrix() for v in views[:n]], intr, 40)
        values = np.asarray(ref.extract_volume_tsdf())
        ref_t, ref_w = values[:, 0].reshape(grid.SHAPE), values[:, 1].reshape(grid.SHAPE)
        ours = fuse(depths[:n], views[:n], intr)
        t, w = ours.tsdf_and_weight()
        assert (ref_w > 0).sum() > 5000
        same = (np.abs(t - ref_t) <= 1e-4) & (w == ref_w)
        assert same.mean() >= 0.999, (n, 1 - same.mean())
        wire_ref = grid.encode_tsdf(ref_t, ref_w)
        assert np.abs(ours.get_grid() - wire_ref).mean() <= 1e-3


def test_fusion_cloud_matches_open3d_point_cloud(pile_views) -> None:
    intr, depths, views = pile_views
    ref = _open3d_fuse(depths, [v.as_matrix() for v in views], intr, 120)
    ref_cloud = ref.extract_point_cloud()
    ref_points, ref_normals = np.asarray(ref_cloud.points), np.asarray(ref_cloud.normals)
    ours = fuse(depths, views, intr, resolution=120).get_cloud(crop=False)
    assert len(ref_points) > 1000
    assert abs(len(ours) - len(ref_points)) <= 0.01 * len(ref_points)
    # Same points, same order (datagen draws points by index from a seeded generator).
    n = min(len(ours), len(ref_points))
    close = np.linalg.norm(ours.points[:n] - ref_points[:n], axis=1) < 1e-4
    assert close.mean() >= 0.99
    cos = np.sum(ours.normals[:n][close] * ref_normals[:n][close], axis=1)
    assert np.percentile(cos, 1) > 0.999


def test_fusion_skips_holes_zero_and_nan() -> None:
    """A hole never writes a voxel: the image with holes fuses like the image without
    those pixels' rays, and NaN does not poison the grid."""
    intr = Intrinsics(540.0, 540.0, 320.0, 240.0, 640, 480)
    cam = eval_side_view().as_matrix()
    with World(0) as world:
        depth = render(world.client, CameraIntrinsic(), eval_side_view())[0]
    full = TsdfFusion()
    full.integrate(depth, intr, cam)
    holed = depth.copy()
    holed[200:280, 280:360] = 0.0
    holed[100:140, :] = np.nan
    fused = TsdfFusion()
    fused.integrate(holed, intr, cam)
    assert np.isfinite(fused.tsdf).all()
    assert 0 < (fused.weight > 0).sum() < (full.weight > 0).sum()
    observed = fused.weight > 0
    np.testing.assert_array_equal(fused.tsdf[observed], full.tsdf[observed])


def test_fusion_one_view_fuses_in_place_of_open3d_at_any_extrinsic() -> None:
    """A camera that is turned about its axis (the image upside down) still fuses the
    same volume as Open3D: no hidden assumption of an upright camera."""
    intr = CameraIntrinsic()
    side = eval_side_view()
    flip = np.diag([-1.0, -1.0, 1.0, 1.0]) @ side.as_matrix()  # rolled 180 degrees
    with World(0) as world:
        generate_scene(world, "packed", 4, 3, "blocks")
        from vgiga_sim.transform import Transform
        turned = Transform.from_matrix(flip)
        depth = render(world.client, intr, turned)[0]
    ref = _open3d_fuse([depth], [flip], intr, 40)
    values = np.asarray(ref.extract_volume_tsdf())
    ref_t = values[:, 0].reshape(grid.SHAPE)
    ours = TsdfFusion()
    ours.integrate(depth, Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy, intr.width,
                                     intr.height), flip, max_depth=FAR)
    assert (np.abs(ours.tsdf - ref_t) <= 1e-4).mean() >= 0.999
