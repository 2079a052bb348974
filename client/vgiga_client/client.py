"""`Client`: one interface to the vgiga service over REST (`vgiga_client.http`, standard
library) or gRPC (grpcio).

    from vgiga_client import Client
    with Client("http://localhost:8000") as c:          # or Client("grpc://localhost:50051")
        c.wait_ready(timeout=60)
        resp = c.detect(tsdf, max_grasps=5, seed=0)      # tsdf: (40, 40, 40) float32
        best = resp.grasps[0]                            # .position, .orientation, .quality

The TSDF is in the wire encoding of `vgiga_proto.grid` (values (t + 1) / 2 in [0, 1],
0 = unobserved, [i, j, k] = [x, y, z]). Results and exceptions are the same types for
both transports. The request's fields are those declared in `vgiga_proto.request.FIELDS`
(docs/api.md); the client checks each field's type there (numpy scalars and arrays are
taken as their values) and sends the same value on every transport; ranges are checked
by the server. A bad value raises `InvalidRequest` naming the field either way.
"""

from __future__ import annotations

import base64
import io
import json
import time
import urllib.parse
from collections.abc import Callable
from typing import Any, TypeVar

import grpc
import numpy as np

from vgiga_client import errors
from vgiga_client.http import HttpSession, Reply
from vgiga_client.types import (
    DepthView,
    DetectResponse,
    Grasp,
    Mesh,
    ModelInfo,
    ModelList,
    ModelRef,
    ModelVersionInfo,
    Quaternion,
    RejectedVersion,
    ReloadResult,
    Vec3,
    VersionChange,
)
from vgiga_proto import oip_pb2, oip_pb2_grpc, vgiga_pb2, vgiga_pb2_grpc
from vgiga_proto.png import png_header
from vgiga_proto.request import FIELDS, KINDS, FieldError, plain_value

T = TypeVar("T")
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1  # the wire type of the integer fields (gRPC)


def _bad(name: str, what: str, value: Any) -> errors.InvalidRequest:
    return errors.InvalidRequest(f"{name}: must be {what}, got {value!r}",
                                 code="invalid_argument", field=name)


def _field_value(name: str, value: Any) -> Any:
    """One detect field as the plain Python value of its wire type (the server's words
    for a wrong type)."""
    spec = FIELDS[name]
    try:
        value = plain_value(spec, value)
    except FieldError as exc:
        raise errors.InvalidRequest(str(exc), code="invalid_argument", field=exc.field) from None
    if spec.kind == "int" and not INT64_MIN <= value <= INT64_MAX:
        bound = f"<= {INT64_MAX}" if value > INT64_MAX else f">= {INT64_MIN}"
        raise errors.InvalidRequest(f"{name}: must be {bound}, got {value!r}",
                                    code="invalid_argument", field=name)
    return value


def _check_timeout(timeout: Any) -> float | None:
    if timeout is None:
        return None
    if isinstance(timeout, bool) or not isinstance(timeout, int | float | np.number):
        raise TypeError(f"timeout must be a number of seconds, got {timeout!r}")
    if not timeout > 0:  # also NaN: a deadline that has already passed
        raise errors.DeadlineExceeded(f"timeout={timeout!r} s: the deadline passed before "
                                      "the request was sent", code="deadline_exceeded")
    return float(timeout)


def _wire_text(value: Any) -> str:
    """A field's value as query-string text that the server parses back to the same
    value (repr of a float round-trips exactly)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(repr(c) for c in value)
    return repr(value) if isinstance(value, float) else str(value)


def _as_grid(tsdf: Any) -> np.ndarray:
    arr = np.asarray(tsdf)
    if arr.dtype.kind != "f":
        raise errors.InvalidRequest(f"tsdf.dtype: must be a float array, got {arr.dtype}",
                                    code="invalid_argument", field="tsdf.dtype")
    return np.ascontiguousarray(arr, dtype="<f4")


def _grasp_from_json(g: dict) -> Grasp:
    p, o = g["pose"]["position"], g["pose"]["orientation"]
    return Grasp(Vec3(p["x"], p["y"], p["z"]), Quaternion(o["x"], o["y"], o["z"], o["w"]),
                 g["width"], g["quality"], tuple(g["center"]), g["sample"])


def _mesh(vertices: bytes, faces: bytes) -> Mesh:
    return Mesh(np.frombuffer(vertices, dtype="<f4").reshape(-1, 3),
                np.frombuffer(faces, dtype="<i4").reshape(-1, 3))


def _response_from_json(d: dict) -> DetectResponse:
    m = d["model"]
    mesh = None
    if d.get("mesh"):
        mesh = _mesh(base64.b64decode(d["mesh"]["vertices"]), base64.b64decode(d["mesh"]["faces"]))
    tsdf = None
    if d.get("tsdf"):
        tsdf = np.frombuffer(base64.b64decode(d["tsdf"]["data"]), dtype="<f4").reshape(
            d["tsdf"]["shape"])
    return DetectResponse([_grasp_from_json(g) for g in d["grasps"]],
                          ModelRef(m["name"], int(m["version"]), m["digest"]),
                          dict(d.get("timing_ms", {})), d.get("request_id", ""), mesh,
                          d.get("frame"), tsdf)


def _response_from_proto(r: vgiga_pb2.DetectResponse) -> DetectResponse:
    grasps = []
    for g in r.grasps:
        p, o = g.pose.position, g.pose.orientation
        grasps.append(Grasp(Vec3(p.x, p.y, p.z), Quaternion(o.x, o.y, o.z, o.w),
                            g.width if g.HasField("width") else None, g.quality,
                            tuple(g.center), g.sample))
    mesh = _mesh(r.mesh.vertices, r.mesh.faces) if r.HasField("mesh") else None
    tsdf = (np.frombuffer(r.tsdf.data, dtype="<f4").reshape(tuple(r.tsdf.shape))
            if r.HasField("tsdf") else None)
    return DetectResponse(grasps, ModelRef(r.model.name, r.model.version, r.model.digest),
                          dict(r.timing_ms), r.request_id, mesh,
                          r.frame if r.HasField("frame") else None, tsdf)


def _version_from_json(v: dict) -> ModelVersionInfo:
    return ModelVersionInfo(int(v["version"]), v["digest"], v["predicts_width"],
                            v["stochastic"], v.get("card", {}), v.get("config", {}))


def _model_from_json(d: dict) -> ModelInfo:
    return ModelInfo(d["name"], int(d["latest_version"]), d["is_default"],
                     [_version_from_json(v) for v in d["versions"]])


def _model_from_proto(m: vgiga_pb2.ModelInfo) -> ModelInfo:
    return ModelInfo(m.name, m.latest_version, m.is_default, [
        ModelVersionInfo(v.version, v.digest, v.predicts_width, v.stochastic,
                         json.loads(v.card_json or "{}"), json.loads(v.config_json or "{}"))
        for v in m.versions])


def _pose(value: Any, name: str) -> dict:
    """A pose as the wire's {"position": {x, y, z}, "orientation": {x, y, z, w}}, from that
    form or from a pair (xyz, xyzw) of sequences or arrays."""
    if isinstance(value, dict) and set(value) == {"position", "orientation"}:
        pos, rot = value["position"], value["orientation"]
        if isinstance(pos, dict) and isinstance(rot, dict):
            try:
                return {"position": {k: float(pos[k]) for k in "xyz"},
                        "orientation": {k: float(rot[k]) for k in "xyzw"}}
            except (KeyError, TypeError, ValueError):
                pass
        value = (pos, rot)
    try:
        p, q = (np.asarray(v, dtype=np.float64) for v in value)
    except (TypeError, ValueError):
        p = q = np.zeros(0)
    if p.shape != (3,) or q.shape != (4,):
        raise _bad(name, "a pose: {'position': {x, y, z}, 'orientation': {x, y, z, w}} or "
                   "(xyz, xyzw)", value)
    return {"position": dict(zip("xyz", map(float, p), strict=True)),
            "orientation": dict(zip("xyzw", map(float, q), strict=True))}


def _image(view: DepthView, where: str) -> tuple[str, dict, bytes]:
    """(kind "depth" or "points", {shape, dtype, encoding}, the bytes) of one view."""
    if (view.depth is None) == (view.points is None):
        raise errors.InvalidRequest(f"{where}.depth: give exactly one of depth or points",
                                    code="invalid_argument", field=f"{where}.depth")
    if view.points is not None:
        arr = np.asarray(view.points)
        if arr.dtype.kind != "f":
            raise _bad(f"{where}.points", "a float array (H, W, 3) in metres", arr.dtype)
        return "points", {"shape": list(arr.shape), "dtype": "float32", "encoding": "raw"}, \
            np.ascontiguousarray(arr, dtype="<f4").tobytes()
    if isinstance(view.depth, bytes | bytearray):
        data = bytes(view.depth)
        try:
            width, height, _, _ = png_header(data)
        except ValueError:
            raise _bad(f"{where}.depth", "an array or the bytes of a 16-bit PNG file",
                       data[:16]) from None
        return "depth", {"shape": [height, width], "dtype": "uint16", "encoding": "png"}, data
    arr = np.asarray(view.depth)
    if arr.dtype == np.uint16:
        return "depth", {"shape": list(arr.shape), "dtype": "uint16", "encoding": "raw"}, \
            np.ascontiguousarray(arr, dtype="<u2").tobytes()
    if arr.dtype.kind != "f":
        raise _bad(f"{where}.depth", "float32 metres or uint16 (with depth_scale)", arr.dtype)
    return "depth", {"shape": list(arr.shape), "dtype": "float32", "encoding": "raw"}, \
        np.ascontiguousarray(arr, dtype="<f4").tobytes()


def _views_fields(views: Any, workspace: Any, frame: str | None,
                  include_tsdf: bool | None) -> tuple[list[tuple[str, dict, bytes, DepthView]],
                                                      dict, dict]:
    """Checked parts of a depth request: (per view: kind, image header, bytes, view), the
    workspace pose and the other depth fields."""
    if isinstance(views, DepthView):
        views = [views]
    if not isinstance(views, list | tuple) or not all(isinstance(v, DepthView) for v in views):
        raise _bad("views", "a list of DepthView", views)
    parts = [(*_image(v, f"views[{i}]"), v) for i, v in enumerate(views)]
    extra: dict[str, Any] = {}
    if frame is not None:
        extra["frame"] = frame
    if include_tsdf is not None:
        if not isinstance(include_tsdf, bool | np.bool_):
            raise _bad("include_tsdf", "true or false", include_tsdf)
        extra["include_tsdf"] = bool(include_tsdf)
    return parts, _pose(workspace, "workspace"), extra


def _quote(name: str) -> str:
    return urllib.parse.quote(name, safe="")


class _Rest:
    def __init__(self, url: str, encoding: str, timeout: float) -> None:
        if encoding not in ("binary", "json"):
            raise ValueError(f"encoding must be 'binary' or 'json', got {encoding!r}")
        self.encoding = encoding
        self.http = HttpSession(url, timeout)

    def close(self) -> None:
        self.http.close()

    def _call(self, method: str, path: str, timeout: float | None = None, *,
              body: bytes | None = None, params: dict[str, str] | None = None,
              headers: dict[str, str] | None = None) -> Reply:
        # The server enforces the deadline and answers 504; the socket waits a little
        # longer so that answer, not a local timeout, is what the caller sees.
        r = self.http.request(method, path, body=body, params=params, headers=headers,
                              timeout=None if timeout is None else timeout + 1.0)
        if r.status >= 400:
            raise self._error(r)
        if r.status >= 300:  # the client follows no redirect: not a vgiga answer
            where = r.headers.get("location")
            raise errors.ServerError(f"HTTP {r.status} from {path}"
                                     + (f" (redirect to {where})" if where else ""),
                                     code="internal", request_id=r.headers.get("x-request-id"))
        return r

    @staticmethod
    def _read(r: Reply, parse: Callable[[Any], T]) -> T:
        """`parse` of the answer's JSON; an answer that is not the expected JSON (a proxy's
        page, another service) raises ServerError saying so."""
        try:
            return parse(r.json())
        except (ValueError, KeyError, TypeError, AttributeError, IndexError) as exc:
            raise errors.ServerError(
                f"cannot read the server's answer (HTTP {r.status}, "
                f"{r.headers.get('content-type', 'no content type')}): {type(exc).__name__}: "
                f"{exc}; is this a vgiga server?", code="internal",
                request_id=r.headers.get("x-request-id")) from None

    @staticmethod
    def _error(r: Reply) -> errors.VgigaError:
        code = errors.BY_HTTP_STATUS.get(r.status, "internal")
        message, field, rid = f"HTTP {r.status}", None, r.headers.get("x-request-id")
        try:
            body = r.json()
        except ValueError:
            body = None
        if isinstance(body, dict) and isinstance(body.get("error"), dict):
            e = body["error"]
            code, message, field = e.get("code", code), e.get("message", message), e.get("field")
            rid = body.get("request_id") or rid
        elif r.content:
            message = f"HTTP {r.status}: {r.text[:200]}"
        retry = r.headers.get("retry-after")
        cls = errors.BY_CODE.get(code, errors.ServerError)
        return cls(message, code=code, field=field, request_id=rid,
                   retry_after=float(retry) if retry and retry.replace(".", "").isdigit()
                   else None)

    def detect(self, grid: np.ndarray, fields: dict, timeout: float | None,
               request_id: str | None) -> DetectResponse:
        headers = {}
        if timeout is None:
            timeout = self.http.timeout  # the client's default deadline, as on gRPC
        # the server takes milliseconds > 0; a deadline under 1 us is sent as 1 us
        headers["X-Timeout-Ms"] = f"{max(timeout * 1000.0, 0.001):.3f}"
        if request_id:
            headers["X-Request-Id"] = request_id
        if self.encoding == "json":
            body = dict(fields, tsdf={"shape": list(grid.shape), "dtype": "float32",
                                      "data": base64.b64encode(grid.tobytes()).decode()})
            headers["Content-Type"] = "application/json"
            r = self._call("POST", "/detect", timeout, body=json.dumps(body).encode(),
                           headers=headers)
        else:
            buf = io.BytesIO()
            np.save(buf, grid, allow_pickle=False)
            params = {k: _wire_text(v) for k, v in fields.items()}
            headers["Content-Type"] = "application/x-npy"
            r = self._call("POST", "/detect", timeout, body=buf.getvalue(), params=params,
                           headers=headers)
        return self._read(r, _response_from_json)

    def detect_views(self, parts: list, workspace: dict, fields: dict, timeout: float | None,
                     request_id: str | None) -> DetectResponse:
        views = []
        for i, (kind, head, data, v) in enumerate(parts):
            view = {kind: dict(head, data=base64.b64encode(data).decode()),
                    "intrinsics": v.intrinsics,
                    "camera_pose": _pose(v.camera_pose, f"views[{i}].camera_pose")}
            if v.depth_scale is not None:
                view["depth_scale"] = v.depth_scale
            views.append(view)
        body = dict(fields, views=views, workspace=workspace)
        headers = {"Content-Type": "application/json",
                   "X-Timeout-Ms": f"{max((timeout or self.http.timeout) * 1000.0, 0.001):.3f}"}
        if request_id:
            headers["X-Request-Id"] = request_id
        r = self._call("POST", "/detect", timeout, body=json.dumps(body).encode(),
                       headers=headers)
        return self._read(r, _response_from_json)

    def models(self) -> ModelList:
        return self._read(self._call("GET", "/models"), lambda d: ModelList(
            [_model_from_json(m) for m in d["models"]], d.get("default_model"),
            list(d.get("loading", [])),
            [RejectedVersion(r["name"], r["version"], r.get("reason", ""))
             for r in d.get("rejected", [])],
            [(f["name"], f["folder"]) for f in d.get("skipped_folders", [])]))

    def model(self, name: str) -> ModelInfo:
        return self._read(self._call("GET", f"/models/{_quote(name)}"), _model_from_json)

    def reload(self, name: str, token: str | None) -> ReloadResult:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        r = self._call("POST", f"/models/{_quote(name)}/reload", headers=headers)

        def parse(d: dict) -> ReloadResult:
            info = d.get("model")
            return ReloadResult(_model_from_json(info) if info and info.get("versions")
                                else None,
                                [VersionChange(c["version"], c["status"], c.get("reason", ""))
                                 for c in d["changes"]])
        return self._read(r, parse)

    def ready(self) -> bool:
        try:
            return self.http.request("GET", "/readyz", timeout=2.0).status == 200
        except errors.VgigaError:
            return False


def _pose_proto(pose: dict) -> vgiga_pb2.Pose:
    return vgiga_pb2.Pose(position=vgiga_pb2.Vec3(**pose["position"]),
                          orientation=vgiga_pb2.Quaternion(**pose["orientation"]))


class _Grpc:
    def __init__(self, target: str, timeout: float) -> None:
        self.timeout = timeout
        self.target = target
        self.channel = grpc.insecure_channel(target, options=[
            ("grpc.max_receive_message_length", 64 * 1024 * 1024),
            ("grpc.max_send_message_length", 64 * 1024 * 1024)])
        self.stub = vgiga_pb2_grpc.GraspDetectionStub(self.channel)
        self.oip = oip_pb2_grpc.GRPCInferenceServiceStub(self.channel)

    def close(self) -> None:
        self.channel.close()

    def _call(self, fn: Callable[..., T], request: Any, timeout: float | None = None,
              metadata: list[tuple[str, str]] | None = None) -> T:
        try:
            return fn(request, timeout=self.timeout if timeout is None else timeout,
                      metadata=metadata or None)
        except grpc.RpcError as exc:
            raise self._error(exc) from None

    def _error(self, exc: grpc.RpcError) -> errors.VgigaError:
        status = exc.code()
        trailers = dict(exc.trailing_metadata() or ())
        code = trailers.get("vgiga-error-code") or errors.BY_GRPC_STATUS.get(status.name,
                                                                           "internal")
        retry = trailers.get("retry-after")
        message = exc.details() or status.name
        if status == grpc.StatusCode.UNAVAILABLE and "vgiga-error-code" not in trailers:
            return errors.ConnectionFailed(f"cannot reach {self.target}: {message}",
                                           code="unavailable")
        cls = errors.BY_CODE.get(code, errors.ServerError)
        return cls(message, code=code, field=trailers.get("vgiga-error-field"),
                   retry_after=float(retry) if retry else None)

    def detect(self, grid: np.ndarray, fields: dict, timeout: float | None,
               request_id: str | None) -> DetectResponse:
        req = vgiga_pb2.DetectRequest(tsdf=vgiga_pb2.Tsdf(shape=list(grid.shape),
                                                          dtype="float32", data=grid.tobytes()))
        for k, v in fields.items():  # checked by `_field_value`: the wire's types
            KINDS[FIELDS[k].kind].to_proto(req, k, v)
        md = [("x-request-id", request_id)] if request_id else None
        return _response_from_proto(self._call(self.stub.Detect, req, timeout, md))

    def detect_views(self, parts: list, workspace: dict, fields: dict, timeout: float | None,
                     request_id: str | None) -> DetectResponse:
        req = vgiga_pb2.DetectRequest(workspace=_pose_proto(workspace))
        for i, (kind, head, data, v) in enumerate(parts):
            pv = req.views.add()
            getattr(pv, kind).CopyFrom(vgiga_pb2.Image(shape=head["shape"], dtype=head["dtype"],
                                                       encoding=head["encoding"], data=data))
            if v.depth_scale is not None:
                pv.depth_scale = v.depth_scale
            try:
                pv.intrinsics.CopyFrom(vgiga_pb2.Intrinsics(**v.intrinsics))
            except (TypeError, ValueError, AttributeError) as exc:
                raise _bad(f"views[{i}].intrinsics", "{fx, fy, cx, cy, width, height} "
                           f"({exc})", v.intrinsics) from None
            pv.camera_pose.CopyFrom(_pose_proto(_pose(v.camera_pose,
                                                      f"views[{i}].camera_pose")))
        for k, val in fields.items():
            setattr(req, k, val)
        md = [("x-request-id", request_id)] if request_id else None
        return _response_from_proto(self._call(self.stub.Detect, req, timeout, md))

    def models(self) -> ModelList:
        r = self._call(self.stub.ListModels, vgiga_pb2.ListModelsRequest())
        return ModelList([_model_from_proto(m) for m in r.models], r.default_model or None,
                         list(r.loading),
                         [RejectedVersion(x.name, x.version, x.reason) for x in r.rejected],
                         [(f.name, f.folder) for f in r.skipped_folders])

    def model(self, name: str) -> ModelInfo:
        return _model_from_proto(self._call(self.stub.GetModel,
                                            vgiga_pb2.GetModelRequest(name=name)))

    def reload(self, name: str, token: str | None) -> ReloadResult:
        md = [("authorization", f"Bearer {token}")] if token else None
        r = self._call(self.stub.ReloadModel, vgiga_pb2.ReloadModelRequest(name=name),
                       metadata=md)
        return ReloadResult(_model_from_proto(r.model) if r.HasField("model") else None,
                            [VersionChange(c.version, c.status, c.reason) for c in r.changes])

    def ready(self) -> bool:
        try:
            return self.oip.ServerReady(oip_pb2.ServerReadyRequest(), timeout=2.0).ready
        except grpc.RpcError:
            return False


class Client:
    """A vgiga server over REST or gRPC.

    url: "http://host:port" (REST) or "grpc://host:port" / "host:port" with
    transport="grpc". encoding (REST only): "binary" sends the grid as a .npy body,
    "json" as base64 in JSON. timeout: default per-call deadline (s). retries: how often
    to retry a request the server refused as `Unavailable` (overload, draining), waiting
    what it asked (Retry-After) or an exponential backoff. token: control token (reload).
    """

    def __init__(self, url: str, transport: str | None = None, *, encoding: str = "binary",
                 timeout: float = 30.0, retries: int = 0, token: str | None = None) -> None:
        if transport is None:
            transport = "grpc" if url.startswith("grpc://") else "rest"
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
        scheme = url.split("://", 1)[0].lower() if "://" in url else None
        if scheme not in (None, "http", "https", "grpc"):
            raise ValueError(f"{url!r}: unknown scheme {scheme!r}; use http://host:port "
                             "(REST) or grpc://host:port (gRPC)")
        self.transport = transport
        self.retries = retries
        self.token = token
        self._closed = False
        if transport == "rest":
            if scheme == "grpc":
                raise ValueError(f"{url!r} is a gRPC URL but transport='rest': pass "
                                 "http://host:port, or transport='grpc'")
            if scheme is None:
                url = f"http://{url}"
            self._t: _Rest | _Grpc = _Rest(url, encoding, timeout)
        elif transport == "grpc":
            if url.startswith(("http://", "https://")):
                raise ValueError(f"{url!r} is an HTTP URL; the gRPC server listens on its own "
                                 "port: pass grpc://host:port")
            self._t = _Grpc(url.removeprefix("grpc://"), timeout)
        else:
            raise ValueError(f"transport must be 'rest' or 'grpc', got {transport!r}")

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._closed = True
        self._t.close()

    def _retrying(self, call: Callable[[], T]) -> T:
        self._check_open()
        for attempt in range(self.retries + 1):
            try:
                return call()
            except errors.Unavailable as exc:
                if attempt == self.retries:
                    raise
                time.sleep(exc.retry_after if exc.retry_after else 0.1 * 2**attempt)
        raise AssertionError("unreachable")

    def detect(self, tsdf: np.ndarray, *, timeout: float | None = None,
               request_id: str | None = None, **fields: Any) -> DetectResponse:
        """Ranked grasps for one (40, 40, 40) TSDF grid.

        `fields`: the request fields of `vgiga_proto.request.FIELDS` (docs/api.md):
        origin, voxel_size, model, version, num_samples, max_grasps, min_quality,
        temperature, seed, include_mesh; None or absent leaves a field at the server's
        default. An unknown name is a TypeError."""
        unknown = [k for k in fields if k not in FIELDS]
        if unknown:
            raise TypeError(f"detect() got an unexpected keyword argument {unknown[0]!r} "
                            f"(the request fields are {', '.join(FIELDS)})")
        grid = _as_grid(tsdf)
        fields = {k: _field_value(k, v) for k, v in fields.items() if v is not None}
        timeout = _check_timeout(timeout)
        return self._retrying(lambda: self._t.detect(grid, fields, timeout, request_id))

    def detect_views(self, views: DepthView | list[DepthView], workspace: Any, *,
                     frame: str | None = None, include_tsdf: bool | None = None,
                     timeout: float | None = None, request_id: str | None = None,
                     **fields: Any) -> DetectResponse:
        """Ranked grasps from depth views, fused by the server (docs/api.md, "Detect from
        depth"). `workspace`: the pose of the grid's corner (voxel (0, 0, 0)'s outer
        corner) in your frame, the same frame as every view's camera_pose; the table must
        lie at z = 0.05 m in the 0.3 m cube. Grasps come back in your frame (`frame` names
        it, echoed in the response); `include_tsdf` returns the fused grid. `fields`: the
        request fields of `detect` but origin and voxel_size (the workspace places the
        grid)."""
        unknown = [k for k in fields if k not in FIELDS or FIELDS[k].target == "volume"]
        if unknown:
            raise TypeError(f"detect_views() got an unexpected keyword argument "
                            f"{unknown[0]!r} (the workspace pose places the grid)")
        parts, ws, extra = _views_fields(views, workspace, frame, include_tsdf)
        fields = {**extra, **{k: _field_value(k, v) for k, v in fields.items() if v is not None}}
        timeout = _check_timeout(timeout)
        return self._retrying(lambda: self._t.detect_views(parts, ws, fields, timeout,
                                                           request_id))

    def models(self) -> ModelList:
        return self._retrying(self._t.models)

    def model(self, name: str) -> ModelInfo:
        return self._retrying(lambda: self._t.model(name))

    def reload(self, name: str) -> ReloadResult:
        """Control: load, warm and verify new versions of `name` (needs the token)."""
        self._check_open()
        return self._t.reload(name, self.token)

    def ready(self) -> bool:
        self._check_open()
        return self._t.ready()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError("this Client is closed")

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Block until the server is ready; raises Unavailable after `timeout` s."""
        self._check_open()
        end = time.monotonic() + timeout
        delay = 0.05
        while not self._t.ready():
            if time.monotonic() > end:
                raise errors.Unavailable(f"server not ready after {timeout:g} s",
                                         code="unavailable")
            time.sleep(delay)
            delay = min(delay * 2, 1.0)
