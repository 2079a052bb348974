"""REST transport (FastAPI): `/detect`, the model endpoints, health, metrics, and the
Open Inference Protocol's REST routes under `/v2`. Routes only translate: parsing and
validation are `contract` / `oip`, serving is `app.Service`."""

from __future__ import annotations

import json
import math
import time
import zlib
from collections.abc import Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST
from starlette.exceptions import HTTPException as StarletteHTTPException

import vgiga
from vgiga_service import oip
from vgiga_service.app import Call, Service, new_request_id, rejected_error
from vgiga_service.contract import (
    FIELDS,
    TSDF_NBYTES,
    DetectOutcome,
    DetectRequest,
    check_request_id,
    outcome_to_json,
    parse_json,
    parse_version,
    request_from_json,
    request_from_raw,
    request_json_schema,
)
from vgiga_service.errors import ErrorKind, ServiceError, invalid
from vgiga_service.schemas import DetectResponse, ErrorBody
from vgiga_service.viewer import add_viewer

RAW_TYPES = ("application/octet-stream", "application/x-npy")
OIP_HEADER_LENGTH = "inference-header-content-length"
_ERRORS = {s: {"model": ErrorBody} for s in (404, 413, 415, 422, 503, 504)}


class _Metrics:
    """ASGI middleware: in-flight gauge and requests by route template, status and model
    version (the version a handler left in `request.state.model`)."""

    def __init__(self, app: Any, service: Service) -> None:
        self.app = app
        self.metrics = service.metrics

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = {"code": 500}

        async def send_wrapper(message: dict) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        self.metrics.in_flight.inc()
        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            self.metrics.in_flight.dec()
            route = scope.get("route")
            model = scope.get("state", {}).get("model")
            self.metrics.count("http", getattr(route, "path", "unmatched"), status["code"],
                               model.name if model else "", model.version if model else "")


def _media_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, gunzipped when Content-Encoding says so, at most `limit` bytes
    before and after decompression (so a gzip bomb is refused, not inflated)."""
    too_large = ServiceError(ErrorKind.TOO_LARGE, f"request body is larger than the limit of "
                             f"{limit} bytes (VGIGA_MAX_BODY_BYTES)", field="body")
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise too_large
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise too_large
        chunks.append(chunk)
    body = b"".join(chunks)
    encoding = request.headers.get("content-encoding", "identity").strip().lower()
    if encoding == "gzip":
        d = zlib.decompressobj(16 + zlib.MAX_WBITS)
        try:
            body = d.decompress(body, limit + 1)
        except zlib.error as exc:
            raise invalid("body", f"Content-Encoding is gzip but the body is not ({exc})") from None
        if len(body) > limit or d.unconsumed_tail:
            raise too_large
        if not d.eof:
            raise invalid("body", "the gzip stream is truncated")
        if d.unused_data:
            raise invalid("body", f"{len(d.unused_data)} bytes follow the gzip stream (send "
                          "one gzip member and nothing after it)")
    elif encoding not in ("identity", ""):
        raise ServiceError(ErrorKind.UNSUPPORTED_MEDIA_TYPE, f"Content-Encoding {encoding!r} "
                           "is not supported (use gzip or none)", field="Content-Encoding")
    return body


async def client_gone(request: Request) -> None:
    """Returns once the HTTP client has disconnected (the body has been read already, so
    the server's next ASGI message is the disconnect)."""
    while (await request.receive())["type"] != "http.disconnect":
        pass


def parse_timeout(value: str | None) -> float | None:
    """X-Timeout-Ms (the client's deadline, relative, ms) to a time.monotonic() deadline."""
    if value is None:
        return None
    try:
        ms = float(value)
    except ValueError:
        ms = math.nan
    if not (math.isfinite(ms) and ms > 0):
        raise invalid("X-Timeout-Ms", f"must be a positive number of milliseconds, got {value!r}")
    return time.monotonic() + ms / 1000.0


async def serve_detect(service: Service, request: Request, limit: int,
                       decode: Callable[[bytes, Call], DetectRequest],
                       encode: Callable[[DetectOutcome], Response]) -> Response:
    """A detect over REST (`/detect` and OIP's infer): the call from the request's
    headers (X-Request-Id, X-Timeout-Ms), the body, then the service's pipeline with
    the route's `decode` and `encode`."""
    call = Call.begin(request.headers.get("x-request-id"))
    request.state.call = call
    call.deadline = parse_timeout(request.headers.get("x-timeout-ms"))
    body = await read_body(request, limit)
    call.gone = lambda: client_gone(request)
    out = await service.detect(call, lambda: decode(body, call))
    request.state.model = out.model
    response = encode(out)
    response.headers["X-Request-Id"] = out.request_id
    return response


def _json_response(body: Any, status: int = 200, headers: dict | None = None) -> Response:
    return Response(json.dumps(body, separators=(",", ":")), status_code=status,
                    headers=headers, media_type="application/json")


def _detect_openapi() -> dict:
    query = [{"name": name, "in": "query", "required": False,
              "description": f"{spec.description} (raw bodies only)",
              "schema": {"type": "string"}} for name, spec in FIELDS.items()]
    headers = [{"name": "X-Timeout-Ms", "in": "header", "required": False,
                "description": "client deadline in ms; 504 when it passes",
                "schema": {"type": "number"}},
               {"name": "X-Request-Id", "in": "header", "required": False,
                "description": "echoed as request_id", "schema": {"type": "string"}}]
    binary = {"schema": {"type": "string", "format": "binary"}}
    return {"parameters": query + headers, "requestBody": {"required": True, "content": {
        "application/json": {"schema": request_json_schema()},
        "application/octet-stream": dict(binary, description=f"{TSDF_NBYTES} bytes: 40^3 "
                                         "little-endian float32, C order"),
        "application/x-npy": dict(binary, description="a .npy file of a (40, 40, 40) float32 "
                                  "array (loaded without pickle)"),
    }}}


def create_app(service: Service) -> FastAPI:
    app = FastAPI(
        title="vgiga grasp detection",
        version=vgiga.__version__,
        description="TSDF in, ranked 6-DoF parallel-jaw grasps out (Variational GIGA). "
                    "Frames, wire encoding and the error table: docs/api.md.",
    )
    limit = service.settings.max_body_bytes

    def error_response(request: Request, err: ServiceError) -> Response:
        headers = {}
        if err.retry_after is not None:
            headers["Retry-After"] = str(max(1, math.ceil(err.retry_after)))
        call = getattr(request.state, "call", None)
        rid = None if call is None else call.request_id
        if rid is None:  # refused before the route read it, or a route without ids
            try:
                rid = check_request_id(request.headers.get("x-request-id"), new_request_id)
            except ServiceError:
                rid = new_request_id()
        headers["X-Request-Id"] = rid
        if request.url.path.startswith("/v2"):
            return _json_response({"error": err.message}, err.kind.http_status, headers)
        return _json_response({"error": err.to_json(), "request_id": rid},
                              err.kind.http_status, headers)

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, err: ServiceError) -> Response:
        return error_response(request, err)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, err: StarletteHTTPException) -> Response:
        """No such route, or not with this method: the documented error body too."""
        where = f"{request.method} {request.url.path}"
        if err.status_code == 404:
            return error_response(request, ServiceError(
                ErrorKind.NOT_FOUND, f"no endpoint {where} (see GET /docs)"))
        if err.status_code == 405:
            resp = error_response(request, ServiceError(
                ErrorKind.METHOD_NOT_ALLOWED, f"method {request.method} is not allowed on "
                f"{request.url.path}"))
            if err.headers and "allow" in {k.lower() for k in err.headers}:
                resp.headers.update(err.headers)
            return resp
        return await http_exception_handler(request, err)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, err: RequestValidationError) -> Response:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())[1:]) or "request"
        return error_response(request, invalid(where, first.get("msg", "invalid")))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, err: Exception) -> Response:
        return error_response(request, ServiceError(ErrorKind.INTERNAL,
                                                    f"internal error: {type(err).__name__}"))

    # --- detect ---------------------------------------------------------------------

    @app.post("/detect", response_model=DetectResponse, responses=_ERRORS,
              openapi_extra=_detect_openapi(), summary="Ranked grasps for one TSDF volume")
    async def detect(request: Request) -> Response:
        def decode(body: bytes, call: Call) -> DetectRequest:
            media = _media_type(request)
            if media == "application/json":
                if request.query_params:
                    name = next(iter(request.query_params))
                    raise invalid(name, "query parameters go with raw bodies; put fields in "
                                  "the JSON body")
                return request_from_json(parse_json(body))
            if media in RAW_TYPES:
                for key in request.query_params:
                    if len(request.query_params.getlist(key)) > 1:
                        raise invalid(key, f"given {len(request.query_params.getlist(key))} "
                                      "times in the query; give each field once")
                return request_from_raw(body, media, dict(request.query_params))
            raise ServiceError(ErrorKind.UNSUPPORTED_MEDIA_TYPE, f"Content-Type {media!r} is "
                               "not supported; use application/json, application/octet-stream "
                               "or application/x-npy", field="Content-Type")

        def encode(out: DetectOutcome) -> Response:
            return _json_response(outcome_to_json(out))

        return await serve_detect(service, request, limit, decode, encode)

    # --- models -----------------------------------------------------------------------

    @app.get("/models", summary="Every model and its loaded versions")
    async def models() -> Response:
        return _json_response(service.repository.describe())

    @app.get("/models/{name}", summary="One model", responses={404: {"model": ErrorBody}})
    async def model(name: str) -> Response:
        return _json_response(service.repository.describe_model(name))

    @app.post("/models/{name}/reload", summary="Load, warm and verify new versions (control)",
              responses={s: {"model": ErrorBody} for s in (401, 403, 404, 409)})
    async def reload(name: str, request: Request) -> Response:
        service.check_token(request.headers.get("authorization"))
        info, changes = await service.reload(name)
        body = {"model": info, "changes": [c.to_json() for c in changes]}
        err = rejected_error(name, changes)
        if err is not None:
            body["error"] = err.to_json()
            return _json_response(body, err.kind.http_status)
        return _json_response(body)

    # --- health and metrics -------------------------------------------------------------

    @app.get("/healthz", summary="Liveness")
    async def healthz() -> Response:
        return _json_response({"status": "live"})

    @app.get("/readyz", summary="Readiness: a model is loaded, warmed and verified")
    async def readyz() -> Response:
        if service.ready:
            return _json_response({"status": "ready",
                                   "default_model": service.repository.default_model})
        reason = ("draining" if service.draining
                  else service.repository.not_ready_reason() or "not ready")
        return _json_response({"status": "not ready", "reason": reason}, 503)

    @app.get("/metrics", summary="Prometheus metrics")
    async def metrics() -> Response:
        service.metrics.queue_depth.set(service.engine.pending)
        return Response(service.metrics.render(), media_type=CONTENT_TYPE_LATEST)

    _add_oip_routes(app, service, limit)
    if service.settings.viewer:
        add_viewer(app)
    app.add_middleware(_Metrics, service=service)
    return app


def _add_oip_routes(app: FastAPI, service: Service, limit: int) -> None:
    """The Open Inference Protocol v2 REST routes (health, metadata, infer)."""

    @app.get("/v2/health/live", tags=["OIP v2"])
    async def live() -> Response:
        return _json_response({"live": True})

    @app.get("/v2/health/ready", tags=["OIP v2"])
    async def ready() -> Response:
        return _json_response({"ready": service.ready}, 200 if service.ready else 503)

    @app.get("/v2", tags=["OIP v2"])
    async def server_metadata() -> Response:
        return _json_response(oip.server_metadata())

    def metadata(name: str, version: str | None) -> dict:
        entry = service.repository.resolve(name, parse_version(version))
        versions = sorted(service.repository.loaded()[name])
        return oip.model_metadata(name, versions, bool(entry.model.predicts_width))

    @app.get("/v2/models/{name}", tags=["OIP v2"])
    async def model_metadata(name: str) -> Response:
        return _json_response(metadata(name, None))

    @app.get("/v2/models/{name}/versions/{version}", tags=["OIP v2"])
    async def model_version_metadata(name: str, version: str) -> Response:
        return _json_response(metadata(name, version))

    def model_ready(name: str, version: str | None) -> Response:
        ready = service.model_ready(name, parse_version(version))
        return _json_response({"name": name, "ready": ready}, 200 if ready else 503)

    @app.get("/v2/models/{name}/ready", tags=["OIP v2"])
    async def ready_latest(name: str) -> Response:
        return model_ready(name, None)

    @app.get("/v2/models/{name}/versions/{version}/ready", tags=["OIP v2"])
    async def ready_version(name: str, version: str) -> Response:
        return model_ready(name, version)

    async def infer(request: Request, name: str, version: str | None) -> Response:
        found: dict[str, Any] = {}

        def decode(body: bytes, call: Call) -> DetectRequest:
            # The header's id until the body is read, so that an answer to a body that
            # cannot be read carries an id too; the inference header's `id` wins.
            doc, tensors = oip.parse_rest_body(body, request.headers.get(OIP_HEADER_LENGTH))
            call.rename(doc.get("id"))
            found["doc"], found["params"] = doc, oip.params_from_json(doc.get("parameters"))
            return oip.request_from_tensors(tensors, found["params"], name, version)

        def encode(out: DetectOutcome) -> Response:
            content, head_len = oip.rest_response(out, found["doc"], found["params"])
            if head_len is None:
                return Response(content, media_type="application/json")
            return Response(content, media_type="application/octet-stream",
                            headers={"Inference-Header-Content-Length": str(head_len)})

        return await serve_detect(service, request, limit, decode, encode)

    @app.post("/v2/models/{name}/infer", tags=["OIP v2"])
    async def infer_latest(name: str, request: Request) -> Response:
        return await infer(request, name, None)

    @app.post("/v2/models/{name}/versions/{version}/infer", tags=["OIP v2"])
    async def infer_version(name: str, version: str, request: Request) -> Response:
        return await infer(request, name, version)

