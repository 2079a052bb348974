"""Object sets: registry, disjoint splits, sizes, user folders, load errors."""

from __future__ import annotations

import numpy as np
import pytest

from vgiga_sim.objects import (
    ObjectLoadError,
    ObjectModel,
    get_object_set,
    list_object_sets,
    mesh_bounds,
)
from vgiga_sim.scenes import generate_scene
from vgiga_sim.transform import Transform
from vgiga_sim.world import World

pytestmark = pytest.mark.quick

CUBE_OBJ = """v -0.02 -0.02 -0.02
v 0.02 -0.02 -0.02
v 0.02 0.02 -0.02
v -0.02 0.02 -0.02
v -0.02 -0.02 0.02
v 0.02 -0.02 0.02
v 0.02 0.02 0.02
v -0.02 0.02 0.02
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""

URDF = """<robot name="cube"><link name="cube">
  <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0"
    izz="1e-4"/></inertial>
  <visual><origin xyz="0 0 0.01"/><geometry><mesh filename="cube.obj" scale="1.5 1.5 1.5"/>
    </geometry></visual>
  <collision><origin xyz="0 0 0.01"/><geometry><mesh filename="cube.obj"
    scale="1.5 1.5 1.5"/></geometry></collision>
</link></robot>
"""


def _sources(name: str) -> set[str]:
    return {m.source for m in get_object_set(name).models}


@pytest.mark.parametrize("kind", ["pile", "packed"])
def test_sim_train_and_test_splits_are_disjoint(kind: str) -> None:
    train, test = _sources(f"{kind}/train"), _sources(f"{kind}/test")
    assert train and test
    assert not train & test


def test_sim_registry_names_and_unknown_set() -> None:
    names = list_object_sets()
    assert {"pile/train", "pile/test", "packed/train", "packed/test", "boxes",
            "primitives"} <= set(names)
    with pytest.raises(KeyError, match="pile/train"):
        get_object_set("no/such/set")


@pytest.mark.parametrize("name", ["pile/test", "packed/test", "boxes"])
def test_sim_built_in_objects_fit_the_gripper(name: str) -> None:
    """Most objects' shortest horizontal extent fits the 8 cm hand at full scale."""
    smallest_sides = []
    for model in get_object_set(name).models:
        lo, hi = mesh_bounds(model.mesh_file())
        extent = (hi - lo) * model.mesh_scale(model.base_scale)
        smallest_sides.append(np.sort(extent)[:2].max())
    assert np.mean(np.array(smallest_sides) < 0.08) > 0.9


def test_sim_every_registered_set_loads_into_a_world() -> None:
    """Each set's objects become bodies where they were put, of their mesh's size at
    their scale, and leave the world when removed."""
    place = np.array([0.15, 0.15, 0.15])
    with World() as world:
        for name in list_object_sets():
            for model in get_object_set(name).models[:3]:
                inst = world.add_object(model, model.base_scale,
                                        Transform.from_translation(place))
                assert world.num_objects == 1 and world.objects[inst.body] is inst
                np.testing.assert_allclose(world.object_pose(inst).translation, place,
                                           atol=1e-6, err_msg=model.name)
                lo, hi = mesh_bounds(model.mesh_file())
                size = (hi - lo) * model.mesh_scale(model.base_scale)
                aabb = np.asarray(world.client.getAABB(inst.body))
                if inst.T_link_mesh.quat.tolist() not in ([0, 0, 0, 1], [0, 0, 0, -1]):
                    size = np.full(3, np.linalg.norm(size))  # a turned mesh: its diagonal
                    assert np.all(aabb[1] - aabb[0] <= size + 0.01), model.name
                else:  # PyBullet's bounding box adds its 2 mm collision margin each side
                    np.testing.assert_allclose(aabb[1] - aabb[0], size + 0.004, atol=0.002,
                                               err_msg=model.name)
                world.remove_object(inst.body)
                assert world.num_objects == 0


def test_sim_a_user_folder_of_meshes_is_an_object_set(tmp_path) -> None:
    (tmp_path / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "cube_b.obj").write_text(CUBE_OBJ)
    objects = get_object_set(str(tmp_path))
    assert [m.name for m in objects.models] == ["cube", "cube_b"]
    with World() as world:
        spec = generate_scene(world, "packed", 2, 0, str(tmp_path))
        assert spec.object_set == str(tmp_path)
        assert len(spec.objects) >= 1


def test_sim_a_user_folder_of_urdfs_takes_the_urdfs(tmp_path) -> None:
    """URDFs (also one folder down, like pybullet_data's random_urdfs) win over the
    meshes they use."""
    (tmp_path / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "cube.urdf").write_text(URDF)
    (tmp_path / "nested").mkdir()
    (tmp_path / "nested" / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "nested" / "other.urdf").write_text(URDF)
    objects = get_object_set(str(tmp_path))
    assert [m.name for m in objects.models] == ["cube", "nested/other"]
    urdf = objects.models[0]
    assert urdf.is_urdf and urdf.mesh_file() == (tmp_path / "cube.obj").resolve()
    np.testing.assert_allclose(urdf.mesh_scale(2.0), [3.0, 3.0, 3.0])
    with World() as world:
        spec = generate_scene(world, "pile", 3, 0, str(tmp_path))
        assert len(spec.objects) >= 1


def test_sim_a_broken_mesh_is_named_in_the_error(tmp_path) -> None:
    bad = tmp_path / "broken.obj"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(ObjectLoadError, match=r"broken\.obj"):
        get_object_set(str(tmp_path))
    missing = ObjectModel("ghost", str(tmp_path / "ghost.obj"))
    with World() as world, pytest.raises(ObjectLoadError, match=r"ghost\.obj"):
        world.add_object(missing, 1.0, Transform.identity())


def test_sim_an_empty_folder_is_an_error(tmp_path) -> None:
    with pytest.raises(ObjectLoadError, match=r"no \.urdf or \.obj"):
        get_object_set(str(tmp_path))
