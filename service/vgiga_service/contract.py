"""The service's side of the detect contract: wire forms to one `DetectRequest`, and one
`DetectOutcome` back to wire forms.

The request's fields (types, defaults, ranges) and the TSDF grid's checks are declared
once, in `vgiga_proto.request`; every transport's decoder here and in `oip` reads them,
so a field has one range, one default and one error message wherever it arrives from.
A `FieldError` they raise is answered as 422 / INVALID_ARGUMENT naming the field
(`fields_checked`). Results stay the detector's arrays until an encoder here writes
them in a transport's form.

Frames and units: see `vgiga_proto.grid`. The TSDF is a (40, 40, 40) float32 grid in the
wire encoding (values in [0, 1], 0 = unobserved), [i, j, k] = [x, y, z], C order;
`origin` (m) is the corner of voxel (0, 0, 0) in the caller's frame and grasps come back
in that frame.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import json
import re
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgiga.grasps import DetectParams, DetectResult, TsdfVolume
from vgiga_proto import grid, request, vgiga_pb2
from vgiga_proto.request import FIELDS, INPUT_FIELDS, TSDF_DTYPE, TSDF_NBYTES, FieldError
from vgiga_service import views
from vgiga_service.errors import ErrorKind, ServiceError, invalid

__all__ = ["FIELDS", "TSDF_DTYPE", "TSDF_NBYTES", "DetectOutcome", "DetectRequest",
           "ModelRef", "build_request", "fields_checked", "parse_fields", "parse_json",
           "parse_version", "request_json_schema"]

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$")


@contextmanager
def fields_checked() -> Iterator[None]:
    """A `FieldError` raised inside is the service's 422 / INVALID_ARGUMENT naming the
    field, with the same message (a `with` block, or a decorator: `@fields_checked()`)."""
    try:
        yield
    except FieldError as exc:
        raise invalid(exc.field, exc.problem) from None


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
    frame: str | None = None  # depth requests: the caller frame the grasps are in
    tsdf: np.ndarray | None = None  # depth requests with include_tsdf: the fused grid


# --- fields -------------------------------------------------------------------------


def parse_fields(raw: Mapping[str, Any], *, from_text: bool, where: str = "") -> dict[str, Any]:
    """`vgiga_proto.request.parse_fields`, its errors as the service's."""
    with fields_checked():
        return request.parse_fields(raw, from_text=from_text, where=where)


def parse_version(text: str | None) -> int | None:
    """A version given as text (OIP URLs and messages); empty = the latest."""
    if not text:
        return None
    return parse_fields({"version": text}, from_text=True)["version"]


def build_request(values: np.ndarray, fields: Mapping[str, Any]) -> DetectRequest:
    """Combine a checked TSDF grid and validated fields into a DetectRequest: each field
    goes where its declaration's `target` says; absent ones take their defaults there."""
    by_target: dict[str, dict[str, Any]] = {"volume": {}, "params": {}, "route": {}}
    for name, value in fields.items():
        by_target[FIELDS[name].target][name] = value
    return DetectRequest(volume=TsdfVolume(values=values, **by_target["volume"]),
                         params=DetectParams(**by_target["params"]), **by_target["route"])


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


# --- REST JSON ------------------------------------------------------------------------


@fields_checked()
def request_from_json(body: Any) -> DetectRequest:
    """A parsed JSON body: {"tsdf": {"shape", "dtype", "data" (base64)}, ...fields}."""
    if not isinstance(body, dict):
        raise invalid("body", f"must be a JSON object, got {type(body).__name__}")
    if "views" in body or "workspace" in body:
        fields = parse_fields({k: v for k, v in body.items() if k not in INPUT_FIELDS},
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
    request.check_header(tsdf["shape"], tsdf["dtype"])
    if not isinstance(tsdf["data"], str):
        raise invalid("tsdf.data", "must be a base64 string")
    try:
        data = base64.b64decode(tsdf["data"], validate=True)
    except (binascii.Error, ValueError):
        raise invalid("tsdf.data", "is not valid base64") from None
    return build_request(request.grid_from_bytes(data), fields)


def request_from_views(vreq: views.ViewRequest, fields: Mapping[str, Any], include_tsdf: bool,
                       has_tsdf: bool = False) -> DetectRequest:
    """Fuse checked views into the grid (in the workspace's frame, origin 0) and combine
    it with the validated fields; the service turns the grasps into the caller's frame."""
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


@fields_checked()
def request_from_raw(body: bytes, content_type: str, query: Mapping[str, str]) -> DetectRequest:
    """A raw body (application/octet-stream or application/x-npy) plus query fields."""
    fields = parse_fields(query, from_text=True)
    values = (request.grid_from_npy(body) if content_type == "application/x-npy"
              else request.grid_from_bytes(body))
    return build_request(values, fields)


def wire_mesh(result: DetectResult) -> tuple[np.ndarray, np.ndarray] | None:
    """The result's mesh as little-endian float32 vertices (V, 3) and int32 faces (F, 3)."""
    mesh = result.mesh
    if mesh is None:
        return None
    return (np.ascontiguousarray(mesh.vertices, dtype="<f4"),
            np.ascontiguousarray(mesh.faces, dtype="<i4"))


def _rows(result: DetectResult) -> Iterator[tuple[list, list, float | None, float, list, int]]:
    """The result's arrays row by row as plain Python values (one conversion per array)."""
    n = len(result)
    widths = [None] * n if result.widths is None else result.widths.tolist()
    return zip(result.positions.tolist(), result.orientations.tolist(), widths,
               result.qualities.tolist(), result.centers.tolist(), result.samples.tolist(),
               strict=True)


def _timing(out: DetectOutcome) -> dict[str, float]:
    return {k: round(float(v), 3) for k, v in out.timing_ms.items()}


def outcome_to_json(out: DetectOutcome) -> dict:
    """The REST response body."""
    body: dict[str, Any] = {
        "grasps": [{"pose": {"position": {"x": p[0], "y": p[1], "z": p[2]},
                             "orientation": {"x": o[0], "y": o[1], "z": o[2], "w": o[3]}},
                    "width": w, "quality": q, "center": c, "sample": s}
                   for p, o, w, q, c, s in _rows(out.result)],
        "model": {"name": out.model.name, "version": out.model.version,
                  "digest": out.model.digest},
        "timing_ms": _timing(out),
        "request_id": out.request_id,
    }
    if out.frame is not None:
        body["frame"] = out.frame
    if out.tsdf is not None:
        body["tsdf"] = views.tsdf_json(out.tsdf)
    mesh = wire_mesh(out.result)
    if mesh is not None:
        v, f = mesh
        body["mesh"] = {"num_vertices": int(v.shape[0]), "num_faces": int(f.shape[0]),
                        "vertices": base64.b64encode(v.tobytes()).decode(),
                        "faces": base64.b64encode(f.tobytes()).decode()}
    return body


# --- gRPC (vgiga.v1) ------------------------------------------------------------------


@fields_checked()
def request_from_proto(msg: vgiga_pb2.DetectRequest) -> DetectRequest:
    """A `vgiga.v1.DetectRequest`; proto3 `optional` tells an absent field from a zero."""
    raw: dict[str, Any] = {}
    for name, spec in FIELDS.items():
        if msg.HasField(name):
            value = getattr(msg, name)
            raw[name] = request.KINDS[spec.kind].from_proto(value)
    fields = parse_fields(raw, from_text=False)
    if len(msg.views) or msg.HasField("workspace"):
        return request_from_views(views.views_from_proto(msg), fields, msg.include_tsdf,
                                  has_tsdf=msg.HasField("tsdf"))
    if not msg.HasField("tsdf"):
        raise invalid("tsdf", "is required (shape [40, 40, 40], dtype float32, 256000 bytes)")
    request.check_header(list(msg.tsdf.shape), msg.tsdf.dtype)
    return build_request(request.grid_from_bytes(msg.tsdf.data), fields)


def outcome_to_proto(out: DetectOutcome) -> vgiga_pb2.DetectResponse:
    resp = vgiga_pb2.DetectResponse(
        model=vgiga_pb2.ModelRef(name=out.model.name, version=out.model.version,
                                 digest=out.model.digest),
        request_id=out.request_id,
    )
    for p, o, w, q, c, smp in _rows(out.result):
        pg = resp.grasps.add()
        pos, rot = pg.pose.position, pg.pose.orientation
        pos.x, pos.y, pos.z = p
        rot.x, rot.y, rot.z, rot.w = o
        if w is not None:
            pg.width = w
        pg.quality = q
        pg.center.extend(c)
        pg.sample = smp
    for k, v in _timing(out).items():
        resp.timing_ms[k] = v
    if out.frame is not None:
        resp.frame = out.frame
    if out.tsdf is not None:
        resp.tsdf.shape.extend(grid.SHAPE)
        resp.tsdf.dtype = TSDF_DTYPE
        resp.tsdf.data = np.ascontiguousarray(out.tsdf, dtype="<f4").tobytes()
    mesh = wire_mesh(out.result)
    if mesh is not None:
        v, f = mesh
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
        p = dict(request.KINDS[spec.kind].json_schema, description=spec.description)
        if spec.default is not None:
            p["default"] = list(spec.default) if spec.kind == "vec3" else spec.default
        if request.KINDS[spec.kind].ranged:
            if spec.lo is not None:
                p["exclusiveMinimum" if spec.lo_open else "minimum"] = spec.lo
            if spec.hi is not None:
                p["maximum"] = spec.hi
        props[spec.name] = p
    return {"type": "object", "required": ["tsdf"], "additionalProperties": False,
            "properties": props}
