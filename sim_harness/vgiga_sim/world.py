"""The physics world: one PyBullet client per `World`, the table, object bookkeeping,
settling and save/restore (docs/simulation.md, 'Physics world').

Frames and units: `vgiga_proto.grid` (metres, world = task frame, workspace [0, 0.3]^3,
table top at z = 0.05). Every `World` owns its own DIRECT client, so several can live in
one process (e.g. one per thread of a test, or a benchmark beside a generator).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet
import pybullet_data

from vgiga_proto import grid
from vgiga_sim.objects import ObjectModel
from vgiga_sim.transform import Transform

DT = 1.0 / 240.0  # s per physics step
SOLVER_ITERATIONS = 150
GRAVITY = (0.0, 0.0, -9.81)  # m/s^2
TABLE_SCALE = 0.6
REST_BLOCK_STEPS = 60  # settle check every 0.25 s of simulated time
REST_TOLERANCE = 0.01  # ||(v, w)|| below which a body counts as resting


@dataclass
class ObjectInstance:
    """An object body in the world.

    `T_link_com` is the body's inertial (centre-of-mass) frame in its link frame: PyBullet
    reports and resets the base pose at the centre of mass, while scene specs and mesh
    poses use the link frame (simulation.md). `T_link_mesh` places the mesh file in the link
    frame (URDF visual origin; identity for bare meshes).
    """

    body: int
    model: ObjectModel
    scale: float
    T_link_com: Transform
    T_link_mesh: Transform


class Client:
    """A PyBullet connection whose methods need no `physicsClientId` (like pybullet_utils'
    BulletClient, which prints to stdout on connect)."""

    def __init__(self, connection_mode: int) -> None:
        self.id = pybullet.connect(connection_mode)
        if self.id < 0:
            raise RuntimeError("cannot connect to a PyBullet physics server")

    def __getattr__(self, name: str) -> Any:
        attr = getattr(pybullet, name)
        if callable(attr):
            return functools.partial(attr, physicsClientId=self.id)
        return attr

    def disconnect(self) -> None:
        pybullet.disconnect(physicsClientId=self.id)


class World:
    """A PyBullet physics world with the VGN/GIGA parameters and a table.

    `seed` seeds `self.rng` (numpy Generator) that scene generators draw from, so a
    seed fixes the whole scene. Use as a context manager or call `close()`.
    """

    def __init__(self, seed: int = 0, *, gui: bool = False) -> None:
        self._client = Client(pybullet.GUI if gui else pybullet.DIRECT)
        self.gui = gui
        self.objects: dict[int, ObjectInstance] = {}
        # Counts resets, so that helpers holding body ids (a Gripper) notice a reset.
        self.generation = 0
        self.reset(seed)

    # -- life cycle -------------------------------------------------------------------
    @property
    def client(self) -> Client:
        """The PyBullet client of this world (calls go to this world's server only)."""
        return self._client

    @property
    def client_id(self) -> int:
        return self._client.id

    def reset(self, seed: int | None = None) -> None:
        """Empty the world (resetSimulation), re-apply the physics parameters, load the
        table. With `seed`, also reseed `self.rng`. Bodies created by others (e.g. a
        `Gripper`) are gone afterwards; they must be recreated."""
        if seed is not None:
            self.seed = int(seed)
            self.rng = np.random.default_rng(self.seed)
        c = self._client
        c.resetSimulation()
        # Sorted overlapping pairs: without them a trial replayed from a restored state
        # can differ from the first run (pair order changes the solver's result).
        c.setPhysicsEngineParameter(fixedTimeStep=DT, numSolverIterations=SOLVER_ITERATIONS,
                                     deterministicOverlappingPairs=1)
        c.setGravity(*GRAVITY)
        self.sim_time = 0.0
        self.objects = {}
        self.generation += 1
        self.table = c.loadURDF(
            pybullet_data.getDataPath() + "/plane.urdf",
            [grid.SIZE / 2, grid.SIZE / 2, grid.TABLE_HEIGHT],
            globalScaling=TABLE_SCALE,
            useFixedBase=True,
        )

    def close(self) -> None:
        if self._client is not None:
            self._client.disconnect()
            self._client = None  # type: ignore[assignment]

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- stepping ---------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance the simulation by `n` fixed steps of DT seconds."""
        for _ in range(n):
            self._client.stepSimulation()
        self.sim_time += n * DT

    def wait_for_objects_to_rest(self, timeout: float = 2.0, tol: float = REST_TOLERANCE
                                 ) -> bool:
        """Step in blocks of 0.25 s until every object's ||(v, w)|| <= tol or `timeout`
        seconds of simulated time have passed (simulation.md). Returns True if at rest."""
        deadline = self.sim_time + timeout
        while True:
            self.step(REST_BLOCK_STEPS)
            if self.objects_at_rest(tol):
                return True
            if self.sim_time >= deadline:
                return False

    def objects_at_rest(self, tol: float = REST_TOLERANCE) -> bool:
        for body in self.objects:
            lin, ang = self._client.getBaseVelocity(body)
            if np.linalg.norm([*lin, *ang]) > tol:
                return False
        return True

    # -- objects ----------------------------------------------------------------------
    def add_object(self, model: ObjectModel, scale: float, T_world_link: Transform,
                   color: tuple[float, float, float, float] | None = None) -> ObjectInstance:
        """Create a body for `model` at `scale` with its link frame at `T_world_link`."""
        body, T_link_mesh = model.create_body(self._client, scale, color)
        pos, orn = self._client.getDynamicsInfo(body, -1)[3:5]
        T_link_com = Transform.from_pose(pos, orn)
        inst = ObjectInstance(body, model, float(scale), T_link_com, T_link_mesh)
        self.objects[body] = inst
        self.set_object_pose(inst, T_world_link)
        return inst

    def set_object_pose(self, inst: ObjectInstance, T_world_link: Transform) -> None:
        """Teleport an object (link frame) and zero its velocity."""
        T_world_com = T_world_link * inst.T_link_com
        self._client.resetBasePositionAndOrientation(
            inst.body, T_world_com.translation.tolist(), T_world_com.quat.tolist())
        self._client.resetBaseVelocity(inst.body, [0, 0, 0], [0, 0, 0])

    def object_pose(self, inst: ObjectInstance) -> Transform:
        """World pose of the object's link frame (not PyBullet's centre-of-mass pose)."""
        pos, orn = self._client.getBasePositionAndOrientation(inst.body)
        return Transform.from_pose(pos, orn) * inst.T_link_com.inverse()

    def mesh_pose(self, inst: ObjectInstance) -> Transform:
        """World pose of the object's mesh file frame (apply after `model.mesh_scale *
        scale`): what occupancy labelling needs."""
        return self.object_pose(inst) * inst.T_link_mesh

    def remove_object(self, body: int) -> None:
        self._client.removeBody(body)
        del self.objects[body]

    def remove_objects_outside_workspace(self) -> list[int]:
        """Delete every object whose base position leaves the cube [0, 0.3]^3 (simulation.md);
        returns the removed body ids."""
        removed = []
        for body in list(self.objects):
            pos = np.asarray(self._client.getBasePositionAndOrientation(body)[0])
            if np.any(pos < 0.0) or np.any(pos > grid.SIZE):
                self.remove_object(body)
                removed.append(body)
        return removed

    def remove_and_wait(self, timeout: float = 2.0) -> None:
        """Settle, drop objects outside the workspace, repeat until nothing is removed."""
        while True:
            self.wait_for_objects_to_rest(timeout)
            if not self.remove_objects_outside_workspace():
                return

    @property
    def num_objects(self) -> int:
        return len(self.objects)

    def nearest_object(self, point: np.ndarray, within: float = 0.05) -> ObjectInstance | None:
        """The object whose collision geometry is closest to `point` (world frame, m), if
        one is within `within` metres (a point inside an object is at negative distance):
        what a grasp at that point was aimed at. A query shape, no body: the simulation is
        not touched."""
        c = self._client
        probe = c.createCollisionShape(pybullet.GEOM_SPHERE, radius=1e-4)
        try:
            best: tuple[float, ObjectInstance] | None = None
            for body, inst in self.objects.items():
                hits = c.getClosestPoints(bodyA=body, bodyB=-1, distance=within,
                                          collisionShapeB=probe,
                                          collisionShapePositionB=[float(v) for v in point])
                for hit in hits:
                    if best is None or hit[8] < best[0]:
                        best = (hit[8], inst)
        finally:
            c.removeCollisionShape(probe)
        return None if best is None else best[1]

    # -- state ------------------------------------------------------------------------
    def save_state(self) -> int:
        """Snapshot positions, velocities and joint states of every body (in memory).

        Restoring needs the same bodies to exist as when saving: create a `Gripper`
        before saving a state that trials restore. Free it with `remove_state`."""
        return self._client.saveState()

    def restore_state(self, state_id: int) -> None:
        """Return every body to a `save_state` snapshot.

        Bullet's contact warm-starting is not all in the snapshot: a trial replayed after
        different earlier trials may differ in the last digits (measured grasp widths up
        to ~0.05 mm in 900 pile trials, no outcome changed); the same sequence of calls
        always gives the same results."""
        self._client.restoreState(stateId=state_id)

    def remove_state(self, state_id: int) -> None:
        self._client.removeState(state_id)
