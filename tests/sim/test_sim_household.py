"""Household object sets in real PyBullet: split, hand fit, upright poses, mass, V-HACD,
scenes; and the procedural "blocks" sets still make the scenes they made before."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from vgiga_proto import grid
from vgiga_sim import household
from vgiga_sim.objects import get_object_set, mesh_bounds
from vgiga_sim.scenes import SceneSpec, build_scene, generate_scene
from vgiga_sim.transform import Transform
from vgiga_sim.world import World

DATA = Path(__file__).parent / "data"
KINDS = ("pile", "packed")


def _set(kind: str, split: str):
    return get_object_set(f"household/{kind}/{split}")


@pytest.mark.parametrize("kind", KINDS)
def test_sim_household_sets_load_with_parts_mass_and_friction(kind: str) -> None:
    for split in household.SPLITS:
        models = _set(kind, split).models
        assert models, f"household/{kind}/{split} is empty"
        for m in models:
            assert m.source.startswith("household:") and m.collision is not None
            assert m.mesh_file().is_file() and m.path.is_file()
            assert m.density and m.volume and m.volume > 0
            assert m.friction == household.HOUSEHOLD_FRICTION


def test_sim_household_split_is_disjoint_by_object_and_category() -> None:
    names, categories = {}, {}
    for split in household.SPLITS:
        items = household.items(split, packed=False)
        names[split] = {i.name for i in items}
        categories[split] = {i.category for i in items}
    for a, b in (("train", "validation"), ("train", "test"), ("validation", "test")):
        assert not names[a] & names[b], (a, b)
        assert not categories[a] & categories[b], (a, b)
    # every packed set is a subset of the pile set of its split
    for split in household.SPLITS:
        assert {m.name for m in _set("packed", split).models} <= {
            m.name for m in _set("pile", split).models}


@pytest.mark.parametrize("item", household.CATALOGUE, ids=lambda i: i.name)
def test_sim_household_objects_fit_the_hand(item: household.HouseholdItem) -> None:
    """At scene scale 1, the narrowest side (any pose) and, for packed items, the narrowest
    horizontal side standing up fit 1 cm inside the 8 cm opening; nothing leaves the
    workspace's size."""
    model = household.model(item)
    lo, hi = mesh_bounds(model.path)
    extents = hi - lo
    obb = trimesh.load(str(model.path), force="mesh").bounding_box_oriented
    assert min(obb.primitive.extents) <= household.HAND_FIT + 1e-6
    if item.packed:
        assert min(extents[:2]) <= household.HAND_FIT + 1e-6
    assert max(extents) <= 0.16


@pytest.mark.parametrize("item", [i for i in household.CATALOGUE if i.packed],
                         ids=lambda i: i.name)
def test_sim_packed_household_objects_stand_upright_after_settling(
        item: household.HouseholdItem) -> None:
    model = household.model(item)
    with World(0) as world:
        for yaw in (0.0, 2.0):
            world.reset(0)
            pose = Transform(Rotation.from_euler("z", yaw), np.array([0.15, 0.15, 0.2]))
            inst = world.add_object(model, 0.8, pose)
            lowest = world.client.getAABB(inst.body)[0][2]
            lift = np.array([0.0, 0.0, grid.TABLE_HEIGHT + 0.002 - lowest])
            pose = Transform(pose.rotation, pose.translation + lift)
            world.set_object_pose(inst, pose)
            assert world.wait_for_objects_to_rest(3.0)
            tilt = np.degrees(np.arccos(np.clip(
                world.object_pose(inst).rotation.as_matrix()[2, 2], -1, 1)))
            assert tilt < 5.0, f"{item.name} tilted {tilt:.1f} degrees"


def test_sim_household_masses_follow_volume() -> None:
    """PyBullet's body mass is density x volume x scale^3, the volume being that of the
    collision parts (trimesh's hull volume here, not the code under test)."""
    with World(0) as world:
        for item in household.CATALOGUE:
            model = household.model(item)
            mesh = trimesh.load(str(model.mesh_file()), force="mesh", process=False)
            # concave: V-HACD parts, which share no vertex; convex: one hull of the mesh
            geoms = mesh.split(only_watertight=False) if item.concave else [mesh]
            volume = sum(g.convex_hull.volume for g in geoms)
            for scale in (0.7, 1.0):
                inst = world.add_object(model, scale, Transform.identity())
                mass, friction = world.client.getDynamicsInfo(inst.body, -1)[:2]
                assert mass == pytest.approx(item.density * volume * scale ** 3, rel=0.02)
                assert friction == pytest.approx(household.HOUSEHOLD_FRICTION)
                world.remove_object(inst.body)


def test_sim_concave_mug_has_several_vhacd_parts() -> None:
    mug = household.get_item("mug")
    assert household.meta(mug)["parts"] > 1
    with World(0) as world:
        inst = world.add_object(household.model(mug), 1.0, Transform.identity())
        shapes = world.client.getCollisionShapeData(inst.body, -1)
        assert len(shapes) > 1  # a compound of convex parts, not one hull


@pytest.mark.parametrize("kind", KINDS)
def test_sim_household_scene_builds_and_rebuilds_from_its_spec(kind: str, tmp_path) -> None:
    with World(0) as world:
        spec = generate_scene(world, kind, 5, 11, "household/train")
        assert spec.object_set == f"household/{kind}/train"
        assert len(spec.objects) >= 3
        assert all(o.source.startswith("household:") for o in spec.objects)
        masses = sorted(world.client.getDynamicsInfo(b, -1)[0] for b in world.objects)
        spec.save(tmp_path / "scene.json")
        build_scene(world, SceneSpec.load(tmp_path / "scene.json"))
        # the rebuilt bodies keep their mass (volume x density), not the blocks' 0.1 kg
        assert sorted(world.client.getDynamicsInfo(b, -1)[0] for b in world.objects) == (
            pytest.approx(masses))
        assert len({round(m, 6) for m in masses}) > 1 or len(masses) == 1


def test_sim_benchmark_default_is_household_test_set() -> None:
    with World(0) as world:
        for kind in KINDS:
            assert generate_scene(world, kind, 3, 0).object_set == f"household/{kind}/test"


@pytest.mark.parametrize("kind", KINDS)
def test_sim_blocks_set_reproduces_the_procedural_scene(kind: str) -> None:
    """`--objects blocks` gives, for seed 7, the scene the procedural test sets gave before
    the household sets existed (spec recorded with that code), mass 0.1 kg, friction 1."""
    recorded = json.loads((DATA / "blocks_scenes_seed7.json").read_text())[kind]
    with World(0) as world:
        spec = json.loads(generate_scene(world, kind, 5, 7, "blocks").to_json())
        for inst in world.objects.values():
            mass, friction = world.client.getDynamicsInfo(inst.body, -1)[:2]
            assert (mass, friction) == (pytest.approx(0.1), pytest.approx(1.0))
    assert {k: v for k, v in spec.items() if k != "objects"} == {
        k: v for k, v in recorded.items() if k != "objects"}
    assert len(spec["objects"]) == len(recorded["objects"])
    for got, want in zip(spec["objects"], recorded["objects"], strict=True):
        assert (got["name"], got["source"]) == (want["name"], want["source"])
        np.testing.assert_allclose([got["scale"], *got["position"], *got["orientation"]],
                                   [want["scale"], *want["position"], *want["orientation"]],
                                   atol=1e-9)


def test_sim_committed_object_manifest_matches_the_built_sets() -> None:
    """docs/objects/household.manifest.json (sources, versions, hashes, licences, values) is
    what the installed packages build today."""
    committed = json.loads((Path(__file__).parents[2] / "docs" / "objects"
                            / "household.manifest.json").read_text())
    built = household.catalogue_manifest()
    assert {k: v for k, v in committed.items() if k != "objects"} == {
        k: v for k, v in built.items() if k != "objects"}
    assert len(committed["objects"]) == len(built["objects"])
    for want, got in zip(committed["objects"], built["objects"], strict=True):
        exact = {k: v for k, v in want.items() if not isinstance(v, float | list)}
        assert exact == {k: got[k] for k in exact}
        assert got["volume_m3"] == pytest.approx(want["volume_m3"], rel=0.01)
