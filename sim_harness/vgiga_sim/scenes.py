"""Clutter scenes as data: `SceneSpec` (JSON) and the scene-kind registry (`pile`,
`packed`; docs/simulation.md, 'Scenes').

A generator drops or places objects with physics and returns the spec of the settled
result: each object's model source, scale and final link-frame pose in the world frame
(metres, quaternion x, y, z, w). `build_scene(world, spec)` rebuilds the identical scene
from the spec without physics, so a spec file is all one needs to reproduce a scene.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pybullet
from scipy.spatial.transform import Rotation

from vgiga_proto import grid
from vgiga_sim.files import atomic_write
from vgiga_sim.objects import (
    ObjectModel,
    ObjectSet,
    get_object_set,
    model_for_source,
    object_color,
)
from vgiga_sim.transform import Transform
from vgiga_sim.world import ObjectInstance, World

SPEC_VERSION = 1


@dataclass(frozen=True)
class SceneObject:
    """One object of a scene: model `source` (asset reference) at `scale`, link frame at
    `position` (m) / `orientation` (x, y, z, w) in the world frame."""

    name: str
    source: str
    scale: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]

    @property
    def pose(self) -> Transform:
        return Transform.from_pose(self.position, self.orientation)

    @property
    def model(self) -> ObjectModel:
        return model_for_source(self.name, self.source)


@dataclass(frozen=True)
class SceneSpec:
    """Everything needed to rebuild a scene. `requested` is the object count asked for;
    `objects` are those left after settling (piles may lose some, docs/simulation.md)."""

    kind: str
    object_set: str
    seed: int
    requested: int
    objects: tuple[SceneObject, ...] = field(default_factory=tuple)
    version: int = SPEC_VERSION

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    @classmethod
    def from_json(cls, text: str) -> SceneSpec:
        """Parse a spec; unknown or missing keys and other versions are errors."""
        d = json.loads(text)
        if d.get("version") != SPEC_VERSION:
            raise ValueError(f"scene spec version {d.get('version')!r}; this code reads "
                             f"version {SPEC_VERSION}")
        _check_keys("scene spec", d, {"kind", "object_set", "seed", "requested", "objects",
                                      "version"})
        objs = []
        for o in d["objects"]:
            _check_keys("scene spec object", o, {"name", "source", "scale", "position",
                                                 "orientation"})
            objs.append(SceneObject(o["name"], o["source"], float(o["scale"]),
                                    tuple(o["position"]), tuple(o["orientation"])))
        return cls(d["kind"], d["object_set"], int(d["seed"]), int(d["requested"]),
                   tuple(objs))

    def save(self, path: str | Path) -> None:
        """Write as JSON (temporary name, then rename)."""
        atomic_write(Path(path), self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> SceneSpec:
        return cls.from_json(Path(path).read_text())


def _check_keys(what: str, d: dict, keys: set[str]) -> None:
    if set(d) - keys:
        raise ValueError(f"unknown {what} keys {sorted(set(d) - keys)}")
    if keys - set(d):
        raise ValueError(f"{what} is missing {sorted(keys - set(d))}")


@dataclass(frozen=True)
class ObjectMesh:
    """An object's mesh in the world: vertices_world = pose.apply(scale * vertices_file)."""

    mesh_file: Path
    scale: np.ndarray  # (3,) per-axis factor on the file's vertices
    pose: np.ndarray  # (4, 4) T_world_mesh


def object_meshes(world: World) -> list[ObjectMesh]:
    """Mesh file, scale and world pose of every object now in `world` (for occupancy
    labelling; the table is not included)."""
    return [ObjectMesh(inst.model.mesh_file(), inst.model.mesh_scale(inst.scale),
                       world.mesh_pose(inst).as_matrix())
            for inst in world.objects.values()]


def scene_spec_of(world: World, kind: str, object_set: str, seed: int, requested: int
                  ) -> SceneSpec:
    objs = []
    for inst in world.objects.values():
        T = world.object_pose(inst)
        objs.append(SceneObject(inst.model.name, inst.model.source, inst.scale,
                                tuple(T.translation.tolist()), tuple(T.quat.tolist())))
    return SceneSpec(kind, object_set, seed, requested, tuple(objs))


def build_scene(world: World, spec: SceneSpec) -> list[ObjectInstance]:
    """Reset `world` (seeded with spec.seed) and place the spec's objects at rest."""
    world.reset(spec.seed)
    return [world.add_object(o.model, o.scale, o.pose, object_color(o.name))
            for o in spec.objects]


# -- scene kinds ---------------------------------------------------------------------
@dataclass(frozen=True)
class SceneKind:
    """A registered scene recipe. `populate(world, object_set, count)` adds and settles
    objects in a freshly reset world, drawing every random number from `world.rng`.

    `aliases` are set names that mean this kind's own set: `blocks` (the procedural test
    set), `blocks/train`, `household` (= `household/test`), `household/train`,
    `household/validation`. Specs and summaries record the set they resolve to."""

    name: str
    populate: Callable[[World, ObjectSet, int], None]
    default_train_set: str
    default_test_set: str
    aliases: dict[str, str] = field(default_factory=dict)

    def object_set(self, name: str | None, default: str | None = None) -> str:
        """The registered set (or folder) `name` stands for in this kind; None = `default`
        (unset: the kind's test set)."""
        name = name or default or self.default_test_set
        return self.aliases.get(name, name)


_KINDS: dict[str, SceneKind] = {}


def register_scene_kind(kind: SceneKind) -> None:
    _KINDS[kind.name] = kind


def list_scene_kinds() -> list[str]:
    return sorted(_KINDS)


def get_scene_kind(name: str) -> SceneKind:
    if name not in _KINDS:
        raise KeyError(f"unknown scene kind {name!r}; known: {', '.join(list_scene_kinds())}")
    return _KINDS[name]


def generate_scene(world: World, kind: str, count: int, seed: int,
                   object_set: str | None = None) -> SceneSpec:
    """Reset `world` with `seed`, generate a `kind` scene of `count` requested objects
    from `object_set` (default: the kind's test set) and return its spec. The world is
    left holding the scene."""
    if count < 1:
        raise ValueError(f"object count must be >= 1, got {count}")
    scene_kind = get_scene_kind(kind)
    set_name = scene_kind.object_set(object_set)
    objects = get_object_set(set_name)
    world.reset(seed)
    scene_kind.populate(world, objects, count)
    return scene_spec_of(world, kind, set_name, seed, count)


def _pick(world: World, objects: ObjectSet) -> ObjectModel:
    return objects.models[int(world.rng.integers(len(objects)))]


# Pile (docs/simulation.md, 'Scenes'): a tray keeps the drops together, then goes away.
TRAY_INNER = (0.02, 0.28)  # m, x and y range inside the walls
TRAY_WALL_HEIGHT = 0.06  # m above the table
TRAY_WALL_THICKNESS = 0.01  # m
PILE_DROP_HEIGHT = grid.TABLE_HEIGHT + 0.2
PILE_SCALE = (0.8, 1.0)
PILE_DROP_TIMEOUT = 1.0  # s


def _add_tray(world: World) -> int:
    lo, hi = TRAY_INNER
    mid, span, t, h = (lo + hi) / 2, hi - lo, TRAY_WALL_THICKNESS, TRAY_WALL_HEIGHT
    walls = [  # (half extents, centre)
        ((span / 2 + t, t / 2, h / 2), (mid, lo - t / 2, grid.TABLE_HEIGHT + h / 2)),
        ((span / 2 + t, t / 2, h / 2), (mid, hi + t / 2, grid.TABLE_HEIGHT + h / 2)),
        ((t / 2, span / 2, h / 2), (lo - t / 2, mid, grid.TABLE_HEIGHT + h / 2)),
        ((t / 2, span / 2, h / 2), (hi + t / 2, mid, grid.TABLE_HEIGHT + h / 2)),
    ]
    c = world.client
    col = c.createCollisionShapeArray(
        [pybullet.GEOM_BOX] * 4, halfExtents=[w[0] for w in walls],
        collisionFramePositions=[w[1] for w in walls])
    return c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col)


def populate_pile(world: World, objects: ObjectSet, count: int) -> None:
    """Drop `count` objects (with replacement) into a tray, one by one, then remove the
    tray and let the pile settle; objects that leave the workspace are deleted."""
    tray = _add_tray(world)
    for _ in range(count):
        model = _pick(world, objects)
        rotation = Rotation.random(random_state=world.rng)
        xy = world.rng.uniform(grid.SIZE / 3, 2 * grid.SIZE / 3, size=2)
        scale = model.base_scale * world.rng.uniform(*PILE_SCALE)
        pose = Transform(rotation, np.array([xy[0], xy[1], PILE_DROP_HEIGHT]))
        world.add_object(model, scale, pose, object_color(model.name))
        world.wait_for_objects_to_rest(PILE_DROP_TIMEOUT)
    world.client.removeBody(tray)
    world.remove_and_wait()


# Packed (docs/simulation.md, 'Scenes'): upright placement with rejection of overlaps.
PACKED_ATTEMPTS = 12
PACKED_XY = (0.08, 0.22)
PACKED_SCALE = (0.7, 0.9)
PACKED_GAP = 0.002  # m between the table and an object's lowest point when placed


def populate_packed(world: World, objects: ObjectSet, count: int) -> None:
    """Up to 12 attempts to stand an object upright (random yaw) on the table; a
    placement that touches anything is undone. Stops once `count` objects stand."""
    c = world.client
    for _ in range(PACKED_ATTEMPTS):
        if world.num_objects >= count:
            return
        snapshot = world.save_state()
        model = _pick(world, objects)
        xy = world.rng.uniform(*PACKED_XY, size=2)
        yaw = world.rng.uniform(0.0, 2 * np.pi)
        scale = model.base_scale * world.rng.uniform(*PACKED_SCALE)
        pose = Transform(Rotation.from_euler("z", yaw), np.array([xy[0], xy[1], 1.0]))
        inst = world.add_object(model, scale, pose, object_color(model.name))
        lowest = c.getAABB(inst.body)[0][2]
        lift = grid.TABLE_HEIGHT + PACKED_GAP - lowest
        placed = pose.translation + np.array([0.0, 0.0, lift])
        world.set_object_pose(inst, Transform(pose.rotation, placed))
        world.step(1)
        if c.getContactPoints(bodyA=inst.body):
            world.remove_object(inst.body)
            world.restore_state(snapshot)
        else:
            world.remove_and_wait()
        world.remove_state(snapshot)


def _aliases(kind: str) -> dict[str, str]:
    blocks = {"blocks": f"{kind}/test", "blocks/train": f"{kind}/train",
              "blocks/test": f"{kind}/test", "household": f"household/{kind}/test"}
    return blocks | {f"household/{s}": f"household/{kind}/{s}"
                     for s in ("train", "validation", "test")}


# Benchmarks default to the household test objects; training data to the blocks train set
# (what every shipped dataset was made from), household data is asked for by name.
register_scene_kind(SceneKind("pile", populate_pile, "pile/train", "household/pile/test",
                              _aliases("pile")))
register_scene_kind(SceneKind("packed", populate_packed, "packed/train",
                              "household/packed/test", _aliases("packed")))
