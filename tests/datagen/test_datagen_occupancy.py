"""Occupancy labels from meshes: exact on a box, equal to PyBullet's collision geometry on
a multi-part random_urdfs mesh, clear errors on broken meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
import pytest
from scipy.spatial.transform import Rotation

from vgiga_sim import occupancy
from vgiga_sim.scenes import ObjectMesh
from vgiga_sim.transform import Transform
from vgiga_sim.world import Client

pytestmark = pytest.mark.quick

RANDOM_URDF = Path(pybullet_data.getDataPath()) / "random_urdfs" / "000" / "000.obj"


def test_box_occupancy_matches_the_analytic_box(box_obj):
    size = np.array([0.04, 0.02, 0.06])
    pose = Transform(Rotation.from_euler("xyz", [0.3, -0.2, 1.1]), np.array([0.15, 0.1, 0.1]))
    mesh = ObjectMesh(box_obj("b", tuple(size / 2)), np.full(3, 2.0), pose.as_matrix())
    rng = np.random.default_rng(0)
    points, labels = occupancy.sample_occupancy([mesh], 20000, rng)
    assert points.dtype == np.float16 and labels.dtype == bool and points.shape == (20000, 3)
    local = pose.inverse().apply(points.astype(np.float64))
    truth = np.all(np.abs(local) <= size / 2, axis=1)
    np.testing.assert_array_equal(labels, truth)
    assert 0.05 < labels.mean() < 0.6  # the box fills part of its enlarged AABB


def test_multi_part_mesh_labels_match_pybullet_collision_shapes():
    # random_urdfs meshes are unions of overlapping convex parts (not watertight), and
    # PyBullet collides with one convex hull per part: so must the labels.
    client = Client(pybullet.DIRECT)
    try:
        scale = 0.01
        col = client.createCollisionShape(pybullet.GEOM_MESH, fileName=str(RANDOM_URDF),
                                          meshScale=[scale] * 3)
        body = client.createMultiBody(baseMass=0, baseCollisionShapeIndex=col)
        probe = client.createMultiBody(baseMass=0, baseCollisionShapeIndex=(
            client.createCollisionShape(pybullet.GEOM_SPHERE, radius=1e-5)))
        mesh = ObjectMesh(RANDOM_URDF, np.full(3, scale), np.eye(4))
        points, labels = occupancy.sample_occupancy([mesh], 600, np.random.default_rng(3),
                                                    margin=0.0)
        hits = []
        for p in points.astype(np.float64):
            client.resetBasePositionAndOrientation(probe, p.tolist(), [0, 0, 0, 1])
            hits.append(any(c[8] < 0.0 for c in client.getClosestPoints(probe, body, 0.0)))
        hits = np.array(hits)
        assert 50 < labels.sum() < 550
        # Distance (m) of each point outside the nearest part hull (< 0 inside).
        outside = np.min([np.max(points.astype(np.float64) @ eq[:, :3].T + eq[:, 3] * scale,
                                 axis=1) for eq in occupancy.mesh_hulls(str(RANDOM_URDF))],
                         axis=0)
        # PyBullet inflates convex shapes by its collision margin (under 1.5 mm here):
        # disagreements are only points it calls inside within that margin.
        assert not (labels & ~hits).any()
        assert np.all(outside[hits & ~labels] < 1.5e-3)
        assert (hits == labels).mean() > 0.9
    finally:
        client.disconnect()


def test_union_over_objects_and_empty_scene_error(box_obj):
    a = ObjectMesh(box_obj("a", (0.02, 0.02, 0.02)), np.ones(3),
                   Transform.from_translation([0.1, 0.1, 0.1]).as_matrix())
    b = ObjectMesh(box_obj("b", (0.02, 0.02, 0.02)), np.ones(3),
                   Transform.from_translation([0.2, 0.1, 0.1]).as_matrix())
    inside = occupancy.points_inside(np.array([[0.1, 0.1, 0.1], [0.2, 0.1, 0.1],
                                               [0.15, 0.1, 0.1]]), [a, b])
    np.testing.assert_array_equal(inside, [True, True, False])
    with pytest.raises(ValueError, match="without objects"):
        occupancy.sample_occupancy([], 10, np.random.default_rng(0))


@pytest.mark.parametrize(("text", "why"), [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", "no volume"),
    ("v 0 0 0\nv 1 0 zero\n", "line 2"),
    ("v nan nan nan\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n", "non-finite"),
    ("v 0 0 0\nv 1 0 0\nf 1 2 7\n", "vertex 7"),
    ("# nothing\n", "no faces"),
])
def test_broken_meshes_are_reported_with_their_file(tmp_path, text, why):
    path = tmp_path / "broken.obj"
    path.write_text(text)
    with pytest.raises(occupancy.MeshError, match=why) as info:
        occupancy.check_mesh(path)
    assert str(path) in str(info.value)
    with pytest.raises(occupancy.MeshError, match="not found"):
        occupancy.check_mesh(tmp_path / "missing.obj")
