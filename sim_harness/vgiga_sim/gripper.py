"""A free-floating parallel-jaw hand (the Franka hand meshes of pybullet_data) and grasp
execution as VGN/GIGA do it (docs/simulation.md), made cheap without changing labels.

Grasp frame (`vgiga_proto.grid`): origin at the tool centre point (TCP) between the
finger roots, +z the approach direction, fingers at y = +-width/2 closing along y,
reaching from z = 0 to z = FINGER_DEPTH (0.05 m). A grasp pose is T_world_tcp.

Speed: the pre-grasp check and every 2 mm approach increment are kinematic (teleport the
hand, run collision detection, read contacts): nothing moves before the first contact,
so this finds the same first contact as stepping the constrained hand, at a fraction of
the cost. Physics runs only for closing and lifting. One hand body is created per world
and parked far above the scene between trials; create the `Gripper` before saving a
state that trials restore (restoring needs the same bodies).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from enum import IntEnum
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data

from vgiga_proto import grid
from vgiga_sim.files import atomic_write
from vgiga_sim.objects import cache_dir, mesh_bounds
from vgiga_sim.transform import Transform
from vgiga_sim.world import DT, World

MAX_OPENING = grid.MAX_OPENING  # m
FINGER_DEPTH = grid.FINGER_DEPTH  # m
FINGER_JOINT_Z = 0.0584  # m, finger joints above the hand link origin (Franka hand)
FINGER_EFFORT = 20.0  # N, finger joint effort limit (position-control force)
HAND_MAX_FORCE = 300.0  # N, fixed constraint that moves the hand
PREGRASP_DISTANCE = 0.05  # m back along the grasp z axis
RETREAT_DISTANCE = 0.10  # m
SIDE_GRASP_ANGLE = np.pi / 3  # approach further than this from straight down = side grasp
MOTION_INCREMENT = 0.002  # m per linear-motion step
STEPS_PER_INCREMENT = int(0.02 / DT)  # 4 physics steps per 2 mm (0.1 m/s nominal)
CLOSE_STEPS = int(0.5 / DT)  # 120 steps to close
MIN_GRASP_WIDTH = 0.1 * MAX_OPENING  # m; closed further than this = nothing held
PARK_POSITION = (grid.SIZE / 2, grid.SIZE / 2, 5.0)  # m, beyond every camera's far plane


class Outcome(IntEnum):
    """Why a grasp trial ended as it did; the values are the dataset's `yaw_outcome`."""

    SUCCESS = 0
    COLLISION_PREGRASP = 1  # the open hand touches something at the pre-grasp pose
    COLLISION_APPROACH = 2  # contact while approaching (only with allow_contact=False)
    SLIPPED_OR_EMPTY = 3  # closed and lifted, but holds nothing


@dataclasses.dataclass(frozen=True)
class GraspOutcome:
    """Result of `Gripper.execute`. `width` is the measured opening (m) of a successful
    grasp and MAX_OPENING otherwise. `grasped_body` is the object held at the end
    (the one with the most finger contacts); `removed_body` is it if it was removed."""

    success: bool
    reason: Outcome
    width: float
    grasped_body: int | None = None
    removed_body: int | None = None


def _fingertip_z() -> float:
    """Fingertip height in the finger link frame (the link frame sits at the joint)."""
    return float(mesh_bounds(_mesh_dir() / "finger.obj")[1][2])


def _mesh_dir() -> Path:
    return Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "collision"


# The TCP from the hand's geometry: the fingertips end FINGER_DEPTH in front of it.
TCP_Z = FINGER_JOINT_Z + _fingertip_z() - FINGER_DEPTH  # m along the hand link z
T_LINK_TCP = Transform.from_translation([0.0, 0.0, TCP_Z])

_HAND_URDF = """<?xml version="1.0"?>
<robot name="vgiga_hand">
  <link name="panda_hand">
    <inertial><origin xyz="0 0 0.04"/><mass value="0.81"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.003"/></inertial>
    <visual><geometry><mesh filename="{mesh}/hand.obj"/></geometry></visual>
    <collision><geometry><mesh filename="{mesh}/hand.obj"/></geometry></collision>
  </link>
  <link name="panda_leftfinger">
    <contact><lateral_friction value="1.0"/><spinning_friction value="0.1"/>
      <stiffness value="30000.0"/><damping value="1000.0"/><friction_anchor/></contact>
    <inertial><origin xyz="0 0.01 0.02"/><mass value="0.1"/>
      <inertia ixx="2e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="2e-5"/></inertial>
    <visual><geometry><mesh filename="{mesh}/finger.obj"/></geometry></visual>
    <collision><geometry><mesh filename="{mesh}/finger.obj"/></geometry></collision>
  </link>
  <link name="panda_rightfinger">
    <contact><lateral_friction value="1.0"/><spinning_friction value="0.1"/>
      <stiffness value="30000.0"/><damping value="1000.0"/><friction_anchor/></contact>
    <inertial><origin xyz="0 -0.01 0.02"/><mass value="0.1"/>
      <inertia ixx="2e-5" ixy="0" ixz="0" iyy="2e-5" iyz="0" izz="2e-5"/></inertial>
    <visual><origin rpy="0 0 3.14159265359"/>
      <geometry><mesh filename="{mesh}/finger.obj"/></geometry></visual>
    <collision><origin rpy="0 0 3.14159265359"/>
      <geometry><mesh filename="{mesh}/finger.obj"/></geometry></collision>
  </link>
  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/><child link="panda_leftfinger"/>
    <origin xyz="0 0 {joint_z}"/><axis xyz="0 1 0"/>
    <limit effort="{effort}" lower="0.0" upper="{half}" velocity="0.2"/>
  </joint>
  <joint name="panda_finger_joint2" type="prismatic">
    <parent link="panda_hand"/><child link="panda_rightfinger"/>
    <origin xyz="0 0 {joint_z}"/><axis xyz="0 -1 0"/>
    <limit effort="{effort}" lower="0.0" upper="{half}" velocity="0.2"/>
  </joint>
</robot>
"""


@functools.lru_cache(maxsize=1)
def hand_urdf() -> Path:
    """Path of the hand URDF in the asset cache (`objects.cache_dir()`), written once;
    it names the Franka meshes of the installed pybullet_data by absolute path."""
    text = _HAND_URDF.format(mesh=_mesh_dir(), joint_z=FINGER_JOINT_Z, effort=FINGER_EFFORT,
                             half=MAX_OPENING / 2)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = cache_dir() / f"hand-{digest}.urdf"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, text)
    return path


class Gripper:
    """The hand in `world`: one body, reused across trials and parked between them.

    After `world.reset()` (which deletes every body) the next `execute` loads a new hand;
    states saved before that cannot be restored afterwards (different bodies)."""

    def __init__(self, world: World) -> None:
        self.world = world
        self._generation = -1
        self._spawn()

    def _spawn(self) -> None:
        c = self.world.client
        self.body = c.loadURDF(str(hand_urdf()), PARK_POSITION, [0, 0, 0, 1])
        # PyBullet poses the base at its centre of mass; the TCP is defined on the link.
        pos, orn = c.getDynamicsInfo(self.body, -1)[3:5]
        self._T_tcp_com = T_LINK_TCP.inverse() * Transform.from_pose(pos, orn)
        self.joints = [i for i in range(c.getNumJoints(self.body))
                       if c.getJointInfo(self.body, i)[2] == pybullet.JOINT_PRISMATIC]
        T_world_com = Transform.from_translation(PARK_POSITION) * self._T_tcp_com
        self.constraint = c.createConstraint(
            self.body, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0],
            parentFramePosition=[0, 0, 0], childFramePosition=T_world_com.translation.tolist(),
            childFrameOrientation=T_world_com.quat.tolist())
        c.changeConstraint(self.constraint, maxForce=HAND_MAX_FORCE)
        gear = c.createConstraint(self.body, self.joints[0], self.body, self.joints[1],
                                  pybullet.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0])
        c.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50)
        self._generation = self.world.generation
        self.park()

    def _ensure_spawned(self) -> None:
        if self._generation != self.world.generation:
            self._spawn()

    # -- hand state -------------------------------------------------------------------
    def _teleport(self, T_world_tcp: Transform) -> None:
        T = T_world_tcp * self._T_tcp_com
        c = self.world.client
        c.resetBasePositionAndOrientation(self.body, T.translation.tolist(), T.quat.tolist())
        c.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])

    def _set_target(self, T_world_tcp: Transform) -> None:
        T = T_world_tcp * self._T_tcp_com
        self.world.client.changeConstraint(
            self.constraint, jointChildPivot=T.translation.tolist(),
            jointChildFrameOrientation=T.quat.tolist(), maxForce=HAND_MAX_FORCE)

    def _open_fingers(self) -> None:
        c = self.world.client
        for j in self.joints:
            c.resetJointState(self.body, j, MAX_OPENING / 2, 0.0)
            c.setJointMotorControl2(self.body, j, pybullet.POSITION_CONTROL,
                                    targetPosition=MAX_OPENING / 2, force=FINGER_EFFORT)

    def park(self) -> None:
        """Move the open hand out of the scene (beyond every camera's far plane)."""
        park = Transform.from_translation(PARK_POSITION)
        self._teleport(park)
        self._set_target(park)
        self._open_fingers()

    def tcp_pose(self) -> Transform:
        """Current T_world_tcp of the hand."""
        pos, orn = self.world.client.getBasePositionAndOrientation(self.body)
        return Transform.from_pose(pos, orn) * self._T_tcp_com.inverse()

    def width(self) -> float:
        """Current opening (m): the sum of both finger joint positions."""
        c = self.world.client
        return float(sum(c.getJointState(self.body, j)[0] for j in self.joints))

    def contacts(self) -> list[tuple]:
        """PyBullet contact points of the hand (any link) with anything, as of the last
        step or collision detection."""
        return self.world.client.getContactPoints(bodyA=self.body)

    def collides_at(self, T_world_tcp: Transform) -> bool:
        """Kinematic test: does the open hand at `T_world_tcp` touch anything?"""
        self._teleport(T_world_tcp)
        self.world.client.performCollisionDetection()
        return len(self.contacts()) > 0

    # -- execution --------------------------------------------------------------------
    def execute(self, T_world_tcp: Transform, *, remove: bool = False,
                allow_contact: bool = False) -> GraspOutcome:
        """Execute a grasp at `T_world_tcp` (docs/simulation.md) and return its outcome.

        Pre-grasp 5 cm back along the grasp z; approach in 2 mm increments, stopping at
        the first contact (a failure unless `allow_contact`, as in evaluation); close;
        retreat 10 cm (straight up for side grasps, more than 60 degrees from top-down;
        back along the grasp z otherwise); success = an object touches the hand and the
        opening is > 0.008 m. With `remove` (evaluation) a held object is deleted, and
        after any trial that reached closing the world settles and objects outside the
        workspace are deleted. The hand is parked afterwards; objects may have moved
        (restore a saved state to reuse the scene).
        """
        self._ensure_spawned()
        approach = T_world_tcp.rotation.apply([0.0, 0.0, 1.0])
        pregrasp = T_world_tcp * Transform.from_translation([0, 0, -PREGRASP_DISTANCE])
        if np.arccos(np.clip(np.dot(approach, [0.0, 0.0, -1.0]), -1.0, 1.0)) > SIDE_GRASP_ANGLE:
            retreat = Transform(T_world_tcp.rotation,
                                T_world_tcp.translation + np.array([0.0, 0.0, RETREAT_DISTANCE]))
        else:
            retreat = T_world_tcp * Transform.from_translation([0, 0, -RETREAT_DISTANCE])
        try:
            if self.collides_at(pregrasp):
                return GraspOutcome(False, Outcome.COLLISION_PREGRASP, MAX_OPENING)
            reached = pregrasp
            for pose in _linear_path(pregrasp, T_world_tcp):
                reached = pose
                if self.collides_at(pose):
                    if not allow_contact:
                        return GraspOutcome(False, Outcome.COLLISION_APPROACH, MAX_OPENING)
                    break
            return self._close_and_lift(reached, retreat, remove)
        finally:
            self.park()

    def _close_and_lift(self, start: Transform, retreat: Transform, remove: bool
                        ) -> GraspOutcome:
        outcome = self._close_and_lift_physics(start, retreat)
        if not remove:
            return outcome
        # As in evaluation (simulation.md, step 6): a held object is deleted, and the scene
        # settles after every physical trial, successful or not.
        if outcome.success:
            self.world.remove_object(outcome.grasped_body)
            outcome = dataclasses.replace(outcome, removed_body=outcome.grasped_body)
        self.park()
        self.world.remove_and_wait()
        return outcome

    def _close_and_lift_physics(self, start: Transform, retreat: Transform) -> GraspOutcome:
        w, c = self.world, self.world.client
        self._teleport(start)
        self._set_target(start)
        self._open_fingers()
        for j in self.joints:
            c.setJointMotorControl2(self.body, j, pybullet.POSITION_CONTROL,
                                    targetPosition=0.0, force=FINGER_EFFORT)
        w.step(CLOSE_STEPS)
        # Fingers that closed on nothing (or lost the object) cannot reopen against their
        # motors, so the trial has already failed: skip the rest of the lift.
        if self.width() <= MIN_GRASP_WIDTH:
            return GraspOutcome(False, Outcome.SLIPPED_OR_EMPTY, MAX_OPENING)
        for pose in _linear_path(start, retreat):
            self._set_target(pose)
            w.step(STEPS_PER_INCREMENT)
            if self.width() <= MIN_GRASP_WIDTH:
                return GraspOutcome(False, Outcome.SLIPPED_OR_EMPTY, MAX_OPENING)
        width = self.width()
        held = self._held_object()
        if held is None:
            return GraspOutcome(False, Outcome.SLIPPED_OR_EMPTY, MAX_OPENING)
        return GraspOutcome(True, Outcome.SUCCESS, width, held)

    def _held_object(self) -> int | None:
        # The object with the most contact points, not the first contact's body, which
        # may be the table or a neighbour (docs/simulation.md, 'Grasp execution').
        counts: dict[int, int] = {}
        for contact in self.contacts():
            other = contact[2]
            if other in self.world.objects:
                counts[other] = counts.get(other, 0) + 1
        return max(counts, key=counts.__getitem__) if counts else None


def _linear_path(start: Transform, end: Transform) -> list[Transform]:
    """Poses every 2 mm from `start` (excluded) to `end` (included), orientation of
    `start`; at least one pose, so short moves still reach `end` (docs/simulation.md)."""
    delta = end.translation - start.translation
    n = max(1, int(np.ceil(np.linalg.norm(delta) / MOTION_INCREMENT - 1e-9)))
    return [Transform(start.rotation, start.translation + delta * (i / n))
            for i in range(1, n + 1)]
