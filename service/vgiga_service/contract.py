"""The one conversion layer between the transports and the inference pipeline.

REST JSON, REST raw bodies (octet-stream / .npy), gRPC (`vgiga.v1`) and the Open
Inference Protocol all turn their request into a `DetectRequest` here, through the same
field table (`FIELDS`) and the same TSDF checks, and turn a `DetectOutcome` back into
their wire form here. So the transports cannot drift: a field has one range, one default
and one error message wherever it arrives from.

Frames and units: see `vgiga_proto.grid`. The TSDF is a (40, 40, 40) float32 grid in the
wire encoding (values in [0, 1], 0 = unobserved), [i, j, k] = [x, y, z], C order;
`origin` (m) is the corner of voxel (0, 0, 0) in the caller's frame and grasps come back
in that frame.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import io
import json
import math
import re
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgiga.grasps import MODEL_NAME, DetectParams, DetectResult, TsdfVolume
from vgiga_proto import grid, vgiga_pb2
from vgiga_service import views
from vgiga_service.errors import ErrorKind, ServiceError, invalid

TSDF_DTYPE = "float32"
TSDF_NBYTES = int(np.prod(grid.SHAPE)) * 4  # 256000
_DEFAULTS = DetectParams()
_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$")
ORIGIN_LIMIT_M = 1000.0
MAX_SEED = 2**63 - 1


@dataclass(frozen=True)
class FieldSpec:
    """One request field: its type, its range and what it means (for errors and docs)."""

    name: str
    kind: str  # "int", "float", "bool", "str", "vec3"
    description: str
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # lo itself is not allowed


FIELDS: dict[str, FieldSpec] = {
    f.name: f
    for f in (
        FieldSpec("origin", "vec3", "m, corner of voxel (0, 0, 0) in the caller's frame",
                  (0.0, 0.0, 0.0), -ORIGIN_LIMIT_M, ORIGIN_LIMIT_M),
        FieldSpec("voxel_size", "float", "m, edge of one voxel", grid.VOXEL_SIZE, 0.0, 1.0,
                  lo_open=True),
        FieldSpec("model", "str", "model name (default: the server's default model)"),
        FieldSpec("version", "int", "model version (default: the latest)", None, 1, 2**31 - 1),
        FieldSpec("num_samples", "int", "latent samples per grasp centre "
                  "(ignored by deterministic models)", _DEFAULTS.num_samples, 1, 64),
        FieldSpec("max_grasps", "int", "at most this many grasps, best first",
                  _DEFAULTS.max_grasps, 1, 1024),
        FieldSpec("min_quality", "float", "drop grasps of lower predicted quality",
                  _DEFAULTS.min_quality, 0.0, 1.0),
        FieldSpec("temperature", "float", "scale of the latent noise; 0 = mean grasp only",
                  _DEFAULTS.temperature, 0.0, 5.0),
        FieldSpec("seed", "int", "same seed, input and model version = same answer",
                  _DEFAULTS.seed, 0, MAX_SEED),
        FieldSpec("include_mesh", "bool", "add the reconstructed surface mesh",
                  _DEFAULTS.include_mesh),
    )
}


@dataclass(frozen=True)
class DetectRequest:
    """A validated detect request, whatever transport it came from."""

    volume: TsdfVolume
    params: DetectParams
    model: str | None = None
    version: int | None = None
    # Depth requests: the views the volume was fused from (their workspace places the
    # grid in the caller's frame), and whether to return the fused grid.
    views: views.ViewRequest | None = None
    include_tsdf: bool = False
    fusion_ms: float = 0.0


@dataclass(frozen=True)
class ModelRef:
    name: str
    version: int
    digest: str


@dataclass
class DetectOutcome:
    """What a transport sends back: the pipeline's result plus who answered and when."""

    result: DetectResult
    model: ModelRef
    request_id: str
    timing_ms: dict[str, float] = field(default_factory=dict)
    predicts_width: bool = True
    frame: str | None = None  # depth requests: the caller frame the grasps are in
    tsdf: np.ndarray | None = None  # depth requests with include_tsdf: the fused grid


# --- scalar fields --------------------------------------------------------------------


def _bound(v: float) -> str:
    """A range bound as the caller should read it: integers exactly (2^63 - 1, not
    9.22337e+18), other numbers in short form."""
    return str(v) if isinstance(v, int) else f"{v:g}"


def _check_range(spec: FieldSpec, value: float) -> None:
    if spec.lo is not None and (value < spec.lo or (spec.lo_open and value == spec.lo)):
        op = ">" if spec.lo_open else ">="
        raise invalid(spec.name, f"must be {op} {_bound(spec.lo)}, got {value!r}")
    if spec.hi is not None and value > spec.hi:
        raise invalid(spec.name, f"must be <= {_bound(spec.hi)}, got {value!r}")


def _as_int(spec: FieldSpec, value: Any, from_text: bool) -> int:
    if from_text and isinstance(value, str):
        try:
            value = int(value.strip())
        except ValueError:
            raise invalid(spec.name, f"must be an integer, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, int):
        raise invalid(spec.name, f"must be an integer, got {value!r}")
    _check_range(spec, value)
    return value


def _as_float(spec: FieldSpec, value: Any, from_text: bool) -> float:
    if from_text and isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise invalid(spec.name, f"must be a number, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise invalid(spec.name, f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise invalid(spec.name, f"must be finite, got {value!r}")
    _check_range(spec, value)
    return value


def _as_bool(spec: FieldSpec, value: Any, from_text: bool) -> bool:
    if from_text and isinstance(value, str):
        text = value.strip().lower()
        if text in ("true", "1", "yes"):
            return True
        if text in ("false", "0", "no"):
            return False
        raise invalid(spec.name, f"must be true or false, got {value!r}")
    if not isinstance(value, bool):
        raise invalid(spec.name, f"must be true or false, got {value!r}")
    return value


def _as_str(spec: FieldSpec, value: Any, from_text: bool) -> str:
    if not isinstance(value, str) or not MODEL_NAME.fullmatch(value):
        raise invalid(spec.name, "must be a model name of 1-64 letters, digits, '.', '_' or "
                      f"'-', got {value!r}")
    return value


def _as_vec3(spec: FieldSpec, value: Any, from_text: bool) -> tuple[float, float, float]:
    if from_text and isinstance(value, str):
        value = value.split(",")
    if isinstance(value, Mapping):
        value = [value.get(k) for k in "xyz"] if set(value) == {"x", "y", "z"} else None
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise invalid(spec.name, f"must be 3 numbers (x, y, z), got {value!r}")
    parts = []
    for axis, v in zip("xyz", value, strict=True):
        sub = FieldSpec(f"{spec.name}.{axis}", "float", spec.description, None, spec.lo, spec.hi)
        parts.append(_as_float(sub, v, from_text))
    return (parts[0], parts[1], parts[2])


_COERCE: dict[str, Callable[[FieldSpec, Any, bool], Any]] = {
    "int": _as_int, "float": _as_float, "bool": _as_bool, "str": _as_str, "vec3": _as_vec3,
}


def parse_fields(raw: Mapping[str, Any], *, from_text: bool, where: str = "") -> dict[str, Any]:
    """Validate the optional fields of a request (everything but the TSDF itself).

    `raw` maps field names to JSON values, proto values, or strings when `from_text`
    (query parameters, OIP string parameters). None means absent. Unknown names are an
    error, so a typo never silently falls back to a default.
    """
    out: dict[str, Any] = {}
    for name, value in raw.items():
        spec = FIELDS.get(name)
        if spec is None:
            known = ", ".join(["tsdf", *FIELDS])
            raise invalid(f"{where}{name}", f"unknown field; known fields: {known}")
        if value is None:
            continue
        out[name] = _COERCE[spec.kind](spec, value, from_text)
    return out


def parse_version(text: str | None) -> int | None:
    """A version given as text (OIP URLs and messages); empty = the latest."""
    if not text:
        return None
    return parse_fields({"version": text}, from_text=True)["version"]


def build_request(values: np.ndarray, fields: Mapping[str, Any]) -> DetectRequest:
    """Combine a checked TSDF grid and validated fields into a DetectRequest."""
    params = DetectParams(**{
        k: fields.get(k, FIELDS[k].default)
        for k in ("num_samples", "max_grasps", "min_quality", "temperature", "seed",
                  "include_mesh")
    })
    volume = TsdfVolume(values=values, origin=fields.get("origin", FIELDS["origin"].default),
                        voxel_size=fields.get("voxel_size", FIELDS["voxel_size"].default))
    return DetectRequest(volume=volume, params=params, model=fields.get("model"),
                         version=fields.get("version"))


# --- the TSDF grid --------------------------------------------------------------------


def check_grid(values: np.ndarray, field_name: str = "tsdf") -> np.ndarray:
    """Check a decoded grid: shape, dtype, finiteness and the [0, 1] value range.

    Returns a C-contiguous native-endian float32 (40, 40, 40) array.
    """
    if values.dtype != np.float32:
        raise invalid(f"{field_name}.dtype", f"must be float32, got {values.dtype.name}")
    if tuple(values.shape) != grid.SHAPE:
        raise invalid(f"{field_name}.shape", f"must be {list(grid.SHAPE)}, got "
                      f"{list(values.shape)}")
    values = np.ascontiguousarray(values, dtype=np.float32)
    lo, hi = float(values.min()), float(values.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        bad = int(np.count_nonzero(~np.isfinite(values)))
        first = tuple(int(i) for i in np.argwhere(~np.isfinite(values))[0])
        raise invalid(f"{field_name}.data", f"{bad} values are NaN or infinite (first at "
                      f"voxel {first}); the wire encoding is finite, in [0, 1]")
    if lo < 0.0 or hi > 1.0:
        raise invalid(f"{field_name}.data", f"values must lie in [0, 1] (the wire encoding "
                      f"(t + 1) / 2, 0 = unobserved), got min {lo:g}, max {hi:g}")
    return values


def grid_from_bytes(data: bytes, field_name: str = "tsdf") -> np.ndarray:
    """Raw little-endian float32 C-order bytes of a 40^3 grid."""
    if len(data) != TSDF_NBYTES:
        raise invalid(f"{field_name}.data", f"expected {TSDF_NBYTES} bytes (40x40x40 "
                      f"little-endian float32), got {len(data)}")
    return check_grid(np.frombuffer(data, dtype="<f4").reshape(grid.SHAPE), field_name)


def grid_from_npy(data: bytes) -> np.ndarray:
    """A .npy file's bytes, loaded without pickle; any float32 byte order. The header's
    shape and dtype are checked before any data is read, so a header that declares a
    huge array costs nothing."""
    stream = io.BytesIO(data)
    try:
        major, _ = np.lib.format.read_magic(stream)
        read_header = (np.lib.format.read_array_header_1_0 if major == 1
                       else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read_header(stream)
    except (ValueError, EOFError) as exc:
        if data[:4] == b"PK\x03\x04":  # a zip: np.savez's .npz
            raise invalid("tsdf", "a .npy file must hold one array, not an archive") from None
        raise invalid("tsdf", f"not a .npy file ({exc})") from None
    if dtype.hasobject:
        raise invalid("tsdf", "not a readable .npy array without pickle (an object array)")
    if dtype.kind != "f" or dtype.itemsize != 4:
        raise invalid("tsdf.dtype", f"must be float32, got {dtype.name}")
    if tuple(shape) != grid.SHAPE:
        raise invalid("tsdf.shape", f"must be {list(grid.SHAPE)}, got {list(shape)}")
    left = len(data) - stream.tell()
    if left != TSDF_NBYTES:
        raise invalid("tsdf", f"the .npy file holds {left} bytes of data after its header; "
                      f"a (40, 40, 40) float32 array is {TSDF_NBYTES} (a truncated file, or "
                      "bytes after the array)")
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:
        raise invalid("tsdf", f"not a readable .npy array without pickle ({exc})") from None
    except (OSError, EOFError) as exc:
        raise invalid("tsdf", f"not a .npy file ({exc})") from None
    if not isinstance(arr, np.ndarray):
        raise invalid("tsdf", "a .npy file must hold one array, not an archive")
    if arr.dtype.kind == "f" and arr.dtype.itemsize == 4:
        arr = arr.astype(np.float32, copy=False)
    return check_grid(arr)


class _DuplicateKeyError(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKeyError(key)
        out[key] = value
    return out


def parse_json(data: bytes, what: str = "the body") -> Any:
    """`data` as JSON, or 422 naming `body`: text that is not JSON, JSON nested deeper
    than the parser's stack (a 2 kB body of brackets used to be a 500), or an object
    that names a key twice (parsers disagree on which one counts; this one would keep
    the last without a word)."""
    try:
        return json.loads(data, object_pairs_hook=_unique_keys)
    except _DuplicateKeyError as exc:
        raise invalid("body", f"{what} names the key {exc.args[0]!r} twice in one "
                      "object") from None
    except RecursionError:
        raise invalid("body", f"{what} is nested too deeply to be a request") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise invalid("body", f"{what} is not valid JSON ({exc})") from None


def _check_shape_dtype(shape: Any, dtype: Any) -> None:
    if dtype != TSDF_DTYPE:
        raise invalid("tsdf.dtype", f"must be {TSDF_DTYPE!r}, got {dtype!r}")
    if not isinstance(shape, list | tuple) or [s for s in shape] != list(grid.SHAPE):
        raise invalid("tsdf.shape", f"must be {list(grid.SHAPE)}, got {shape!r}")


# --- REST JSON ------------------------------------------------------------------------


def request_from_json(body: Any) -> DetectRequest:
    """A parsed JSON body: {"tsdf": {"shape", "dtype", "data" (base64)}, ...fields}."""
    if not isinstance(body, dict):
        raise invalid("body", f"must be a JSON object, got {type(body).__name__}")
    if "views" in body or "workspace" in body:
        fields = parse_fields({k: v for k, v in body.items() if k not in VIEW_FIELDS},
                              from_text=False)
        include = body.get("include_tsdf", False)
        if not isinstance(include, bool):
            raise invalid("include_tsdf", f"must be true or false, got {include!r}")
        return request_from_views(views.views_from_json(body), fields, include,
                                  has_tsdf="tsdf" in body)
    fields = parse_fields({k: v for k, v in body.items() if k != "tsdf"}, from_text=False)
    if "tsdf" not in body:
        raise invalid("tsdf", "is required: {\"shape\": [40, 40, 40], \"dtype\": \"float32\", "
                      "\"data\": base64 of little-endian float32}")
    tsdf = body["tsdf"]
    if not isinstance(tsdf, dict) or not {"shape", "dtype", "data"} <= set(tsdf):
        raise invalid("tsdf", "must be an object with shape, dtype and data")
    extra = set(tsdf) - {"shape", "dtype", "data"}
    if extra:
        raise invalid(f"tsdf.{sorted(extra)[0]}", "unknown field; tsdf has shape, dtype, data")
    _check_shape_dtype(tsdf["shape"], tsdf["dtype"])
    if not isinstance(tsdf["data"], str):
        raise invalid("tsdf.data", "must be a base64 string")
    try:
        data = base64.b64decode(tsdf["data"], validate=True)
    except (binascii.Error, ValueError):
        raise invalid("tsdf.data", "is not valid base64") from None
    return build_request(grid_from_bytes(data), fields)


VIEW_FIELDS = frozenset({"views", "workspace", "frame", "include_tsdf", "tsdf"})


def request_from_views(vreq: views.ViewRequest, fields: Mapping[str, Any], include_tsdf: bool,
                       has_tsdf: bool = False) -> DetectRequest:
    """Fuse checked views into the grid (in the workspace's frame, origin 0) and combine
    it with the validated fields; grasps go back to the caller's frame in the service."""
    if has_tsdf:
        raise invalid("tsdf", "give either tsdf or views, not both")
    for name in ("origin", "voxel_size"):
        if name in fields:
            raise invalid(name, "goes with a tsdf request; with views the workspace pose "
                          "places the grid, and the voxel size is the models' 7.5 mm")
    t0 = time.perf_counter()
    values = views.fuse(vreq)
    fusion_ms = (time.perf_counter() - t0) * 1000.0
    return dataclasses.replace(build_request(values, fields), views=vreq,
                               include_tsdf=include_tsdf, fusion_ms=fusion_ms)


def request_from_raw(body: bytes, content_type: str, query: Mapping[str, str]) -> DetectRequest:
    """A raw body (application/octet-stream or application/x-npy) plus query fields."""
    fields = parse_fields(query, from_text=True)
    values = grid_from_npy(body) if content_type == "application/x-npy" else grid_from_bytes(body)
    return build_request(values, fields)


def grasp_json(g: Any) -> dict:
    px, py, pz = g.position
    qx, qy, qz, qw = g.orientation
    return {
        "pose": {"position": {"x": float(px), "y": float(py), "z": float(pz)},
                 "orientation": {"x": float(qx), "y": float(qy), "z": float(qz),
                                 "w": float(qw)}},
        "width": None if g.width is None else float(g.width),
        "quality": float(g.quality),
        "center": [int(c) for c in g.center],
        "sample": int(g.sample),
    }


def outcome_to_json(out: DetectOutcome) -> dict:
    """The REST response body."""
    body: dict[str, Any] = {
        "grasps": [grasp_json(g) for g in out.result.grasps],
        "model": {"name": out.model.name, "version": out.model.version,
                  "digest": out.model.digest},
        "timing_ms": {k: round(float(v), 3) for k, v in out.timing_ms.items()},
        "request_id": out.request_id,
    }
    if out.frame is not None:
        body["frame"] = out.frame
    if out.tsdf is not None:
        body["tsdf"] = views.tsdf_json(out.tsdf)
    mesh = out.result.mesh
    if mesh is not None:
        v = np.ascontiguousarray(mesh.vertices, dtype="<f4")
        f = np.ascontiguousarray(mesh.faces, dtype="<i4")
        body["mesh"] = {"num_vertices": int(v.shape[0]), "num_faces": int(f.shape[0]),
                        "vertices": base64.b64encode(v.tobytes()).decode(),
                        "faces": base64.b64encode(f.tobytes()).decode()}
    return body


# --- gRPC (vgiga.v1) ------------------------------------------------------------------


def request_from_proto(msg: vgiga_pb2.DetectRequest) -> DetectRequest:
    """A `vgiga.v1.DetectRequest`; proto3 `optional` tells an absent field from a zero."""
    raw: dict[str, Any] = {}
    for name in FIELDS:
        if msg.HasField(name):
            value = getattr(msg, name)
            raw[name] = (value.x, value.y, value.z) if name == "origin" else value
    fields = parse_fields(raw, from_text=False)
    if len(msg.views) or msg.HasField("workspace"):
        return request_from_views(views.views_from_proto(msg), fields, msg.include_tsdf,
                                  has_tsdf=msg.HasField("tsdf"))
    if not msg.HasField("tsdf"):
        raise invalid("tsdf", "is required (shape [40, 40, 40], dtype float32, 256000 bytes)")
    _check_shape_dtype(list(msg.tsdf.shape), msg.tsdf.dtype)
    return build_request(grid_from_bytes(msg.tsdf.data), fields)


def outcome_to_proto(out: DetectOutcome) -> vgiga_pb2.DetectResponse:
    resp = vgiga_pb2.DetectResponse(
        model=vgiga_pb2.ModelRef(name=out.model.name, version=out.model.version,
                                 digest=out.model.digest),
        request_id=out.request_id,
    )
    for g in out.result.grasps:
        pg = resp.grasps.add()
        pg.pose.position.x, pg.pose.position.y, pg.pose.position.z = (float(c) for c in g.position)
        o = pg.pose.orientation
        o.x, o.y, o.z, o.w = (float(c) for c in g.orientation)
        if g.width is not None:
            pg.width = float(g.width)
        pg.quality = float(g.quality)
        pg.center.extend(int(c) for c in g.center)
        pg.sample = int(g.sample)
    for k, v in out.timing_ms.items():
        resp.timing_ms[k] = round(float(v), 3)
    if out.frame is not None:
        resp.frame = out.frame
    if out.tsdf is not None:
        resp.tsdf.shape.extend(grid.SHAPE)
        resp.tsdf.dtype = TSDF_DTYPE
        resp.tsdf.data = np.ascontiguousarray(out.tsdf, dtype="<f4").tobytes()
    mesh = out.result.mesh
    if mesh is not None:
        v = np.ascontiguousarray(mesh.vertices, dtype="<f4")
        f = np.ascontiguousarray(mesh.faces, dtype="<i4")
        resp.mesh.vertices = v.tobytes()
        resp.mesh.faces = f.tobytes()
        resp.mesh.num_vertices = v.shape[0]
        resp.mesh.num_faces = f.shape[0]
    return resp


# --- request ids ----------------------------------------------------------------------


def check_request_id(value: str | None, new: Callable[[], str]) -> str:
    """The caller's request id (X-Request-Id / x-request-id metadata) or a new one."""
    if value is None or value == "":
        return new()
    if not _REQUEST_ID.match(value):
        raise ServiceError(ErrorKind.INVALID_ARGUMENT, "x-request-id: must be 1-128 letters, "
                           "digits or '._:-'", field="x-request-id")
    return value


def request_json_schema() -> dict:
    """JSON schema of the REST JSON body, built from `FIELDS` (for the OpenAPI docs)."""
    types = {"int": {"type": "integer"}, "float": {"type": "number"},
             "bool": {"type": "boolean"}, "str": {"type": "string"},
             "vec3": {"type": "array", "items": {"type": "number"}, "minItems": 3,
                      "maxItems": 3}}
    props: dict[str, Any] = {
        "tsdf": {
            "type": "object", "required": ["shape", "dtype", "data"],
            "additionalProperties": False,
            "description": "The 40^3 grid in the wire encoding: values (t + 1) / 2 in [0, 1], "
                           "0 = unobserved; [i, j, k] = [x, y, z], C order.",
            "properties": {
                "shape": {"type": "array", "items": {"type": "integer"},
                          "example": list(grid.SHAPE)},
                "dtype": {"type": "string", "enum": [TSDF_DTYPE]},
                "data": {"type": "string", "format": "byte",
                         "description": f"base64 of {TSDF_NBYTES} bytes of little-endian "
                                        "float32"},
            },
        },
    }
    for spec in FIELDS.values():
        p = dict(types[spec.kind], description=spec.description)
        if spec.default is not None:
            p["default"] = list(spec.default) if spec.kind == "vec3" else spec.default
        if spec.kind in ("int", "float"):
            if spec.lo is not None:
                p["exclusiveMinimum" if spec.lo_open else "minimum"] = spec.lo
            if spec.hi is not None:
                p["maximum"] = spec.hi
        props[spec.name] = p
    return {"type": "object", "required": ["tsdf"], "additionalProperties": False,
            "properties": props}
