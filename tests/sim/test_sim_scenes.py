"""World, scenes and scene specs: seeding, save/restore, workspace cleanup."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from vgiga_proto import grid
from vgiga_sim.camera import eval_side_view
from vgiga_sim.objects import get_object_set
from vgiga_sim.scenes import (
    SceneSpec,
    build_scene,
    generate_scene,
    get_scene_kind,
    list_scene_kinds,
    object_meshes,
)
from vgiga_sim.transform import Transform
from vgiga_sim.tsdf import observe
from vgiga_sim.world import World


def _scene_and_grid(kind: str, seed: int) -> tuple[SceneSpec, np.ndarray]:
    with World() as world:
        spec = generate_scene(world, kind, 5, seed)
        (volume,), _ = observe(world.client, [eval_side_view()], noise="dex",
                               rng=np.random.default_rng(seed))
        return spec, volume.get_grid()


@pytest.mark.parametrize("kind", ["pile", "packed"])
def test_sim_same_seed_same_spec_and_tsdf(kind: str) -> None:
    spec_a, grid_a = _scene_and_grid(kind, 11)
    spec_b, grid_b = _scene_and_grid(kind, 11)
    assert spec_a == spec_b
    assert spec_a.to_json() == spec_b.to_json()
    np.testing.assert_array_equal(grid_a, grid_b)
    spec_c, grid_c = _scene_and_grid(kind, 12)
    assert spec_c != spec_a and not np.array_equal(grid_c, grid_a)


@pytest.mark.parametrize("kind", sorted(list_scene_kinds()))
def test_sim_every_scene_kind_stays_inside_the_workspace(kind: str) -> None:
    with World() as world:
        for seed in range(3):
            spec = generate_scene(world, kind, 6, seed)
            assert 1 <= len(spec.objects) <= 6
            assert spec.object_set == get_scene_kind(kind).default_test_set
            assert world.objects_at_rest(0.05)
            for inst in world.objects.values():
                pos = np.asarray(world.client.getBasePositionAndOrientation(inst.body)[0])
                assert np.all(pos >= 0.0) and np.all(pos <= grid.SIZE)
                assert pos[2] > grid.TABLE_HEIGHT  # on, not under, the table


def test_sim_spec_json_round_trip_rebuilds_the_identical_scene(tmp_path) -> None:
    with World() as world:
        spec = generate_scene(world, "pile", 4, 5)
        (before,), _ = observe(world.client, [eval_side_view()])
        path = tmp_path / "scene.json"
        spec.save(path)
        loaded = SceneSpec.load(path)
        assert loaded == spec
        with World(99) as other:
            build_scene(other, loaded)
            (after,), _ = observe(other.client, [eval_side_view()])
    np.testing.assert_allclose(after.get_grid(), before.get_grid(), atol=1e-5)


def test_sim_spec_rejects_unknown_keys_and_versions() -> None:
    spec = SceneSpec("pile", "pile/test", 0, 1)
    d = json.loads(spec.to_json())
    with pytest.raises(ValueError, match="unknown scene spec keys"):
        SceneSpec.from_json(json.dumps({**d, "colour": 1}))
    with pytest.raises(ValueError, match="version"):
        SceneSpec.from_json(json.dumps({**d, "version": 99}))
    with pytest.raises(ValueError, match="missing"):
        SceneSpec.from_json(json.dumps({k: v for k, v in d.items() if k != "seed"}))
    obj = {"name": "a", "source": "b.obj", "scale": 1.0, "position": [0, 0, 0],
           "orientation": [0, 0, 0, 1], "mass": 2}
    with pytest.raises(ValueError, match="object keys"):
        SceneSpec.from_json(json.dumps({**d, "objects": [obj]}))


def test_sim_unknown_kind_lists_the_known_ones() -> None:
    with World() as world, pytest.raises(KeyError, match="packed, pile"):
        generate_scene(world, "heap", 3, 0)


def test_sim_save_restore_round_trips_the_full_state() -> None:
    with World() as world:
        generate_scene(world, "pile", 4, 2)
        bodies = list(world.objects)
        c = world.client

        def snapshot() -> list:
            return [(c.getBasePositionAndOrientation(b), c.getBaseVelocity(b)) for b in bodies]

        state = world.save_state()
        before = snapshot()
        c.applyExternalForce(bodies[0], -1, [0, 0, 50.0], [0.15, 0.15, 0.1], c.WORLD_FRAME)
        world.step(30)
        assert snapshot() != before
        world.restore_state(state)
        assert snapshot() == before


def test_sim_objects_outside_the_workspace_are_removed() -> None:
    with World() as world:
        model = get_object_set("boxes").models[0]
        inside = world.add_object(model, 1.0, Transform.from_translation([0.15, 0.15, 0.1]))
        outside = world.add_object(model, 1.0, Transform.from_translation([0.35, 0.15, 0.1]))
        assert world.remove_objects_outside_workspace() == [outside.body]
        assert list(world.objects) == [inside.body]


def test_sim_several_worlds_live_in_one_process() -> None:
    with World() as a, World() as b:
        assert a.client_id != b.client_id
        generate_scene(a, "packed", 3, 0)
        assert b.num_objects == 0 and b.client.getNumBodies() == 1  # just the table


def test_sim_object_meshes_match_the_simulated_bodies() -> None:
    """Mesh file, scale and pose given for occupancy labelling put each mesh where
    PyBullet has the body: every convex-hull vertex of the placed mesh lies on the
    body's collision surface (bodies are simulated as the hulls of their meshes)."""
    with World() as world:
        generate_scene(world, "pile", 5, 4)
        meshes = object_meshes(world)
        assert len(meshes) == world.num_objects
        c = world.client
        probe = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=c.createCollisionShape(
            c.GEOM_SPHERE, radius=0.0005), basePosition=[0, 0, -1])
        for mesh, inst in zip(meshes, world.objects.values(), strict=True):
            hull = trimesh.load(mesh.mesh_file, force="mesh").convex_hull.vertices
            verts = (hull * mesh.scale) @ mesh.pose[:3, :3].T + mesh.pose[:3, 3]
            for v in verts[:: max(1, len(verts) // 12)]:
                c.resetBasePositionAndOrientation(probe, v.tolist(), [0, 0, 0, 1])
                closest = c.getClosestPoints(probe, inst.body, 0.01)
                assert closest, f"no body surface within 1 cm of hull vertex {v}"
                assert min(p[8] for p in closest) < 0.0015


def test_sim_packed_objects_stand_upright() -> None:
    tilts = []
    with World() as world:
        for seed in range(3):
            spec = generate_scene(world, "packed", 5, seed)
            for obj in spec.objects:
                z_axis = obj.pose.rotation.apply([0.0, 0.0, 1.0])
                tilts.append(np.degrees(np.arccos(np.clip(z_axis[2], -1.0, 1.0))))
    assert np.mean(np.array(tilts) < 10.0) >= 0.8, tilts
