# ruff: noqa: N818 - the SDK names its errors after the status (NotFound, Unavailable), as gRPC does
"""Exceptions of the vgiga client, identical for REST and gRPC (docs/api.md, error table)."""

from __future__ import annotations


class VgigaError(Exception):
    """A request the server refused or could not answer.

    code: the server's error code ("invalid_argument", ...); field: the request field to
    blame, when the server named one; retryable: whether the same request may succeed
    later; retry_after: seconds the server asked to wait.
    """

    retryable = False

    def __init__(self, message: str, *, code: str = "", field: str | None = None,
                 retry_after: float | None = None, request_id: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.code = code
        self.field = field
        self.retry_after = retry_after
        self.request_id = request_id


class InvalidRequest(VgigaError):
    """422 / INVALID_ARGUMENT (and 415): the request is wrong; `field` says where."""


class RequestTooLarge(VgigaError):
    """413 / RESOURCE_EXHAUSTED: the body or message exceeds the server's cap."""


class NotFound(VgigaError):
    """404 / NOT_FOUND: unknown model or version."""


class Unavailable(VgigaError):
    """503 / UNAVAILABLE: overloaded, draining or not ready; retry (after `retry_after`)."""

    retryable = True


class DeadlineExceeded(VgigaError):
    """504 / DEADLINE_EXCEEDED: the request's deadline passed."""


class Unauthenticated(VgigaError):
    """401 / UNAUTHENTICATED: a control call without the right token."""


class PermissionDenied(VgigaError):
    """403 / PERMISSION_DENIED: control endpoints are disabled on this server."""


class CheckpointRejected(VgigaError):
    """409 / FAILED_PRECONDITION: a reload refused a checkpoint; serving is unchanged."""


class ServerError(VgigaError):
    """500 / INTERNAL, or an answer the client cannot read."""


class ConnectionFailed(Unavailable):
    """The server could not be reached."""


BY_CODE: dict[str, type[VgigaError]] = {
    "invalid_argument": InvalidRequest,
    "unsupported_media_type": InvalidRequest,
    "too_large": RequestTooLarge,
    "not_found": NotFound,
    "unavailable": Unavailable,
    "deadline_exceeded": DeadlineExceeded,
    "unauthenticated": Unauthenticated,
    "permission_denied": PermissionDenied,
    "checkpoint_rejected": CheckpointRejected,
    "internal": ServerError,
}

BY_HTTP_STATUS: dict[int, str] = {
    422: "invalid_argument", 415: "unsupported_media_type", 413: "too_large", 404: "not_found",
    503: "unavailable", 504: "deadline_exceeded", 401: "unauthenticated",
    403: "permission_denied", 409: "checkpoint_rejected", 500: "internal",
}

BY_GRPC_STATUS: dict[str, str] = {
    "INVALID_ARGUMENT": "invalid_argument", "RESOURCE_EXHAUSTED": "too_large",
    "NOT_FOUND": "not_found", "UNAVAILABLE": "unavailable",
    "DEADLINE_EXCEEDED": "deadline_exceeded", "UNAUTHENTICATED": "unauthenticated",
    "PERMISSION_DENIED": "permission_denied", "FAILED_PRECONDITION": "checkpoint_rejected",
    "INTERNAL": "internal",
}
