"""TSDF fusion: the 0.5 iso-surface of a fused primitive lies on the primitive."""

from __future__ import annotations

import numpy as np
import pytest

from vgiga_proto import grid
from vgiga_sim.camera import CameraIntrinsic, eval_circle_views, eval_side_view, render
from vgiga_sim.objects import ObjectModel, primitives_dir
from vgiga_sim.transform import Transform
from vgiga_sim.tsdf import TSDFVolume, observe
from vgiga_sim.world import World

BOX = "box_07"


def _box_scene() -> tuple[World, np.ndarray, np.ndarray]:
    """A world with one axis-aligned box standing on the table; returns it with the
    box's lower and upper corners (m)."""
    world = World(0)
    path = primitives_dir() / f"{BOX}.obj"
    verts = np.array([[float(v) for v in line.split()[1:4]]
                      for line in path.read_text().splitlines() if line.startswith("v ")])
    half = (verts.max(axis=0) - verts.min(axis=0)) / 2
    centre = np.array([0.143, 0.161, grid.TABLE_HEIGHT + half[2]])
    world.add_object(ObjectModel(BOX, f"primitives:{BOX}.obj"), 1.0,
                     Transform.from_translation(centre))
    return world, centre - half, centre + half


def _box_table_distance(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance (m) from each point to the surface of box [lo, hi] union the table top."""
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    q = np.abs(points - centre) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    box = np.abs(outside + inside)
    return np.minimum(box, np.abs(points[:, 2] - grid.TABLE_HEIGHT))


def _iso_crossings(values: np.ndarray) -> np.ndarray:
    """World points where the wire grid crosses 0.5 between neighbouring observed voxel
    centres, linearly interpolated; uses the voxel-centre convention of vgiga_proto."""
    points = []
    for axis in range(3):
        lower = [slice(None)] * 3
        upper = [slice(None)] * 3
        lower[axis], upper[axis] = slice(0, -1), slice(1, None)
        v0, v1 = values[tuple(lower)], values[tuple(upper)]
        mask = (v0 > 0) & (v1 > 0) & ((v0 - 0.5) * (v1 - 0.5) < 0)
        index = np.argwhere(mask).astype(np.float64)
        index[:, axis] += (0.5 - v0[mask]) / (v1[mask] - v0[mask])
        points.append(grid.voxel_centers(index))
    return np.vstack(points)


@pytest.fixture(scope="module")
def box_world():
    world, lo, hi = _box_scene()
    yield world, lo, hi
    world.close()


def test_sim_iso_surface_lies_on_the_primitive_within_a_voxel(box_world) -> None:
    world, lo, hi = box_world
    views = [eval_side_view(), *eval_circle_views(6)]
    (volume,), _ = observe(world.client, views)
    values = volume.get_grid()
    assert values.dtype == np.float32 and values.shape == grid.SHAPE
    assert values.min() >= 0.0 and values.max() <= 1.0
    points = _iso_crossings(values)
    # Above the concave box/table corner, where projective TSDFs round the edge off.
    near_box = points[np.all((points > lo - 0.02) & (points < hi + 0.02), axis=1)
                      & (points[:, 2] > grid.TABLE_HEIGHT + 2 * grid.VOXEL_SIZE)]
    assert len(near_box) > 50, "the box's surface should produce many crossings"
    assert _box_table_distance(near_box, lo, hi).max() < grid.VOXEL_SIZE
    # Signed offset of each face's crossings (outward positive). A voxel-centre
    # convention off by half a voxel would shift opposite faces by +-3.75 mm.
    offsets = {}
    for axis in range(3):
        for sign, face in ((-1, lo), (1, hi)):
            others = [d for d in range(3) if d != axis]
            on_face = (np.abs(near_box[:, axis] - face[axis]) < grid.VOXEL_SIZE) & np.all(
                (near_box[:, others] > lo[others] + 0.004)
                & (near_box[:, others] < hi[others] - 0.004), axis=1)
            if on_face.sum() >= 5:
                offsets[axis, sign] = np.mean((near_box[on_face, axis] - face[axis]) * sign)
    assert set(offsets) >= {(0, -1), (0, 1), (1, -1), (1, 1), (2, 1)}, offsets
    for axis in (0, 1):
        shift = (offsets[axis, 1] - offsets[axis, -1]) / 2
        assert abs(shift) < 0.25 * grid.VOXEL_SIZE, (axis, shift)
    assert abs(offsets[2, 1]) < 0.25 * grid.VOXEL_SIZE  # the top, seen from above


@pytest.mark.quick
def test_sim_iso_surface_orientation_free_side_is_above_half(box_world) -> None:
    world, lo, hi = box_world
    (volume,), _ = observe(world.client, [eval_side_view()])
    values = volume.get_grid()
    centre = (lo + hi) / 2
    above = grid.world_to_index(np.array([centre[0], centre[1], hi[2] + 0.006]))
    below = grid.world_to_index(np.array([centre[0], centre[1], hi[2] - 0.006]))
    assert values[tuple(above)] > 0.5 > values[tuple(below)] > 0.0
    far_free = grid.world_to_index(np.array([centre[0], centre[1], hi[2] + 0.08]))
    assert values[tuple(far_free)] == 0.0  # truncated free space is stored as 0


def test_sim_point_cloud_lies_on_surfaces_with_outward_normals(box_world) -> None:
    world, lo, hi = box_world
    views = [eval_side_view(), *eval_circle_views(6)]
    (volume,), _ = observe(world.client, views, resolutions=(120,))
    cloud = volume.get_cloud()
    assert len(cloud) > 200
    assert cloud.points[:, 2].min() >= grid.VALID_LOWER[2]  # table cropped away
    dist = _box_table_distance(cloud.points, lo, hi)
    assert np.percentile(dist, 95) < 0.0025
    inner = np.all((cloud.points[:, :2] > lo[:2] + 0.005)
                   & (cloud.points[:, :2] < hi[:2] - 0.005), axis=1)
    on_top = inner & (np.abs(cloud.points[:, 2] - hi[2]) < 0.002)
    assert on_top.sum() > 10
    assert np.all(cloud.normals[on_top][:, 2] > 0.9)


@pytest.mark.quick
def test_sim_depth_matches_the_camera_geometry() -> None:
    """The side view's centre ray hits the table where the extrinsic says it should."""
    with World(0) as world:
        intr = CameraIntrinsic()
        extrinsic = eval_side_view()
        depth, _ = render(world.client, intr, extrinsic)
        eye = extrinsic.inverse().translation
        np.testing.assert_allclose(eye, [0.15, 0.15 - 0.6 * np.sin(np.pi / 3), 0.10 + 0.3],
                                   atol=1e-9)
        forward = np.array([0.15, 0.15, 0.10]) - eye
        forward /= np.linalg.norm(forward)
        for row, col in [(240, 320), (100, 320), (400, 500), (300, 100), (50, 600)]:
            ray = extrinsic.rotation.inv().apply(
                [(col - intr.cx) / intr.fx, (row - intr.cy) / intr.fy, 1.0])
            s = (grid.TABLE_HEIGHT - eye[2]) / ray[2]  # ray has unit z-depth
            assert depth[row, col] == pytest.approx(s, rel=1e-4)  # a pixel off: ~1e-3
        assert depth[0, 0] > 1.9  # sky: nothing within the far plane


@pytest.mark.quick
def test_sim_integrate_rejects_wrong_image_size() -> None:
    with pytest.raises(ValueError, match="shape"):
        TSDFVolume().integrate(np.zeros((10, 10), np.float32), CameraIntrinsic(),
                               eval_side_view())
