"""The hand's geometry and grasp execution (real PyBullet)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgiga_proto import grid
from vgiga_sim.gripper import (
    FINGER_DEPTH,
    MAX_OPENING,
    TCP_Z,
    Gripper,
    Outcome,
)
from vgiga_sim.objects import ObjectModel, primitives_dir
from vgiga_sim.transform import Transform
from vgiga_sim.world import World

pytestmark = pytest.mark.quick

TOP_DOWN = Rotation.from_euler("x", np.pi)  # grasp z = world -z, grasp y = world -y
BOX = "box_03"


def _box_half_extents(name: str) -> np.ndarray:
    text = (primitives_dir() / f"{name}.obj").read_text()
    v = np.array([[float(x) for x in line.split()[1:4]]
                  for line in text.splitlines() if line.startswith("v ")])
    return (v.max(axis=0) - v.min(axis=0)) / 2


def _static_box(world: World, half: list[float], centre: list[float]) -> int:
    c = world.client
    col = c.createCollisionShape(c.GEOM_BOX, halfExtents=half)
    return c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, basePosition=centre)


@pytest.fixture()
def box_world():
    """One box standing on the table at (0.15, 0.15), a gripper, a saved state."""
    world = World(0)
    half = _box_half_extents(BOX)
    world.add_object(ObjectModel(BOX, f"primitives:{BOX}.obj"), 1.0,
                     Transform.from_translation([0.15, 0.15, grid.TABLE_HEIGHT + half[2]]))
    world.wait_for_objects_to_rest()
    gripper = Gripper(world)
    yield world, gripper, half
    world.close()


def test_sim_tcp_is_finger_depth_behind_the_fingertips() -> None:
    """The TCP comes from the link geometry: joints at 0.0584 m, fingertips 0.0538 m
    further (pybullet_data's Franka finger), TCP = tips - finger depth (simulation.md).
    Contacts start ~1.5 mm early (Bullet's convex margin and contact threshold), so the
    probes sit 3 mm away or 1 mm inside."""
    assert abs(TCP_Z - (0.0584 + 0.0538 - FINGER_DEPTH)) < 2e-4
    with World(0) as world:
        gripper = Gripper(world)
        tcp_z = 0.2
        for gap, touching in ((0.003, False), (-0.001, True)):
            # Fingertips against the table: TCP finger depth above it, +- 1 mm.
            pose = Transform(TOP_DOWN, np.array([0.15, 0.15, grid.TABLE_HEIGHT
                                                 + FINGER_DEPTH + gap]))
            assert gripper.collides_at(pose) is touching
        for gap, touching in ((0.003, False), (-0.001, True)):
            # A probe between the fingers, its face at grasp y = -width/2 (world +y).
            probe = _static_box(world, [0.005, 0.005, 0.005],
                                [0.15, 0.15 + MAX_OPENING / 2 - 0.005 - gap,
                                 tcp_z - FINGER_DEPTH / 2])
            assert gripper.collides_at(Transform(TOP_DOWN, np.array([0.15, 0.15, tcp_z]))) \
                is touching
            world.client.removeBody(probe)
        gripper.park()
        assert gripper.tcp_pose().translation[2] > 4.0
        assert gripper.width() == pytest.approx(MAX_OPENING)


def test_sim_grasp_from_above_on_a_box_succeeds(box_world) -> None:
    world, gripper, half = box_world
    top = grid.TABLE_HEIGHT + 2 * half[2]
    # Fingers close along grasp y = world -y: the measured width is the box's y side.
    pose = Transform(TOP_DOWN, np.array([0.15, 0.15, top + 0.01]))
    out = gripper.execute(pose)
    assert out.success and out.reason is Outcome.SUCCESS
    assert out.width == pytest.approx(2 * half[1], abs=0.003)
    body = next(iter(world.objects))
    assert out.grasped_body == body and out.removed_body is None
    # Not removed: the box was lifted with the hand.
    z = world.client.getBasePositionAndOrientation(body)[0][2]
    assert z > grid.TABLE_HEIGHT + half[2] + 0.05


def test_sim_yaw_changes_the_measured_width(box_world) -> None:
    world, gripper, half = box_world
    state = world.save_state()
    top = grid.TABLE_HEIGHT + 2 * half[2]
    widths = []
    for yaw in (0.0, np.pi / 2):
        world.restore_state(state)
        pose = Transform(TOP_DOWN * Rotation.from_euler("z", yaw),
                         np.array([0.15, 0.15, top + 0.01]))
        out = gripper.execute(pose)
        assert out.success
        widths.append(out.width)
    assert widths[0] == pytest.approx(2 * half[1], abs=0.003)
    assert widths[1] == pytest.approx(2 * half[0], abs=0.003)


def test_sim_restoring_the_state_repeats_a_trial_exactly(box_world) -> None:
    world, gripper, half = box_world
    state = world.save_state()
    pose = Transform(TOP_DOWN * Rotation.from_euler("z", 0.3),
                     np.array([0.152, 0.149, grid.TABLE_HEIGHT + 2 * half[2] + 0.015]))
    outcomes = []
    for _ in range(2):
        world.restore_state(state)
        outcomes.append(gripper.execute(pose))
    assert outcomes[0] == outcomes[1]


def test_sim_grasp_driven_into_the_table_collides(box_world) -> None:
    _, gripper, _ = box_world
    # Pre-grasp free (tips 1 cm above the table), the approach runs into it.
    into = Transform(TOP_DOWN, np.array([0.05, 0.05, grid.TABLE_HEIGHT + 0.01]))
    assert gripper.execute(into).reason is Outcome.COLLISION_APPROACH
    # The whole pre-grasp pose is already below the table top.
    below = Transform(TOP_DOWN, np.array([0.05, 0.05, grid.TABLE_HEIGHT - 0.05]))
    out = gripper.execute(below)
    assert out.reason is Outcome.COLLISION_PREGRASP and not out.success
    assert out.width == MAX_OPENING


def test_sim_grasp_on_empty_space_fails_as_empty(box_world) -> None:
    _, gripper, _ = box_world
    out = gripper.execute(Transform(TOP_DOWN, np.array([0.06, 0.24, 0.15])))
    assert out.reason is Outcome.SLIPPED_OR_EMPTY and not out.success
    assert out.width == MAX_OPENING and out.grasped_body is None


def test_sim_allow_contact_closes_where_the_approach_stopped(box_world) -> None:
    world, gripper, half = box_world
    state = world.save_state()
    top = grid.TABLE_HEIGHT + 2 * half[2]
    # Aimed 2 cm too deep: the palm meets the box top on the way in.
    deep = Transform(TOP_DOWN, np.array([0.15, 0.15, top - 0.02]))
    assert gripper.execute(deep).reason is Outcome.COLLISION_APPROACH
    world.restore_state(state)
    out = gripper.execute(deep, allow_contact=True)
    assert out.success, out


def test_sim_remove_deletes_the_grasped_object(box_world) -> None:
    world, gripper, half = box_world
    body = next(iter(world.objects))
    pose = Transform(TOP_DOWN, np.array([0.15, 0.15, grid.TABLE_HEIGHT + 2 * half[2] + 0.01]))
    out = gripper.execute(pose, remove=True)
    assert out.success and out.removed_body == body
    assert world.num_objects == 0


def test_sim_remove_settles_and_cleans_up_after_a_failed_trial(box_world) -> None:
    world, gripper, half = box_world
    model = next(iter(world.objects.values())).model
    stray = world.add_object(model, 1.0, Transform.from_translation(
        [0.33, 0.15, grid.TABLE_HEIGHT + half[2]]))
    out = gripper.execute(Transform(TOP_DOWN, np.array([0.06, 0.24, 0.15])), remove=True)
    assert out.reason is Outcome.SLIPPED_OR_EMPTY and out.removed_body is None
    assert stray.body not in world.objects and world.num_objects == 1


def test_sim_side_grasp_lifts_straight_up(box_world) -> None:
    """Approach along world +x (90 degrees from top-down): retreat goes up, not back."""
    world, gripper, half = box_world
    # Columns = grasp x, y, z in the world: z along +x, fingers closing along world y.
    rot = Rotation.from_matrix(np.column_stack([[0, 0, 1], [0, -1, 0], [1, 0, 0]]))
    centre_z = grid.TABLE_HEIGHT + half[2] + 0.01
    pose = Transform(rot, np.array([0.15 - half[0] - 0.01, 0.15, centre_z]))
    out = gripper.execute(pose)
    assert out.success, out
    body = next(iter(world.objects))
    x, _, z = world.client.getBasePositionAndOrientation(body)[0]
    assert z > grid.TABLE_HEIGHT + half[2] + 0.05
    assert abs(x - 0.15) < 0.02  # lifted, not pulled back along the approach


def test_sim_gripper_survives_a_world_reset(box_world) -> None:
    world, gripper, _ = box_world
    world.reset(1)
    out = gripper.execute(Transform(TOP_DOWN, np.array([0.15, 0.15, 0.15])))
    assert out.reason is Outcome.SLIPPED_OR_EMPTY


def test_sim_nearest_object_names_the_aimed_object_and_changes_no_trial() -> None:
    """Two identical worlds of two boxes: in one the harness asks which object a grasp is
    aimed at (as the benchmark does before each grasp); both trials end the same, to the
    last bit of every pose."""
    half = _box_half_extents(BOX)
    poses, outcomes = [], []
    pose = Transform(TOP_DOWN * Rotation.from_euler("z", 0.3),
                     np.array([0.152, 0.149, grid.TABLE_HEIGHT + 2 * half[2] + 0.015]))
    for ask in (False, True):
        with World(0) as world:
            for name, xy in ((BOX, (0.15, 0.15)), ("box_05", (0.06, 0.22))):
                h = _box_half_extents(name)
                world.add_object(ObjectModel(name, f"primitives:{name}.obj"), 1.0,
                                 Transform.from_translation([*xy, grid.TABLE_HEIGHT + h[2]]))
            world.wait_for_objects_to_rest()
            gripper = Gripper(world)
            if ask:
                aimed = world.nearest_object(pose.translation)
                assert aimed is not None and aimed.model.name == BOX
                top = grid.TABLE_HEIGHT + 2 * _box_half_extents("box_05")[2]
                near_other = world.nearest_object(np.array([0.06, 0.22, top + 0.01]))
                assert near_other is not None and near_other.model.name == "box_05"
                assert world.nearest_object(np.array([0.28, 0.02, 0.25])) is None
            outcomes.append(gripper.execute(pose, remove=True, allow_contact=True))
            poses.append([world.client.getBasePositionAndOrientation(b)
                          for b in sorted(world.objects)])
    assert outcomes[0] == outcomes[1] and outcomes[0].success
    assert poses[0] == poses[1]
