"""Labels of the yaw sweep: the single-label reduction, grasp-point sampling, and real
grasp trials on a lone box in PyBullet."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgiga_proto import grid
from vgiga_sim import datagen
from vgiga_sim.gripper import Outcome
from vgiga_sim.scenes import SceneObject, SceneSpec
from vgiga_sim.tsdf import PointCloud
from vgiga_sim.world import World

pytestmark = pytest.mark.quick

S, F = Outcome.SUCCESS, Outcome.COLLISION_APPROACH


def sweep(*ok: bool) -> tuple[np.ndarray, np.ndarray]:
    outcomes = np.array([S if o else F for o in ok], dtype=np.int8)
    widths = np.where(outcomes == S, 0.01 * (np.arange(len(ok)) + 1), grid.MAX_OPENING)
    return outcomes, widths


def test_yaws_are_distinct_grasps_on_the_half_circle():
    assert len(datagen.YAWS) == 6
    np.testing.assert_allclose(np.degrees(datagen.YAWS), [0, 30, 60, 90, 120, 150])


@pytest.mark.parametrize(("ok", "expected"), [
    ((0, 0, 0, 0, 0, 0), (0, 0, grid.MAX_OPENING)),
    ((0, 0, 1, 0, 0, 0), (1, 2, 0.03)),
    ((0, 1, 1, 1, 0, 0), (1, 2, 0.03)),  # middle of the run
    ((0, 1, 1, 0, 0, 0), (1, 1, 0.02)),  # even run: lower middle
    ((1, 0, 0, 0, 1, 1), (1, 5, 0.06)),  # run 4, 5, 0 wraps through 150 deg to 0 deg
    ((1, 1, 0, 0, 0, 1), (1, 0, 0.01)),  # run 5, 0, 1: middle is yaw 0
    ((1, 0, 1, 1, 1, 0), (1, 3, 0.04)),  # longest run wins over an earlier one
    ((1, 1, 0, 1, 1, 0), (1, 0, 0.01)),  # tie: the run that starts first
    ((1, 1, 1, 1, 1, 1), (1, 2, 0.03)),
])
def test_single_label_takes_the_middle_of_the_longest_wrapping_run(ok, expected):
    label, k, width = datagen.single_label(*sweep(*map(bool, ok)))
    assert (label, k) == expected[:2]
    assert width == pytest.approx(expected[2])


def test_base_rotation_approaches_into_the_surface():
    for normal in ([0, 0, 1], [1, 0, 0], [0.3, -0.5, 0.2], [-1, 0, 0]):
        n = np.asarray(normal, float) / np.linalg.norm(normal)
        m = datagen.grasp_base_rotation(n).as_matrix()
        np.testing.assert_allclose(m[:, 2], -n, atol=1e-12)
        np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-12)
        assert np.linalg.det(m) == pytest.approx(1.0)


def test_grasp_points_skip_downward_normals_and_stay_within_the_depth_range():
    rng = np.random.default_rng(0)
    points = rng.uniform(0.05, 0.25, size=(200, 3))
    normals = rng.normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals[:100, 2] = -np.abs(normals[:100, 2]) - 0.2  # clearly facing down
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    cloud = PointCloud(points, normals)
    pos, quats = datagen.sample_grasp_points(cloud, np.random.default_rng(1), 300)
    approach = Rotation.from_quat(quats).apply([0, 0, 1])
    # Each grasp lies on the line point + depth * normal of a usable point.
    usable = np.flatnonzero(normals[:, 2] > datagen.NORMAL_Z_MIN)
    for p, a in zip(pos, approach, strict=True):
        d = (points[usable] - p) + np.outer((p - points[usable]) @ -a, -a)
        i = usable[np.argmin(np.linalg.norm(d, axis=1))]
        np.testing.assert_allclose(-a, normals[i], atol=1e-9)
        depth = (p - points[i]) @ normals[i]
        assert datagen.DEPTH_RANGE[0] <= depth <= datagen.DEPTH_RANGE[1]
    with pytest.raises(ValueError, match="usable normal"):
        datagen.sample_grasp_points(PointCloud(points[:100], normals[:100]), rng, 1)


BOX = (0.10, 0.03, 0.05)  # m: long side along world x, 3 cm across world y


@pytest.fixture
def lone_box(box_obj):
    world = World()
    spec = SceneSpec("packed", "test", 0, 1, (SceneObject(
        "box", str(box_obj("box", BOX)), 1.0,
        (0.15, 0.15, grid.TABLE_HEIGHT + BOX[2] / 2 + 0.0005), (0.0, 0.0, 0.0, 1.0)),))
    scene = datagen.prepare_scene(world, spec)
    yield scene
    scene.release()
    world.close()


def test_top_grasp_across_the_box_succeeds_and_along_it_fails(lone_box):
    top = grid.TABLE_HEIGHT + BOX[2]
    # Fingertips 2 cm below the top face: the TCP is finger depth above them.
    position = np.array([0.15, 0.15, top - 0.02 + grid.FINGER_DEPTH])
    base = datagen.grasp_base_rotation(np.array([0.0, 0.0, 1.0]))
    # At yaw 0 the fingers close along world y, across the 3 cm side.
    np.testing.assert_allclose(abs(base.apply([0, 1, 0]) @ [0, 1, 0]), 1.0, atol=1e-12)
    result = datagen.label_grasp_point(lone_box, position, base)
    assert result.outcomes[0] == Outcome.SUCCESS
    assert result.widths[0] == pytest.approx(BOX[1], abs=0.004)
    # At yaw 90 deg they would have to close along the 10 cm side: wider than 8 cm.
    assert result.outcomes[3] != Outcome.SUCCESS
    assert result.widths[3] == grid.MAX_OPENING
    label, k, width = datagen.single_label(result.outcomes, result.widths)
    assert label == 1 and result.outcomes[k] == Outcome.SUCCESS
    assert width == result.widths[k]
    # Trials restart from the snapshot: the same sweep again gives the same answer.
    again = datagen.label_grasp_point(lone_box, position, base)
    np.testing.assert_array_equal(again.outcomes, result.outcomes)
    np.testing.assert_array_equal(again.widths, result.widths)


def test_grasp_in_free_space_slips_and_one_inside_the_box_collides(lone_box):
    base = datagen.grasp_base_rotation(np.array([0.0, 0.0, 1.0]))
    empty = datagen.label_grasp_point(lone_box, np.array([0.05, 0.05, 0.12]), base)
    assert set(empty.outcomes) == {Outcome.SLIPPED_OR_EMPTY}
    inside = datagen.label_grasp_point(lone_box, np.array([0.15, 0.15, 0.02]), base)
    assert set(inside.outcomes) == {Outcome.COLLISION_PREGRASP}
