"""Occupancy labels from object meshes (docs/simulation.md), without compiled extensions.

Inside test: a point is occupied when it lies inside the **convex hull of any part of any
object mesh**. That is exactly the collision geometry PyBullet simulates for a mesh
without the concave flag (one convex hull per `o`/`g` group of an OBJ file, one hull for
the whole mesh in other formats), so the occupancy the networks learn is the geometry the
grasps were labelled against. It is a half-space test per hull (scipy's Qhull facets),
so it needs no watertight mesh: the `random_urdfs` meshes are unions of convex pieces
that overlap and are not watertight, which a ray-parity test (GIGA's `check_mesh_contains`)
gets wrong where pieces overlap.

Objects are `vgiga_sim.scenes.ObjectMesh` (what `object_meshes(world)` returns). Frames
and units: mesh vertices are in the mesh file's own frame and units; the object's mesh
scale (3,) is applied first, then its pose T_world_mesh (4x4, metres) maps the scaled mesh
into the world frame of `vgiga_proto.grid`.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import ConvexHull, QhullError

if TYPE_CHECKING:
    from vgiga_sim.scenes import ObjectMesh

# Sampling box margin around the objects' AABB (m), as GIGA.
OCC_MARGIN = 0.02
# Points within this distance (m) outside a facet plane still count as inside: float16
# storage rounds positions by up to ~1e-4 m, far above this, so it only absorbs Qhull's
# round-off.
_INSIDE_TOL = 1e-9


class MeshError(ValueError):
    """An object mesh cannot be read or has no volume; the message names the file."""


def _parse_obj_parts(path: Path) -> list[np.ndarray]:
    """Vertex arrays (n_i, 3) of each `o`/`g` group of an OBJ file that has faces."""
    vertices: list[tuple[float, float, float]] = []
    parts: list[list[int]] = [[]]
    try:
        text = path.read_text(errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise MeshError(f"cannot read mesh {path}: {exc}") from exc
    for lineno, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        try:
            if fields[0] == "v":
                vertices.append((float(fields[1]), float(fields[2]), float(fields[3])))
            elif fields[0] in ("o", "g"):
                if parts[-1]:
                    parts.append([])
            elif fields[0] == "f":
                if len(fields) < 4:
                    raise ValueError("a face needs at least 3 vertices")
                for f in fields[1:]:
                    idx = int(f.split("/")[0])
                    idx = idx - 1 if idx > 0 else len(vertices) + idx
                    if not 0 <= idx < len(vertices):
                        raise ValueError(f"face refers to vertex {f.split('/')[0]} of "
                                         f"{len(vertices)}")
                    parts[-1].append(idx)
        except (ValueError, IndexError) as exc:
            raise MeshError(f"mesh {path} line {lineno}: {exc} in {line.strip()!r}") from exc
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    return [v[np.unique(p)] for p in parts if p]


def _load_other(path: Path) -> list[np.ndarray]:
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise MeshError(f"cannot read mesh {path}: {exc}") from exc
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    return [vertices] if len(vertices) else []


@lru_cache(maxsize=256)
def _mesh_parts(mesh_path: str) -> tuple[np.ndarray, ...]:
    path = Path(mesh_path)
    if not path.is_file():
        raise MeshError(f"mesh file not found: {path}")
    parts = _parse_obj_parts(path) if path.suffix.lower() == ".obj" else _load_other(path)
    if not parts:
        raise MeshError(f"mesh {path} has no faces")
    return tuple(parts)


@lru_cache(maxsize=256)
def mesh_hulls(mesh_path: str) -> tuple[np.ndarray, ...]:
    """Facet equations (F_i, 4) of the convex hull of each part of a mesh (file units).

    A point x is inside part i when `eq[:, :3] @ x + eq[:, 3] <= 0` for every facet.
    Raises MeshError naming the file when it is missing, malformed or flat.
    """
    path = Path(mesh_path)
    parts = _mesh_parts(mesh_path)
    hulls = []
    for i, verts in enumerate(parts):
        if not np.isfinite(verts).all():
            raise MeshError(f"mesh {path} part {i} has non-finite vertex coordinates")
        try:
            hulls.append(ConvexHull(verts).equations.copy())
        except (QhullError, ValueError) as exc:
            raise MeshError(
                f"mesh {path} part {i} ({len(verts)} vertices) has no volume: "
                f"{str(exc).splitlines()[0]}"
            ) from exc
    return tuple(hulls)


def part_volumes(mesh_path: str | Path) -> list[float]:
    """Volume (file units cubed) of the convex hull of each part of a mesh: the solid
    PyBullet simulates for it. Raises MeshError as `mesh_hulls`."""
    path = str(Path(mesh_path).resolve())
    mesh_hulls(path)  # the clear error for a flat or broken part
    return [float(ConvexHull(verts).volume) for verts in _mesh_parts(path)]


def check_mesh(mesh_path: str | Path) -> None:
    """Raise MeshError naming the file unless it loads as at least one solid part."""
    mesh_hulls(str(Path(mesh_path).resolve()))


def _world_hulls(obj: ObjectMesh) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(facet equations, AABB lower, AABB upper) of the object's part hulls in the world."""
    scale = np.asarray(obj.scale, dtype=np.float64)
    if scale.shape != (3,) or not (scale > 0).all():
        raise ValueError(f"mesh scale must be 3 positive numbers, got {obj.scale!r}")
    T = np.asarray(obj.pose, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"mesh pose must be a 4x4 matrix, got shape {T.shape}")
    R, t = T[:3, :3], T[:3, 3]
    path = str(Path(obj.mesh_file).resolve())
    out = []
    for eq, verts in zip(mesh_hulls(path), _mesh_parts(path), strict=True):
        # Plane n.x + d = 0 in file units; x_file = S^-1 R^T (x_world - t).
        n_world = (eq[:, :3] / scale) @ R.T
        d_world = eq[:, 3] - n_world @ t
        norm = np.linalg.norm(n_world, axis=1, keepdims=True)
        world = (verts * scale) @ R.T + t
        out.append((np.hstack([n_world, d_world[:, None]]) / norm, world.min(axis=0),
                    world.max(axis=0)))
    return out


def _world_vertices_bounds(obj: ObjectMesh) -> tuple[np.ndarray, np.ndarray]:
    """World AABB (lower, upper) of an object from its parts' vertices."""
    hulls = _world_hulls(obj)
    return (np.min([h[1] for h in hulls], axis=0), np.max([h[2] for h in hulls], axis=0))


def points_inside(points: np.ndarray, objects: Sequence[ObjectMesh]) -> np.ndarray:
    """Bool (N,): which world points (N, 3) lie inside any object (see module docstring)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    inside = np.zeros(len(p), dtype=bool)
    for obj in objects:
        for eq, lower, upper in _world_hulls(obj):
            # Only points in the part's bounding box (and not yet inside) need the facets.
            todo = np.flatnonzero(~inside & np.all((p >= lower - _INSIDE_TOL)
                                                   & (p <= upper + _INSIDE_TOL), axis=1))
            if len(todo):
                inside[todo] = (p[todo] @ eq[:, :3].T + eq[:, 3] <= _INSIDE_TOL).all(axis=1)
    return inside


def sample_occupancy(
    objects: Sequence[ObjectMesh],
    n_points: int,
    rng: np.random.Generator,
    margin: float = OCC_MARGIN,
) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy samples of a scene: points uniform in the objects' world AABB enlarged by
    `margin` (m) on every side (GIGA's default), and their inside labels.

    Returns (points float16 (n, 3) world metres, labels bool (n,)). Labels are computed on
    the float16-rounded points, so stored points and labels agree exactly.
    """
    if not objects:
        raise ValueError("a scene without objects has no occupancy to sample")
    bounds = [_world_vertices_bounds(o) for o in objects]
    lower = np.min([b[0] for b in bounds], axis=0) - margin
    upper = np.max([b[1] for b in bounds], axis=0) + margin
    points = rng.uniform(lower, upper, size=(n_points, 3)).astype(np.float16)
    return points, points_inside(points.astype(np.float64), objects)
