"""Household object sets, built at run time from meshes that installed packages ship.

Sources (docs/objects.md has the table, the licences and the reasoning behind each value):
- `robosuite` (MIT licence): bottle, milk carton, cereal box, can, bread, lemon, from
  `robosuite/models/assets/objects/meshes/` (metric, z up). These six files are vendored,
  byte for byte, with robosuite's licence in `assets/household/robosuite/`
  (`scripts/refresh_household_meshes.sh` takes them from the pinned wheel): installing
  robosuite for them would bring MuJoCo, numba and OpenCV, about 1 GB;
- `pybullet` (zlib licence; its `pybullet_data` folder): mug, duck, teddy bear, bunny,
  toy ball, brick, wooden block, prism, ring.

Each catalogue item is prepared once into a cache folder (`objects.cache_dir()`, default
~/.cache/vgiga, set by $VGIGA_CACHE), every file written to a temporary name and renamed:
- `visual.obj`: the mesh turned into its upright stable pose (trimesh's
  `compute_stable_poses`, the pose whose up direction is nearest the item's authored up
  axis), centred on its bounding box and scaled to metres at scene scale 1 (longest side
  `size`, then shrunk until the graspable width fits the hand, see `HAND_FIT`);
- `parts.obj`: the collision geometry, one convex hull per group: PyBullet's own V-HACD
  (`pybullet.vhacd`) for concave items, the mesh itself (one hull) for convex ones;
- `meta.json` (written last: its presence means the item is complete): volume of the
  parts, part count, extents, source package version and file hash.

Split by category (`CATEGORY_SPLIT`): every category lies in one split, so validation and
test objects are unlike any train object; packed sets keep the items that stand upright.
Mass = density x volume of the collision parts x scale^3; friction is one value per set.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vgiga_sim.files import atomic_write
from vgiga_sim.objects import (
    ObjectLoadError,
    ObjectModel,
    ObjectSet,
    cache_dir,
    register_object_set,
)

HOUSEHOLD_VERSION = 1  # bump when preparation changes; old cache folders are ignored
PREFIX = "household:"
HAND_OPENING = 0.08  # m, the Franka hand's maximum opening
# Graspable width at scene scale 1 (pile scales 0.8-1.0, packed 0.7-0.9): 1 cm under the
# opening, so the fingers close around the object at every scene scale.
HAND_FIT = 0.07
# Coulomb coefficient of the household objects (Bullet multiplies the two bodies'
# coefficients; the fingers and the table have 1.0, so this is the finger-object and the
# table-object value). 0.5 is what pybullet_data's own models of household-like objects
# give (jenga.urdf, domino.urdf, teddy_large.urdf: lateral_friction 0.5).
HOUSEHOLD_FRICTION = 0.5
VHACD_RESOLUTION = 50_000  # voxels; PyBullet's default is 100000 (twice as slow, same parts here)
SPLITS = ("train", "validation", "test")

# Category -> split. Validation and test hold out whole categories.
CATEGORY_SPLIT = {
    "bottle": "train", "carton": "train", "box": "train", "can": "train", "bread": "train",
    "toy animal": "train", "brick": "train",
    "ball": "validation", "figurine": "validation", "prism": "validation",
    "mug": "test", "fruit": "test", "plush toy": "test", "ring": "test",
}


@dataclass(frozen=True)
class HouseholdItem:
    """One catalogue entry.

    package: distribution that ships the mesh (`robosuite`, `pybullet`); path: the mesh
    inside the package's data folder (`package_root`). size: longest side (m) before the
    hand cap. density: kg/m^3 of the collision volume. stretch: per-axis factor the
    package's own model applies (e.g. jenga.urdf's mesh scale). up: authored up axis of
    the mesh, which picks the upright stable pose. packed: stands upright on a table.
    """

    name: str
    package: str
    path: str
    category: str
    size: float
    density: float
    concave: bool
    packed: bool
    stretch: tuple[float, float, float] = (1.0, 1.0, 1.0)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    @property
    def split(self) -> str:
        return CATEGORY_SPLIT[self.category]


_RS = "models/assets/objects/meshes/"
CATALOGUE = (
    HouseholdItem("bottle", "robosuite", _RS + "bottle.obj", "bottle", 0.14, 1000, False, True),
    HouseholdItem("milk", "robosuite", _RS + "milk.obj", "carton", 0.14, 1000, False, True),
    HouseholdItem("cereal", "robosuite", _RS + "cereal.obj", "box", 0.12, 150, False, False),
    HouseholdItem("can", "robosuite", _RS + "can.obj", "can", 0.08, 1000, False, True),
    HouseholdItem("bread", "robosuite", _RS + "bread.obj", "bread", 0.07, 250, False, True),
    HouseholdItem("lemon", "robosuite", _RS + "lemon.obj", "fruit", 0.06, 950, False, False),
    HouseholdItem("duck", "pybullet", "pybullet_data/duck.obj", "toy animal", 0.09, 150, True,
                  True),
    HouseholdItem("brick", "pybullet", "pybullet_data/lego/lego.obj", "brick", 0.06, 350, False,
                  True),
    HouseholdItem("block", "pybullet", "pybullet_data/jenga/jenga.obj", "box", 0.12, 500, False,
                  True, stretch=(0.15, 0.05, 0.03)),
    HouseholdItem("ball", "pybullet", "pybullet_data/soccerball.obj", "ball", 0.065, 100, False,
                  False),
    HouseholdItem("bunny", "pybullet", "pybullet_data/bunny.obj", "figurine", 0.09, 500, True,
                  True),
    HouseholdItem("prism", "pybullet", "pybullet_data/toys/prism.obj", "prism", 0.09, 700,
                  False, True),
    HouseholdItem("mug", "pybullet", "pybullet_data/objects/mug.obj", "mug", 0.11, 1200, True,
                  True),
    HouseholdItem("teddy", "pybullet", "pybullet_data/teddy2_VHACD_CHs.obj", "plush toy", 0.11,
                  100, True, True),
    HouseholdItem("ring", "pybullet", "pybullet_data/torus/torus_textured.obj", "ring", 0.09,
                  900, True, True, up=(0.0, 1.0, 0.0)),
)
_BY_NAME = {item.name: item for item in CATALOGUE}


class HouseholdError(ObjectLoadError):
    """A household item's package is missing or its mesh cannot be prepared."""


# robosuite's six meshes, vendored (the module docstring says why), with its version
VENDORED = {"robosuite": Path(__file__).parent / "assets" / "household" / "robosuite"}


def package_root(package: str) -> Path:
    """Folder of a distribution's files: the vendored copy, or the installed package's,
    found without importing it."""
    if package in VENDORED:
        return VENDORED[package]
    spec = importlib.util.find_spec({"pybullet": "pybullet_data"}[package])
    if spec is None or not spec.submodule_search_locations:
        raise HouseholdError(f"household objects need the {package!r} package: "
                             "pip install 'vgiga[sim]'")
    return Path(next(iter(spec.submodule_search_locations))).parent


def package_version(package: str) -> str:
    if package in VENDORED:
        return (VENDORED[package] / "VERSION").read_text().strip()
    return importlib.metadata.version(package)


def source_file(item: HouseholdItem) -> Path:
    """The mesh file; `item.path` is its path inside the source package (the vendored
    copies keep only the file name)."""
    if item.package in VENDORED:
        return VENDORED[item.package] / Path(item.path).name
    return package_root(item.package) / item.path


def item_dir(item: HouseholdItem) -> Path:
    return (cache_dir() / f"household-v{HOUSEHOLD_VERSION}"
            / f"{item.package}-{package_version(item.package)}" / item.name)


def get_item(name: str) -> HouseholdItem:
    if name not in _BY_NAME:
        raise HouseholdError(f"unknown household object {name!r}; known: "
                             f"{', '.join(sorted(_BY_NAME))}")
    return _BY_NAME[name]


# -- preparation ---------------------------------------------------------------------
def _obj_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence C-level stdout (V-HACD prints its progress there)."""
    fd = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


def upright_rotation(mesh: object, up: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) of the stable resting pose whose up direction is nearest `up`.

    trimesh's `compute_stable_poses` gives the poses in which the mesh rests on a plane
    (about its convex hull's centre of mass, i.e. filled with uniform density); of those,
    the one that keeps the authored up axis most vertical is "upright"."""
    hull = mesh.convex_hull
    transforms, _ = hull.compute_stable_poses(center_mass=hull.center_mass)
    if len(transforms) == 0:
        raise HouseholdError("trimesh found no stable pose")
    heights = [float((T[:3, :3] @ up)[2]) for T in transforms]
    return np.asarray(transforms[int(np.argmax(heights))][:3, :3])


def _hand_scale(extents: np.ndarray, obb_extents: np.ndarray, item: HouseholdItem) -> float:
    """Scale that gives the longest side `size`, shrunk so that the graspable width fits
    `HAND_FIT`: the narrowest horizontal side standing (packed items) and the narrowest
    side of the oriented bounding box (any pose in a pile)."""
    width = max(float(min(extents[:2])) if item.packed else 0.0, float(min(obb_extents)))
    return min(item.size / float(max(extents)), HAND_FIT / width)


def _vhacd(visual: Path, out: Path) -> None:
    import pybullet

    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        parts = Path(tmp) / "parts.obj"
        with _quiet_stdout():
            pybullet.vhacd(str(visual), str(parts), str(Path(tmp) / "vhacd.log"),
                           resolution=VHACD_RESOLUTION)
        if not parts.is_file():
            raise HouseholdError(f"V-HACD wrote no decomposition of {visual}")
        os.replace(parts, out)


def prepare(item: HouseholdItem) -> Path:
    """The item's prepared folder (visual.obj, parts.obj, meta.json), made on first use."""
    folder = item_dir(item)
    if (folder / "meta.json").is_file():
        return folder
    import trimesh

    from vgiga_sim.occupancy import MeshError, part_volumes

    src = source_file(item)
    if not src.is_file():
        raise HouseholdError(f"household object {item.name!r}: {src} not found (is "
                             f"{item.package} {package_version(item.package)} complete?)")
    mesh = trimesh.load(str(src), force="mesh")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.apply_scale(np.asarray(item.stretch))
    R = upright_rotation(mesh, np.asarray(item.up, dtype=float))
    vertices = np.asarray(mesh.vertices) @ R.T
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    vertices = vertices - (lo + hi) / 2
    obb = trimesh.Trimesh(vertices, mesh.faces, process=False).bounding_box_oriented
    scale = _hand_scale(hi - lo, np.asarray(obb.primitive.extents), item)
    vertices = vertices * scale
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write(folder / "visual.obj", _obj_text(vertices, np.asarray(mesh.faces)))
    if item.concave:
        _vhacd(folder / "visual.obj", folder / "parts.obj")
    else:
        atomic_write(folder / "parts.obj", (folder / "visual.obj").read_text())
    try:
        volumes = part_volumes(folder / "parts.obj")
    except MeshError as exc:
        raise HouseholdError(f"household object {item.name!r}: {exc}") from exc
    meta = {
        "name": item.name, "category": item.category, "split": item.split,
        "package": item.package, "package_version": package_version(item.package),
        "path": item.path, "source_sha256": hashlib.sha256(src.read_bytes()).hexdigest(),
        "scale_from_source": scale, "extents_m": (vertices.max(0) - vertices.min(0)).tolist(),
        "parts": len(volumes), "volume_m3": float(sum(volumes)), "density": item.density,
        "friction": HOUSEHOLD_FRICTION, "concave": item.concave, "packed": item.packed,
    }
    atomic_write(folder / "meta.json", json.dumps(meta, indent=2))
    return folder


def meta(item: HouseholdItem) -> dict:
    return json.loads((prepare(item) / "meta.json").read_text())


def asset_path(ref: str) -> Path:
    """Path of `household:NAME/visual.obj` or `household:NAME/parts.obj`."""
    name, _, file = ref.removeprefix(PREFIX).partition("/")
    return prepare(get_item(name)) / file


def model(item: HouseholdItem) -> ObjectModel:
    """The object model of a catalogue item (prepares it if needed)."""
    m = meta(item)
    return ObjectModel(f"household/{item.name}", f"{PREFIX}{item.name}/visual.obj", 1.0,
                       collision=f"{PREFIX}{item.name}/parts.obj", density=item.density,
                       volume=m["volume_m3"], friction=HOUSEHOLD_FRICTION)


def model_for_source(source: str) -> ObjectModel:
    """The model a scene spec's `household:` source names."""
    return model(get_item(source.removeprefix(PREFIX).partition("/")[0]))


def items(split: str, packed: bool) -> tuple[HouseholdItem, ...]:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    return tuple(i for i in CATALOGUE if i.split == split and (i.packed or not packed))


@functools.lru_cache(maxsize=16)
def household_set(kind: str, split: str) -> ObjectSet:
    name = f"household/{kind}/{split}"
    return ObjectSet(name, tuple(model(i) for i in items(split, kind == "packed")))


def catalogue_manifest() -> dict:
    """Where every household object comes from (package, version, file, hash, licence),
    the values it was prepared with, and which objects each registered set holds."""
    objects = []
    for item in CATALOGUE:
        m = meta(item)
        objects.append({k: m[k] for k in ("name", "category", "split", "packed", "package",
                                          "package_version", "path", "source_sha256",
                                          "parts", "volume_m3", "density", "friction")}
                       | {"licence": LICENCES[item.package],
                          "extents_m": [round(e, 4) for e in m["extents_m"]],
                          "mass_kg_at_scale_1": round(item.density * m["volume_m3"], 4)})
    sets = {f"household/{kind}/{split}": [i.name for i in items(split, kind == "packed")]
            for kind in ("pile", "packed") for split in SPLITS}
    return {"format": "vgiga-object-sets", "version": HOUSEHOLD_VERSION,
            "hand_fit_m": HAND_FIT, "friction": HOUSEHOLD_FRICTION,
            "category_split": CATEGORY_SPLIT, "sets": sets, "objects": objects}


LICENCES = {"robosuite": "MIT (robosuite's LICENSE: Stanford Vision and Learning Lab and "
                         "UT Robot Perception and Learning Lab)",
            "pybullet": "zlib (pybullet's licence; pybullet_data models by Erwin Coumans)"}

for _kind in ("pile", "packed"):
    for _split in SPLITS:
        register_object_set(f"household/{_kind}/{_split}",
                            functools.partial(household_set, _kind, _split))
