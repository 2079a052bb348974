"""The service's error kinds: one table, one HTTP status and one gRPC code per kind.

Both transports raise `ServiceError` from the same places (the contract layer, the model
repository, the inference engine) and only translate it at their edge, so a given bad
request gets the same kind, message and field on REST, gRPC and the Open Inference
Protocol. docs/api.md prints this table.
"""

from __future__ import annotations

import enum

import grpc


class ErrorKind(enum.Enum):
    """(wire code, HTTP status, gRPC status code)."""

    INVALID_ARGUMENT = ("invalid_argument", 422, grpc.StatusCode.INVALID_ARGUMENT)
    UNSUPPORTED_MEDIA_TYPE = ("unsupported_media_type", 415, grpc.StatusCode.INVALID_ARGUMENT)
    TOO_LARGE = ("too_large", 413, grpc.StatusCode.RESOURCE_EXHAUSTED)
    NOT_FOUND = ("not_found", 404, grpc.StatusCode.NOT_FOUND)
    METHOD_NOT_ALLOWED = ("method_not_allowed", 405, grpc.StatusCode.UNIMPLEMENTED)
    UNAVAILABLE = ("unavailable", 503, grpc.StatusCode.UNAVAILABLE)
    DEADLINE_EXCEEDED = ("deadline_exceeded", 504, grpc.StatusCode.DEADLINE_EXCEEDED)
    UNAUTHENTICATED = ("unauthenticated", 401, grpc.StatusCode.UNAUTHENTICATED)
    PERMISSION_DENIED = ("permission_denied", 403, grpc.StatusCode.PERMISSION_DENIED)
    CHECKPOINT_REJECTED = ("checkpoint_rejected", 409, grpc.StatusCode.FAILED_PRECONDITION)
    INTERNAL = ("internal", 500, grpc.StatusCode.INTERNAL)

    @property
    def code(self) -> str:
        return self.value[0]

    @property
    def http_status(self) -> int:
        return self.value[1]

    @property
    def grpc_code(self) -> grpc.StatusCode:
        return self.value[2]


class ServiceError(Exception):
    """A request the service refuses, with what was wrong.

    `field` names the offending request field (e.g. "tsdf.data", "max_grasps") where one
    is to blame; `retry_after` (s) is set for kinds a client should retry.
    """

    def __init__(
        self,
        kind: ErrorKind,
        message: str,
        *,
        field: str | None = None,
        retry_after: float | None = None,
    ) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message
        self.field = field
        self.retry_after = retry_after

    def to_json(self) -> dict:
        """The `error` object of a REST error body."""
        out: dict = {"code": self.kind.code, "message": self.message}
        if self.field is not None:
            out["field"] = self.field
        if self.retry_after is not None:
            out["retry_after_s"] = self.retry_after
        return out

    def grpc_trailers(self) -> tuple[tuple[str, str], ...]:
        """Trailing metadata that carries the same details as the REST body."""
        md = [("vgiga-error-code", self.kind.code)]
        if self.field is not None:
            md.append(("vgiga-error-field", self.field))
        if self.retry_after is not None:
            md.append(("retry-after", f"{self.retry_after:g}"))
        return tuple(md)


def invalid(field: str, message: str) -> ServiceError:
    """422 / INVALID_ARGUMENT naming `field`; the message starts with the field name."""
    return ServiceError(ErrorKind.INVALID_ARGUMENT, f"{field}: {message}", field=field)
