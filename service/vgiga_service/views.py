"""Depth views in, a fused grid and a frame out: the checks and decoding of a detect
request that carries camera images instead of a TSDF, as pure functions.

A request names, in one frame of the caller's choosing (its name is echoed as `frame`):
- `workspace` {position, orientation}: the pose of the grid's corner (the outer corner of
  voxel (0, 0, 0), the origin of the 0.3 m cube); the cube's z axis is its up, and the
  table must be at z = 0.05 m in the cube, as in training;
- per view, `camera_pose` {position, orientation}: the camera, OpenCV axes (x right, y
  down, z forward), and `intrinsics` {fx, fy, cx, cy, width, height} (pinhole, pixels);
- per view, `depth` (z-depth, float32 metres or uint16 with `depth_scale` metres per
  unit; raw or a 16-bit PNG) or `points` (an organised cloud (H, W, 3) float32 metres
  in the camera frame, as RealSense and ROS drivers give). 0 and NaN are holes.

Every view is fused with `vgiga_proto.fusion` (the simulator's fusion) into the grid
frame; grasps are detected there and turned back into the caller's frame. Every error
names the field that is wrong (`views[1].camera_pose.orientation`, ...).
"""

from __future__ import annotations

import base64
import binascii
import io
import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from vgiga_proto import grid
from vgiga_proto.fusion import Intrinsics, TsdfFusion, cam_from_grid, pose_matrix
from vgiga_proto.png import png_header
from vgiga_service.errors import ErrorKind, ServiceError, invalid

MAX_VIEWS = 8
MAX_VIEW_PIXELS = 2048 * 2048  # per image; larger ones are refused with 413
QUATERNION_TOLERANCE = 1e-3  # | |q| - 1 | accepted (and then normalised)
# A float depth whose median valid value exceeds this is taken for millimetres: no camera
# images a 0.3 m workspace from 10 m away.
MILLIMETRE_SUSPECT_M = 10.0
POSITION_LIMIT_M = 1000.0
POINTS_PIXEL_TOLERANCE = 2.0  # px: an organised cloud must project onto its own pixels
DEPTH_DTYPES = ("float32", "uint16")
DEPTH_ENCODINGS = ("raw", "png")
FRAME_DEFAULT = "caller"
VIEW_KEYS = frozenset({"depth", "points", "depth_scale", "intrinsics", "camera_pose"})


@dataclass(frozen=True)
class Pose:
    """A rigid pose: position (m) and unit quaternion (x, y, z, w)."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]

    def matrix(self) -> np.ndarray:
        return pose_matrix(self.position, self.orientation)


@dataclass(frozen=True)
class View:
    """One decoded camera view: z-depth (H, W) float32 metres, NaN / 0 = hole."""

    depth: np.ndarray
    intrinsics: Intrinsics
    camera_pose: Pose
    where: str  # "views[i]", for errors


@dataclass(frozen=True)
class ViewRequest:
    views: list[View]
    workspace: Pose
    frame: str


# --- small parts ----------------------------------------------------------------------


def _number(value: Any, where: str, lo: float = -math.inf, hi: float = math.inf,
            lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise invalid(where, f"must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise invalid(where, f"must be finite, got {value!r}")
    if v < lo or (lo_open and v == lo):
        raise invalid(where, f"must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
    if v > hi:
        raise invalid(where, f"must be <= {hi:g}, got {v:g}")
    return v


def _object(value: Any, where: str, keys: Sequence[str]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise invalid(where, f"must be an object with {', '.join(keys)}, got {value!r}")
    missing = [k for k in keys if k not in value]
    if missing:
        raise invalid(f"{where}.{missing[0]}", "is required")
    extra = sorted(set(value) - set(keys))
    if extra:
        raise invalid(f"{where}.{extra[0]}", f"unknown field; {where} has {', '.join(keys)}")
    return value


def parse_pose(value: Any, where: str) -> Pose:
    """{position {x, y, z}, orientation {x, y, z, w}}; the quaternion must be unit
    within `QUATERNION_TOLERANCE` (it is then normalised)."""
    obj = _object(value, where, ("position", "orientation"))
    pos = _object(obj["position"], f"{where}.position", ("x", "y", "z"))
    p = tuple(_number(pos[k], f"{where}.position.{k}", -POSITION_LIMIT_M, POSITION_LIMIT_M)
              for k in "xyz")
    rot = _object(obj["orientation"], f"{where}.orientation", ("x", "y", "z", "w"))
    q = np.array([_number(rot[k], f"{where}.orientation.{k}") for k in "xyzw"])
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise invalid(f"{where}.orientation", f"must be a unit quaternion (x, y, z, w), its "
                      f"norm is {norm:.6g}; normalise it (identity is x=y=z=0, w=1)")
    q /= norm
    return Pose((p[0], p[1], p[2]), (float(q[0]), float(q[1]), float(q[2]), float(q[3])))


def parse_intrinsics(value: Any, where: str) -> Intrinsics:
    obj = _object(value, where, ("fx", "fy", "cx", "cy", "width", "height"))
    size = []
    for k in ("width", "height"):
        v = obj[k]
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise invalid(f"{where}.{k}", f"must be a positive integer (pixels), got {v!r}")
        size.append(int(v))
    fx, fy = (_number(obj[k], f"{where}.{k}", 0.0, 1e6, lo_open=True) for k in ("fx", "fy"))
    cx = _number(obj["cx"], f"{where}.cx", 0.0, size[0])
    cy = _number(obj["cy"], f"{where}.cy", 0.0, size[1])
    return Intrinsics(fx, fy, cx, cy, size[0], size[1])


def decode_png16(data: bytes, where: str) -> np.ndarray:
    """A 16-bit greyscale PNG (the usual depth format of RealSense, ROS bags, datasets)
    as a (H, W) uint16 array. The header is checked by hand, the pixels by Pillow."""
    try:
        width, height, depth, colour = png_header(data)
    except ValueError:
        raise invalid(f"{where}.data", "is not a PNG file") from None
    if depth != 16 or colour != 0:
        raise invalid(f"{where}.data", f"must be a 16-bit greyscale PNG, got bit depth {depth},"
                      f" colour type {colour}")
    _check_pixels(width, height, where)
    from PIL import Image  # the service extra ships it; the client never decodes PNGs

    try:
        with Image.open(io.BytesIO(data)) as img:
            img.load()
            arr = np.array(img)
    except (OSError, ValueError, zlib.error) as exc:
        raise invalid(f"{where}.data", f"is not a readable PNG ({exc})") from None
    return arr.astype(np.uint16, copy=False).reshape(height, width)


def _check_pixels(width: int, height: int, where: str) -> None:
    if width * height > MAX_VIEW_PIXELS:
        raise ServiceError(ErrorKind.TOO_LARGE, f"{where}: the image is {width}x{height} "
                           f"pixels, over the limit of {MAX_VIEW_PIXELS} per view (scale it "
                           "down; 640x480 is what the models were trained with)", field=where)


def depth_from_bytes(data: bytes, shape: Sequence[Any], dtype: str, encoding: str,
                     where: str) -> np.ndarray:
    """Decode one image: `raw` little-endian C-order bytes of `shape` and `dtype`, or
    `png` (uint16 only). `where` is the field ("views[0].depth", "views[0].points")."""
    points = where.endswith(".points")
    want = 3 if points else 2
    if (not isinstance(shape, list | tuple) or len(shape) != want
            or any(isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 1
                   for s in shape) or (points and shape[2] != 3)):
        form = "[H, W, 3]" if points else "[H, W]"
        raise invalid(f"{where}.shape", f"must be {form} (positive integers), got {shape!r}")
    height, width = int(shape[0]), int(shape[1])
    _check_pixels(width, height, f"{where}")
    if encoding not in DEPTH_ENCODINGS:
        raise invalid(f"{where}.encoding", f"must be one of {', '.join(DEPTH_ENCODINGS)}, "
                      f"got {encoding!r}")
    allowed = ("float32",) if points else DEPTH_DTYPES
    if dtype not in allowed:
        raise invalid(f"{where}.dtype", f"must be {' or '.join(allowed)}, got {dtype!r}")
    if encoding == "png":
        if dtype != "uint16":
            raise invalid(f"{where}.encoding", "png carries uint16 depth; send float32 as raw")
        arr = decode_png16(data, where)
        if arr.shape != (height, width):
            raise invalid(f"{where}.shape", f"is {[height, width]} but the PNG is "
                          f"{list(arr.shape)}")
        return arr
    item = 4 if dtype == "float32" else 2
    n = height * width * (3 if points else 1)
    if len(data) != n * item:
        raise invalid(f"{where}.data", f"expected {n * item} bytes ({'x'.join(map(str, shape))} "
                      f"little-endian {dtype}), got {len(data)}")
    arr = np.frombuffer(data, dtype="<f4" if dtype == "float32" else "<u2")
    return arr.reshape(tuple(int(s) for s in shape))


def to_metres(raw: np.ndarray, depth_scale: float | None, where: str) -> np.ndarray:
    """(H, W) float32 metres, holes NaN, from float32 metres or uint16 units x
    `depth_scale`; refuses depth that looks like millimetres sent as metres."""
    if raw.dtype == np.uint16:
        if depth_scale is None:
            raise invalid(f"{where}.depth_scale", "is required for uint16 depth: metres per "
                          "unit, e.g. 0.001 for millimetres")
        depth = raw.astype(np.float32) * np.float32(depth_scale)
        depth[raw == 0] = np.nan
        unit_hint = "depth_scale (metres per unit) is too large: 0.001 for millimetres"
        field = f"{where}.depth_scale"
    else:
        if depth_scale is not None:
            raise invalid(f"{where}.depth_scale", "is only for uint16 depth; float32 depth is "
                          "in metres")
        depth = np.array(raw, dtype=np.float32)
        with np.errstate(invalid="ignore"):
            depth[~(depth > 0) | ~np.isfinite(depth)] = np.nan
        unit_hint = ("float32 depth must be in metres: divide millimetres by 1000, or send "
                     "uint16 with depth_scale 0.001")
        field = f"{where}.depth"
    sample = depth[::4, ::4]
    valid = sample[np.isfinite(sample)]
    if valid.size == 0:
        raise invalid(f"{where}.depth", "has no valid pixel (all 0 or NaN)")
    median = float(np.median(valid))
    if median > MILLIMETRE_SUSPECT_M:
        raise invalid(field, f"the median depth is {median:g} m, which looks like "
                      f"millimetres read as metres; {unit_hint}")
    return depth


def points_to_depth(points: np.ndarray, intr: Intrinsics, where: str) -> np.ndarray:
    """The z-depth of an organised cloud (H, W, 3) in the camera frame, after checking
    that its points project onto their own pixels through `intr`."""
    z = np.array(points[..., 2], dtype=np.float32)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(points).all(axis=-1) & (z > 0)
    z[~ok] = np.nan
    rows, cols = np.nonzero(ok[::4, ::4])
    if rows.size:
        rows, cols = rows * 4, cols * 4
        p = points[rows, cols].astype(np.float64)
        u = p[:, 0] / p[:, 2] * intr.fx + intr.cx
        v = p[:, 1] / p[:, 2] * intr.fy + intr.cy
        err = float(np.median(np.hypot(u - cols, v - rows)))
        if err > POINTS_PIXEL_TOLERANCE:
            raise invalid(f"{where}.points", f"the points do not lie on their pixels' rays "
                          f"through intrinsics (median {err:.3g} px off); send the cloud in "
                          "the camera frame (OpenCV axes), organised as the image")
    return z


# --- whole requests -------------------------------------------------------------------


def _b64(value: Any, where: str) -> bytes:
    if not isinstance(value, str):
        raise invalid(where, "must be a base64 string")
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError):
        raise invalid(where, "is not valid base64") from None


def view_from_json(obj: Any, where: str) -> View:
    """One view of the REST JSON form."""
    if not isinstance(obj, Mapping):
        raise invalid(where, "must be an object with depth (or points), intrinsics and "
                      "camera_pose")
    extra = sorted(set(obj) - VIEW_KEYS)
    if extra:
        raise invalid(f"{where}.{extra[0]}", "unknown field; a view has "
                      f"{', '.join(sorted(VIEW_KEYS))}")
    kind = [k for k in ("depth", "points") if k in obj]
    if len(kind) != 1:
        raise invalid(f"{where}.depth", "give exactly one of depth (z-depth image) or points "
                      "(organised cloud)")
    image = obj[kind[0]]
    at = f"{where}.{kind[0]}"
    img = _object(image, at, ("shape", "dtype", "data", "encoding") if isinstance(
        image, Mapping) and "encoding" in image else ("shape", "dtype", "data"))
    return build_view(_b64(img["data"], f"{at}.data"), img["shape"], img["dtype"],
                      img.get("encoding", "raw"), kind[0], obj.get("depth_scale"),
                      obj.get("intrinsics"), obj.get("camera_pose"), where)


def build_view(data: bytes, shape: Sequence[Any], dtype: str, encoding: str, kind: str,
               depth_scale: Any, intrinsics: Any, camera_pose: Any, where: str) -> View:
    """A view from its parts, whatever transport brought them."""
    if intrinsics is None:
        raise invalid(f"{where}.intrinsics", "is required: {fx, fy, cx, cy, width, height}")
    if camera_pose is None:
        raise invalid(f"{where}.camera_pose", "is required: the camera in the caller's frame, "
                      "{position {x, y, z}, orientation {x, y, z, w}}, OpenCV axes")
    intr = intrinsics if isinstance(intrinsics, Intrinsics) else parse_intrinsics(
        intrinsics, f"{where}.intrinsics")
    pose = camera_pose if isinstance(camera_pose, Pose) else parse_pose(
        camera_pose, f"{where}.camera_pose")
    scale = None if depth_scale is None else _number(depth_scale, f"{where}.depth_scale",
                                                     0.0, 1.0, lo_open=True)
    raw = depth_from_bytes(data, shape, dtype, encoding, f"{where}.{kind}")
    if raw.shape[:2] != (intr.height, intr.width):
        raise invalid(f"{where}.intrinsics", f"are for a {intr.width}x{intr.height} image but "
                      f"the {kind} image is {raw.shape[1]}x{raw.shape[0]} (width x height)")
    if kind == "points":
        if scale is not None:
            raise invalid(f"{where}.depth_scale", "is only for uint16 depth; points are metres")
        depth = to_metres(points_to_depth(raw, intr, where), None, where)
    else:
        depth = to_metres(raw, scale, where)
    return View(depth, intr, pose, where)


def parse_frame(value: Any) -> str:
    if value is None:
        return FRAME_DEFAULT
    if (not isinstance(value, str) or not 1 <= len(value) <= 128
            or not value.isprintable()):
        raise invalid("frame", f"must be a frame name of 1-128 printable characters, got "
                      f"{value!r}")
    return value


def views_from_json(body: Mapping[str, Any]) -> ViewRequest:
    """`views`, `workspace` and `frame` of a REST JSON body."""
    views = body.get("views")
    if not isinstance(views, list) or not views:
        raise invalid("views", "must be a non-empty list of views")
    if len(views) > MAX_VIEWS:
        raise ServiceError(ErrorKind.TOO_LARGE, f"views: {len(views)} views, the limit is "
                           f"{MAX_VIEWS}", field="views")
    if "workspace" not in body:
        raise invalid("workspace", "is required with views: the pose of the grid's corner in "
                      "the caller's frame (the table at z = 0.05 m in the cube)")
    return ViewRequest([view_from_json(v, f"views[{i}]") for i, v in enumerate(views)],
                       parse_pose(body["workspace"], "workspace"), parse_frame(body.get("frame")))


def fuse(req: ViewRequest) -> np.ndarray:
    """Fuse the views into the 40^3 wire grid of the workspace, refusing a view whose
    camera does not see the workspace or whose depth has no point inside it."""
    fusion = TsdfFusion()
    grid_pose = req.workspace.matrix()
    for view in req.views:
        cam = cam_from_grid(view.camera_pose.matrix(), grid_pose)
        visible, _, near = fusion.integrate(view.depth, view.intrinsics, cam)
        if visible == 0:
            raise invalid(f"{view.where}.camera_pose", "the camera does not see the workspace "
                          "(no voxel of the 0.3 m cube is in front of it and inside its image);"
                          " check camera_pose (camera in the caller's frame, OpenCV axes: z "
                          "forward, y down) and workspace")
        if near == 0:
            raise invalid(f"{view.where}.depth", "no depth point lies inside the workspace: "
                          "the surface this view sees is nowhere in the 0.3 m cube; check "
                          "depth units (metres, depth_scale), camera_pose and workspace")
    return fusion.get_grid()


def result_to_caller(result: Any, workspace: Pose) -> Any:
    """A `DetectResult` detected in the grid frame (origin 0) with its grasps and mesh
    turned into the caller's frame: p -> R p + t, q -> q_workspace * q."""
    m = workspace.matrix()
    positions = np.asarray(result.positions, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]
    q = _quat_mul(np.array(workspace.orientation), np.asarray(result.orientations,
                                                              dtype=np.float64))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    mesh = result.mesh
    if mesh is not None:
        vertices = np.asarray(mesh.vertices, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]
        mesh = replace(mesh, vertices=vertices.astype(np.float32))
    return replace(result, positions=positions.reshape(-1, 3), orientations=q.reshape(-1, 4),
                   mesh=mesh)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (x, y, z, w) quaternions (b may be (N, 4)): rotation b,
    then a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _pose_proto(msg: Any) -> dict:
    return {"position": {k: getattr(msg.position, k) for k in "xyz"},
            "orientation": {k: getattr(msg.orientation, k) for k in "xyzw"}}


def views_from_proto(msg: Any) -> ViewRequest:
    """`views`, `workspace` and `frame` of a `vgiga.v1.DetectRequest`."""
    if not len(msg.views):
        raise invalid("views", "must be a non-empty list of views")
    if len(msg.views) > MAX_VIEWS:
        raise ServiceError(ErrorKind.TOO_LARGE, f"views: {len(msg.views)} views, the limit is "
                           f"{MAX_VIEWS}", field="views")
    if not msg.HasField("workspace"):
        raise invalid("workspace", "is required with views: the pose of the grid's corner in "
                      "the caller's frame (the table at z = 0.05 m in the cube)")
    out = []
    for i, v in enumerate(msg.views):
        where = f"views[{i}]"
        kinds = [k for k in ("depth", "points") if v.HasField(k)]
        if len(kinds) != 1:
            raise invalid(f"{where}.depth", "give exactly one of depth (z-depth image) or "
                          "points (organised cloud)")
        img = getattr(v, kinds[0])
        intr = ({k: getattr(v.intrinsics, k) for k in ("fx", "fy", "cx", "cy", "width",
                                                       "height")}
                if v.HasField("intrinsics") else None)
        pose = _pose_proto(v.camera_pose) if v.HasField("camera_pose") else None
        out.append(build_view(img.data, list(img.shape), img.dtype, img.encoding or "raw",
                              kinds[0], v.depth_scale if v.HasField("depth_scale") else None,
                              intr, pose, where))
    frame = parse_frame(msg.frame if msg.HasField("frame") else None)
    return ViewRequest(out, parse_pose(_pose_proto(msg.workspace), "workspace"),
                       frame)


def tsdf_json(values: np.ndarray) -> dict:
    """The fused grid in the TSDF request's form (`include_tsdf`)."""
    data = np.ascontiguousarray(values, dtype="<f4").tobytes()
    return {"shape": list(grid.SHAPE), "dtype": "float32",
            "data": base64.b64encode(data).decode()}
