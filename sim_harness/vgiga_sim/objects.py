"""Object sets: named collections of graspable objects, with disjoint train/test splits.

An object is an `ObjectModel`: a source file (a mesh `.obj`, loaded as a convex hull with
its own visual mesh, or a single-link `.urdf`) and a base scale that makes it fit the
8 cm gripper. Sources are written as asset references so that scene specs are portable:
- `pybullet_data:<path>`  a file shipped with pybullet_data,
- `primitives:<file>`     a procedural box or cylinder mesh (generated once into a cache),
- `household:<name>/<file>` a household mesh prepared from an installed package
                          (`vgiga_sim.household`, prepared once into the cache),
- anything else           a path on this machine (a user's folder).

Built-in sets (`list_object_sets()`): `pile/train`, `pile/test` (pybullet_data
`random_urdfs`, split by index: 000-899 train, 900-999 test; mesh scale 0.0075 gives a
median longest extent of ~6 cm), `packed/train`, `packed/test` (boxes and cylinders that
stand upright: flat bottom, height <= 2.5 x the narrowest footprint side; every 5th
primitive is test), `boxes` (all boxes), `primitives` (all boxes and cylinders), and
the household sets `household/{pile,packed}/{train,validation,test}` (`household.py`).
Scene kinds add short names per kind (`blocks`, `household/test`, ...: `scenes.py`).
Any folder path containing `.urdf` or `.obj` files is also a set.

Mass and friction are properties of the model, so of its set: the procedural sets (the
"blocks" sets) keep 0.1 kg and friction 1.0 for every object; household models weigh
density x volume and have their set's friction (docs/objects.md).
"""

from __future__ import annotations

import functools
import hashlib
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data

from vgiga_sim.files import atomic_write
from vgiga_sim.transform import Transform

OBJECT_MASS = 0.1  # kg, as the random_urdfs objects: every object of the blocks sets
LATERAL_FRICTION = 1.0  # of the blocks sets' objects
RANDOM_URDFS_SCALE = 0.0075  # half the URDFs' own 0.015 (docs/simulation.md, 'Objects')
RANDOM_URDFS_TEST_START = 900
PRIMITIVES_VERSION = 1


class ObjectLoadError(RuntimeError):
    """An object file is missing or cannot be loaded; the message names the file."""


@dataclass(frozen=True)
class ObjectModel:
    """A graspable object.

    name: unique within its set (e.g. "random_urdfs/017", "box_03").
    source: asset reference of the `.obj` or `.urdf` file (see module docstring).
    base_scale: factor that makes the object gripper-sized; scene generators multiply it
        by their random scale range, and a scene spec stores the product.
    collision: asset reference of the collision mesh (an `.obj`, one convex hull per
        `o`/`g` group, e.g. a V-HACD decomposition); None = the hull of `source`.
    density: kg/m^3 of the collision volume; None = the fixed OBJECT_MASS.
    volume: m^3 of the collision parts at scale 1 (needed with `density`).
    friction: lateral (Coulomb) friction coefficient of the body.
    """

    name: str
    source: str
    base_scale: float = 1.0
    collision: str | None = None
    density: float | None = None
    volume: float | None = None
    friction: float = LATERAL_FRICTION

    def mass(self, scale: float) -> float:
        """kg of a body at `scale`: density x volume x scale^3, or OBJECT_MASS."""
        if self.density is None or self.volume is None:
            return OBJECT_MASS
        return float(self.density * self.volume * scale ** 3)

    @property
    def path(self) -> Path:
        return resolve_asset(self.source)

    @property
    def is_urdf(self) -> bool:
        return self.source.lower().endswith(".urdf")

    def mesh_file(self) -> Path:
        """The mesh file whose convex parts are the object's solid geometry (what the
        occupancy labels use): the collision mesh if the model has one, else the source
        (the URDF's visual mesh for URDFs)."""
        if self.collision is not None:
            return resolve_asset(self.collision)
        return self.path if not self.is_urdf else _urdf_mesh(self.path)[0]

    def mesh_scale(self, scale: float) -> np.ndarray:
        """Per-axis factor applied to `mesh_file()` vertices for a body at `scale`."""
        if not self.is_urdf:
            return np.full(3, float(scale))
        return float(scale) * _urdf_mesh(self.path)[1]

    def create_body(self, client: object, scale: float,
                    color: tuple[float, float, float, float] | None = None
                    ) -> tuple[int, Transform]:
        """Create the body in `client` at the origin; returns (body id, T_link_mesh)."""
        path = self.path
        if not path.is_file():
            raise ObjectLoadError(f"object file not found: {path} (object {self.name!r})")
        try:
            if self.is_urdf:
                body = client.loadURDF(str(path), globalScaling=float(scale))
                mesh_origin = _urdf_mesh(path)[2]
                T_link_mesh = Transform(mesh_origin.rotation, mesh_origin.translation * scale)
            else:
                body = _create_mesh_body(client, path, self.mesh_file(), float(scale),
                                         color, self.mass(scale))
                T_link_mesh = Transform.identity()
        except pybullet.error as exc:
            raise ObjectLoadError(f"PyBullet cannot load {path}: {exc}") from exc
        client.changeDynamics(body, -1, lateralFriction=self.friction)
        return body, T_link_mesh


def _create_mesh_body(client: object, path: Path, collision: Path, scale: float,
                      color: tuple[float, float, float, float] | None, mass: float) -> int:
    # The centre of mass goes to the centre of the mesh's bounding box: mesh origins are
    # often off-centre, and a COM at the origin would make objects topple oddly.
    lo, hi = mesh_bounds(path)
    com = ((lo + hi) / 2 * scale).tolist()
    col = client.createCollisionShape(pybullet.GEOM_MESH, fileName=str(collision),
                                      meshScale=[scale] * 3)
    vis = client.createVisualShape(pybullet.GEOM_MESH, fileName=str(path),
                                   meshScale=[scale] * 3,
                                   rgbaColor=list(color or (0.7, 0.7, 0.7, 1.0)))
    if col < 0 or vis < 0:
        raise ObjectLoadError(f"PyBullet cannot load mesh {path}")
    return client.createMultiBody(baseMass=mass, baseCollisionShapeIndex=col,
                                  baseVisualShapeIndex=vis, baseInertialFramePosition=com)


@functools.lru_cache(maxsize=4096)
def mesh_bounds(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lower, upper) of the vertices of an `.obj` file, file units."""
    verts = []
    try:
        with open(path) as f:
            for line in f:
                if line.startswith("v "):
                    verts.append([float(x) for x in line.split()[1:4]])
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise ObjectLoadError(f"cannot read mesh {path}: {exc}") from exc
    if not verts:
        raise ObjectLoadError(f"mesh {path} has no vertices (is it a Wavefront .obj?)")
    v = np.asarray(verts)
    return v.min(axis=0), v.max(axis=0)


@functools.lru_cache(maxsize=4096)
def _urdf_mesh(path: Path) -> tuple[Path, np.ndarray, Transform]:
    """(mesh file, mesh scale, T_link_visual) of a single-link URDF's visual mesh."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ObjectLoadError(f"cannot parse URDF {path}: {exc}") from exc
    links = root.findall("link")
    if len(links) != 1:
        raise ObjectLoadError(f"URDF {path} has {len(links)} links; objects need exactly one")
    visual = links[0].find("visual")
    mesh = None if visual is None else visual.find("geometry/mesh")
    if mesh is None:
        raise ObjectLoadError(f"URDF {path} has no visual <mesh>; objects need a mesh file")
    mesh_path = (path.parent / mesh.get("filename", "")).resolve()
    if not mesh_path.is_file():
        raise ObjectLoadError(f"URDF {path} names mesh {mesh_path}, which does not exist")
    scale = np.array([float(s) for s in mesh.get("scale", "1 1 1").split()])
    origin = visual.find("origin")
    attrs = {} if origin is None else origin.attrib
    xyz = [float(v) for v in attrs.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in attrs.get("rpy", "0 0 0").split()]
    quat = pybullet.getQuaternionFromEuler(rpy)
    return mesh_path, np.broadcast_to(scale, 3).copy(), Transform.from_pose(xyz, quat)


# -- asset references ----------------------------------------------------------------
def resolve_asset(ref: str) -> Path:
    """Path of an asset reference (see module docstring)."""
    if ref.startswith("pybullet_data:"):
        return Path(pybullet_data.getDataPath()) / ref.split(":", 1)[1]
    if ref.startswith("primitives:"):
        return primitives_dir() / ref.split(":", 1)[1]
    if ref.startswith("household:"):
        from vgiga_sim import household

        return household.asset_path(ref)
    return Path(ref).expanduser()


def model_for_source(name: str, source: str) -> ObjectModel:
    """The model a scene spec's object (name, source) stands for: household sources bring
    their collision parts, mass and friction back; others are plain meshes or URDFs."""
    if source.startswith("household:"):
        from vgiga_sim import household

        return household.model_for_source(source)
    return ObjectModel(name, source)


# -- procedural primitives -----------------------------------------------------------
# (kind, dimensions in m). Boxes: (x, y, z) sides; cylinders: (radius, height). Drawn
# once from a fixed generator so every machine has the same set; all fit an 8 cm hand
# across at least one horizontal direction and stand on a flat bottom.
def _primitive_specs() -> list[tuple[str, str, tuple[float, ...]]]:
    rng = np.random.default_rng(20261213)
    specs = []
    for i in range(40):
        sides = (rng.uniform(0.02, 0.06), rng.uniform(0.02, 0.07), rng.uniform(0.03, 0.10))
        specs.append((f"box_{i:02d}", "box", sides))
    for i in range(40):
        specs.append((f"cylinder_{i:02d}", "cylinder",
                      (rng.uniform(0.01, 0.03), rng.uniform(0.03, 0.10))))
    return specs


def _box_obj(sx: float, sy: float, sz: float) -> str:
    corners = [(x * sx / 2, y * sy / 2, z * sz / 2)
               for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    # Quads as (v0, v1, v2, v3) counter-clockwise seen from outside; 1-based indices.
    quads = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in corners]
    for a, b, c, d in quads:
        lines += [f"f {a} {b} {c}", f"f {a} {c} {d}"]
    return "\n".join(lines) + "\n"


def _cylinder_obj(r: float, h: float, segments: int = 32) -> str:
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    lines = []
    for z in (-h / 2, h / 2):
        lines += [f"v {r * np.cos(a):.6f} {r * np.sin(a):.6f} {z:.6f}" for a in angles]
    lines += [f"v 0 0 {-h / 2:.6f}", f"v 0 0 {h / 2:.6f}"]
    bottom_c, top_c = 2 * segments + 1, 2 * segments + 2
    for i in range(segments):
        j = (i + 1) % segments
        b0, b1, t0, t1 = i + 1, j + 1, i + 1 + segments, j + 1 + segments
        lines += [f"f {b0} {b1} {t1}", f"f {b0} {t1} {t0}",
                  f"f {bottom_c} {b1} {b0}", f"f {top_c} {t0} {t1}"]
    return "\n".join(lines) + "\n"


def cache_dir() -> Path:
    """Where generated assets go: $VGIGA_CACHE, default ~/.cache/vgiga."""
    return Path(os.environ.get("VGIGA_CACHE", Path.home() / ".cache" / "vgiga"))


def primitives_dir() -> Path:
    """Folder of the procedural primitive meshes, generated on first use (atomically, so
    concurrent workers may race safely)."""
    folder = cache_dir() / f"primitives-v{PRIMITIVES_VERSION}"
    if (folder / "DONE").is_file():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    for name, kind, dims in _primitive_specs():
        text = _box_obj(*dims) if kind == "box" else _cylinder_obj(*dims)
        atomic_write(folder / f"{name}.obj", text)
    atomic_write(folder / "DONE", "")
    return folder


# -- registry ------------------------------------------------------------------------
@dataclass(frozen=True)
class ObjectSet:
    """A named, ordered collection of object models."""

    name: str
    models: tuple[ObjectModel, ...]

    def __len__(self) -> int:
        return len(self.models)


_REGISTRY: dict[str, Callable[[], ObjectSet]] = {}


def register_object_set(name: str, factory: Callable[[], ObjectSet]) -> None:
    """Register a named set; `factory` builds it on first use."""
    _REGISTRY[name] = factory


def list_object_sets() -> list[str]:
    return sorted(_REGISTRY)


@functools.lru_cache(maxsize=64)
def get_object_set(name_or_path: str) -> ObjectSet:
    """A registered set by name, or a folder of `.urdf` / `.obj` files by path."""
    if name_or_path in _REGISTRY:
        return _REGISTRY[name_or_path]()
    folder = Path(name_or_path).expanduser()
    if folder.is_dir():
        return folder_object_set(folder)
    raise KeyError(f"unknown object set {name_or_path!r}: not a folder, and not one of "
                   f"{', '.join(list_object_sets())}")


def folder_object_set(folder: Path, base_scale: float = 1.0) -> ObjectSet:
    """A user's objects, at `base_scale` (their meshes are taken to be in metres): the
    `.urdf` files in `folder` or in its immediate sub-folders if there are any (meshes
    beside them belong to them), otherwise the `.obj` files in `folder`. Sorted by path."""
    files = sorted([*folder.glob("*.urdf"), *folder.glob("*/*.urdf")])
    if not files:
        files = sorted(folder.glob("*.obj"))
    if not files:
        raise ObjectLoadError(f"object folder {folder} contains no .urdf or .obj files")
    for p in files:
        if p.suffix == ".obj":
            mesh_bounds(p.resolve())
        else:
            _urdf_mesh(p.resolve())
    names = [str(p.relative_to(folder).with_suffix("")) for p in files]
    models = tuple(ObjectModel(n, str(p.resolve()), base_scale)
                   for n, p in zip(names, files, strict=True))
    return ObjectSet(str(folder), models)


def _random_urdfs(indices: range) -> tuple[ObjectModel, ...]:
    return tuple(ObjectModel(f"random_urdfs/{i:03d}",
                             f"pybullet_data:random_urdfs/{i:03d}/{i:03d}.obj",
                             RANDOM_URDFS_SCALE) for i in indices)


PACKED_MAX_ASPECT = 2.5  # height / narrowest footprint side of objects that stand up


def _stands_upright(kind: str, dims: tuple[float, ...]) -> bool:
    """Flat-bottomed (all primitives are) and not so slender that it topples easily."""
    footprint, height = (min(dims[:2]), dims[2]) if kind == "box" else (2 * dims[0], dims[1])
    return height <= PACKED_MAX_ASPECT * footprint


def _primitives(kinds: tuple[str, ...], split: str | None, upright: bool = False
                ) -> tuple[ObjectModel, ...]:
    """Primitive models of `kinds`; split "train"/"test" by index (every 5th is test),
    None = all; `upright` keeps only those that stand stably (packed scenes)."""
    models = []
    for index, (name, kind, dims) in enumerate(_primitive_specs()):
        is_test = index % 5 == 0
        if (kind in kinds and (split is None or is_test == (split == "test"))
                and (not upright or _stands_upright(kind, dims))):
            models.append(ObjectModel(name, f"primitives:{name}.obj", 1.0))
    return tuple(models)


register_object_set("pile/train", lambda: ObjectSet(
    "pile/train", _random_urdfs(range(RANDOM_URDFS_TEST_START))))
register_object_set("pile/test", lambda: ObjectSet(
    "pile/test", _random_urdfs(range(RANDOM_URDFS_TEST_START, 1000))))
register_object_set("packed/train", lambda: ObjectSet(
    "packed/train", _primitives(("box", "cylinder"), "train", upright=True)))
register_object_set("packed/test", lambda: ObjectSet(
    "packed/test", _primitives(("box", "cylinder"), "test", upright=True)))
register_object_set("boxes", lambda: ObjectSet("boxes", _primitives(("box",), None)))
register_object_set("primitives", lambda: ObjectSet(
    "primitives", _primitives(("box", "cylinder"), None)))


def object_color(name: str) -> tuple[float, float, float, float]:
    """A stable colour per object name, for pictures."""
    h = hashlib.sha256(name.encode()).digest()
    return (0.2 + 0.7 * h[0] / 255, 0.2 + 0.7 * h[1] / 255, 0.2 + 0.7 * h[2] / 255, 1.0)


# The household sets register themselves on import (their module needs the names above).
from vgiga_sim import household  # noqa: E402, F401
