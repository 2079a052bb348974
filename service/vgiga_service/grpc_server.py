"""gRPC transport (grpc.aio): `vgiga.v1.GraspDetection`, the Open Inference Protocol's
`inference.GRPCInferenceService`, the standard `grpc.health.v1` health service and server
reflection. Servicers only translate: validation is `contract` / `oip`, serving is
`app.Service`, and a `ServiceError` becomes the status code of the shared error table."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from grpc_reflection.v1alpha import reflection

from vgiga_proto import oip_pb2, oip_pb2_grpc, vgiga_pb2, vgiga_pb2_grpc
from vgiga_service import oip
from vgiga_service.app import Call, Service, rejected_error
from vgiga_service.contract import (
    DetectOutcome,
    DetectRequest,
    ModelRef,
    outcome_to_proto,
    parse_version,
    request_from_proto,
)
from vgiga_service.errors import ServiceError, invalid

log = logging.getLogger("vgiga.service.grpc")
VGIGA_SERVICE = vgiga_pb2.DESCRIPTOR.services_by_name["GraspDetection"].full_name
OIP_SERVICE = oip_pb2.DESCRIPTOR.services_by_name["GRPCInferenceService"].full_name
_CONTENTS = {"FP32": "fp32_contents", "FP64": "fp64_contents", "INT32": "int_contents",
             "INT64": "int64_contents", "BOOL": "bool_contents", "UINT8": "uint_contents"}


def _metadata(context: grpc.aio.ServicerContext, key: str) -> str | None:
    for k, v in context.invocation_metadata() or ():
        if k == key:
            return v if isinstance(v, str) else v.decode()
    return None


def _deadline(context: grpc.aio.ServicerContext) -> float | None:
    remaining = context.time_remaining()
    return None if remaining is None else time.monotonic() + remaining


class _Undecodable:
    """What a request that is not a message of its method's type decodes to."""

    def __init__(self, error: Exception) -> None:
        self.error = error


class _DecodeGuard(grpc.aio.ServerInterceptor):
    """Bytes that are not a valid message of the method's request type get
    INVALID_ARGUMENT naming `request`, as a bad JSON body gets 422 on REST, and are
    counted; without this gRPC answers UNKNOWN and logs a traceback."""

    def __init__(self, service: Service) -> None:
        self.service = service

    async def intercept_service(
        self, continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler]],
        details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler:
        handler = await continuation(details)
        if handler is None or handler.unary_unary is None or handler.request_deserializer is None:
            return handler
        decode, behaviour, route = handler.request_deserializer, handler.unary_unary, details.method

        def safe_decode(data: bytes) -> Any:
            try:
                return decode(data)
            except Exception as exc:  # protobuf's DecodeError, or what a message raises
                return _Undecodable(exc)

        async def checked(request: Any, context: grpc.aio.ServicerContext) -> Any:
            if isinstance(request, _Undecodable):
                err = invalid("request", f"not a valid protobuf message for {route} "
                              f"({type(request.error).__name__}: {request.error})")
                self.service.metrics.count("grpc", route, err.kind.grpc_code.name, "", "")
                await context.abort(err.kind.grpc_code, err.message,
                                    trailing_metadata=err.grpc_trailers())
            return await behaviour(request, context)

        return grpc.unary_unary_rpc_method_handler(
            checked, request_deserializer=safe_decode,
            response_serializer=handler.response_serializer)


class _Guarded:
    """Turns ServiceError (and anything unexpected) into a gRPC status, and counts calls."""

    def __init__(self, service: Service, prefix: str) -> None:
        self.service = service
        self.prefix = prefix

    async def guard(self, name: str, context: grpc.aio.ServicerContext,
                    call: Callable[[], Awaitable[tuple[Any, ModelRef | None]]],
                    request_id: list[str] | None = None) -> Any:
        """Run `call`, which returns (reply, the model version that made it or None).

        `request_id`: where `call` puts the request's id once it has one; an error answer
        then carries it as `x-request-id` trailing metadata (REST: the header)."""
        route = f"/{self.prefix}/{name}"
        self.service.metrics.in_flight.inc()
        status, model = grpc.StatusCode.OK, None
        ids = request_id if request_id is not None else []
        try:
            reply, model = await call()
            return reply
        except ServiceError as err:
            status = err.kind.grpc_code
            await context.abort(status, err.message, trailing_metadata=err.grpc_trailers()
                                + tuple(("x-request-id", r) for r in ids[:1]))
        except Exception as exc:
            if isinstance(exc, grpc.aio.AbortError):
                raise
            log.exception("%s failed (request %s)", route, ids[0] if ids else "-")
            status = grpc.StatusCode.INTERNAL
            await context.abort(status, f"internal error: {type(exc).__name__}",
                                trailing_metadata=tuple(("x-request-id", r) for r in ids[:1]))
        finally:
            self.service.metrics.in_flight.dec()
            self.service.metrics.count("grpc", route, status.name,
                                       model.name if model else "", model.version if model else "")

    async def detect(self, name: str, context: grpc.aio.ServicerContext,
                     request_id: str | None, decode: Callable[[], DetectRequest],
                     encode: Callable[[DetectOutcome], Any]) -> Any:
        """A detect over gRPC (`Detect` and OIP's `ModelInfer`): the call from
        `request_id` and the RPC's deadline, then the service's pipeline with the
        method's `decode` and `encode`."""
        ids: list[str] = []

        async def call() -> tuple[Any, ModelRef]:
            c = Call.begin(request_id)
            ids.append(c.request_id)
            c.deadline = _deadline(context)
            out = await self.service.detect(c, decode)
            return encode(out), out.model

        return await self.guard(name, context, call, ids)


class GraspDetectionServicer(vgiga_pb2_grpc.GraspDetectionServicer, _Guarded):
    def __init__(self, service: Service) -> None:
        _Guarded.__init__(self, service, VGIGA_SERVICE)

    async def Detect(self, request: vgiga_pb2.DetectRequest,  # noqa: N802
                     context: grpc.aio.ServicerContext) -> vgiga_pb2.DetectResponse:
        return await self.detect("Detect", context, _metadata(context, "x-request-id"),
                                 lambda: request_from_proto(request), outcome_to_proto)

    async def ListModels(self, request: vgiga_pb2.ListModelsRequest,  # noqa: N802
                         context: grpc.aio.ServicerContext) -> vgiga_pb2.ListModelsResponse:
        async def call() -> Any:
            d = self.service.repository.describe()
            return vgiga_pb2.ListModelsResponse(
                models=[model_info_proto(m) for m in d["models"]],
                default_model=d["default_model"] or "", loading=d["loading"],
                rejected=[vgiga_pb2.RejectedVersion(**r) for r in d["rejected"]],
                skipped_folders=[vgiga_pb2.SkippedFolder(**f)
                                 for f in d["skipped_folders"]]), None

        return await self.guard("ListModels", context, call)

    async def GetModel(self, request: vgiga_pb2.GetModelRequest,  # noqa: N802
                       context: grpc.aio.ServicerContext) -> vgiga_pb2.ModelInfo:
        async def call() -> Any:
            return model_info_proto(self.service.repository.describe_model(request.name)), None

        return await self.guard("GetModel", context, call)

    async def ReloadModel(self, request: vgiga_pb2.ReloadModelRequest,  # noqa: N802
                          context: grpc.aio.ServicerContext) -> vgiga_pb2.ReloadModelResponse:
        async def call() -> Any:
            self.service.check_token(_metadata(context, "authorization"))
            info, changes = await self.service.reload(request.name)
            err = rejected_error(request.name, changes)
            if err is not None:
                raise err
            return vgiga_pb2.ReloadModelResponse(
                model=model_info_proto(info) if info.get("versions") else None,
                changes=[vgiga_pb2.VersionChange(version=c.version, status=c.status,
                                                 reason=c.reason) for c in changes]), None

        return await self.guard("ReloadModel", context, call)


def model_info_proto(d: dict) -> vgiga_pb2.ModelInfo:
    return vgiga_pb2.ModelInfo(
        name=d["name"], latest_version=d["latest_version"], is_default=d["is_default"],
        versions=[vgiga_pb2.ModelVersionInfo(
            version=v["version"], digest=v["digest"], predicts_width=v["predicts_width"],
            stochastic=v["stochastic"], card_json=json.dumps(v["card"]),
            config_json=json.dumps(v["config"])) for v in d["versions"]])


def _infer_param(value: Any) -> oip_pb2.InferParameter:
    if isinstance(value, bool):
        return oip_pb2.InferParameter(bool_param=value)
    if isinstance(value, int):
        return oip_pb2.InferParameter(int64_param=value)
    if isinstance(value, float):
        return oip_pb2.InferParameter(double_param=value)
    return oip_pb2.InferParameter(string_param=str(value))


class InferenceServicer(oip_pb2_grpc.GRPCInferenceServiceServicer, _Guarded):
    """The Open Inference Protocol v2 over gRPC."""

    def __init__(self, service: Service) -> None:
        _Guarded.__init__(self, service, OIP_SERVICE)

    async def ServerLive(self, request: Any, context: Any) -> oip_pb2.ServerLiveResponse:  # noqa: N802
        return oip_pb2.ServerLiveResponse(live=True)

    async def ServerReady(  # noqa: N802
        self, request: Any, context: Any
    ) -> oip_pb2.ServerReadyResponse:
        return oip_pb2.ServerReadyResponse(ready=self.service.ready)

    async def ModelReady(self, request: oip_pb2.ModelReadyRequest,  # noqa: N802
                         context: grpc.aio.ServicerContext) -> oip_pb2.ModelReadyResponse:
        async def call() -> Any:
            return oip_pb2.ModelReadyResponse(ready=self.service.model_ready(
                request.name, parse_version(request.version))), None

        return await self.guard("ModelReady", context, call)

    async def ServerMetadata(  # noqa: N802
        self, request: Any, context: Any
    ) -> oip_pb2.ServerMetadataResponse:
        return oip_pb2.ServerMetadataResponse(**oip.server_metadata())

    async def ModelMetadata(self, request: oip_pb2.ModelMetadataRequest,  # noqa: N802
                            context: grpc.aio.ServicerContext) -> oip_pb2.ModelMetadataResponse:
        async def call() -> Any:
            repo = self.service.repository
            entry = repo.resolve(request.name, parse_version(request.version))
            md = oip.model_metadata(request.name, sorted(repo.loaded()[request.name]),
                                    bool(entry.model.predicts_width))
            tm = oip_pb2.ModelMetadataResponse.TensorMetadata
            return oip_pb2.ModelMetadataResponse(
                name=md["name"], versions=md["versions"], platform=md["platform"],
                inputs=[tm(**t) for t in md["inputs"]],
                outputs=[tm(**t) for t in md["outputs"]]), None

        return await self.guard("ModelMetadata", context, call)

    async def ModelInfer(self, request: oip_pb2.ModelInferRequest,  # noqa: N802
                         context: grpc.aio.ServicerContext) -> oip_pb2.ModelInferResponse:
        def decode() -> DetectRequest:
            raw = list(request.raw_input_contents)
            if raw and len(raw) != len(request.inputs):
                raise invalid("raw_input_contents", f"has {len(raw)} entries for "
                              f"{len(request.inputs)} inputs")
            tensors = []
            for i, t in enumerate(request.inputs):
                shape = list(t.shape)
                if raw and t.contents.ByteSize():
                    raise invalid(f"inputs[{t.name}].contents", "must stay empty when "
                                  "raw_input_contents carries the inputs")
                if raw:
                    tensors.append(oip.tensor_from_bytes(t.name, t.datatype, shape, raw[i]))
                else:
                    attr = _CONTENTS.get(t.datatype)
                    values = getattr(t.contents, attr) if attr else None
                    tensors.append(oip.tensor_from_list(t.name, t.datatype, shape, values))
            params = oip.params_from_proto(request.parameters)
            oip.check_outputs([o.name for o in request.outputs])
            return oip.request_from_tensors(tensors, params, request.model_name,
                                            request.model_version or None)

        def encode(out: DetectOutcome) -> oip_pb2.ModelInferResponse:
            outputs = oip.select_outputs(oip.output_tensors(out),
                                         [o.name for o in request.outputs])
            resp = oip_pb2.ModelInferResponse(model_name=out.model.name,
                                              model_version=str(out.model.version),
                                              id=out.request_id)
            for k, v in oip.response_parameters(out).items():
                resp.parameters[k].CopyFrom(_infer_param(v))
            for t in outputs:
                resp.outputs.add(name=t.name, datatype=t.datatype, shape=t.shape)
                resp.raw_output_contents.append(t.array.tobytes())
            return resp

        return await self.detect("ModelInfer", context,
                                 request.id or _metadata(context, "x-request-id"), decode, encode)


async def build_grpc_server(service: Service, host: str, port: int) -> tuple[grpc.aio.Server,
                                                                            int, HealthServicer]:
    """A started gRPC server on host:port (0 = any free port); returns it and its port."""
    s = service.settings
    age_ms = int(s.grpc_max_connection_age_s * 1000)
    server = grpc.aio.server(interceptors=[_DecodeGuard(service)], options=[
        ("grpc.max_receive_message_length", s.max_body_bytes),
        ("grpc.max_send_message_length", 64 * 1024 * 1024),
        # Long-lived HTTP/2 connections pin a client to one replica; ageing them out lets
        # a load balancer spread clients again after a scale-up.
        ("grpc.max_connection_age_ms", age_ms),
        ("grpc.max_connection_age_grace_ms", int(s.drain_timeout_s * 1000)),
    ])
    vgiga_pb2_grpc.add_GraspDetectionServicer_to_server(GraspDetectionServicer(service), server)
    oip_pb2_grpc.add_GRPCInferenceServiceServicer_to_server(InferenceServicer(service), server)
    health = HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health, server)
    reflection.enable_server_reflection(
        (VGIGA_SERVICE, OIP_SERVICE, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
         reflection.SERVICE_NAME), server)
    if s.tls_cert is not None and s.tls_key is not None:
        creds = grpc.ssl_server_credentials([(s.tls_key.read_bytes(), s.tls_cert.read_bytes())])
        bound = server.add_secure_port(f"{host}:{port}", creds)
    else:
        bound = server.add_insecure_port(f"{host}:{port}")
    if bound == 0:
        raise OSError(f"cannot listen for gRPC on {host}:{port}")
    await server.start()
    return server, bound, health


async def set_health(health: HealthServicer, serving: bool) -> None:
    status = (health_pb2.HealthCheckResponse.SERVING if serving
              else health_pb2.HealthCheckResponse.NOT_SERVING)
    for name in ("", VGIGA_SERVICE, OIP_SERVICE):
        await health.set(name, status)
