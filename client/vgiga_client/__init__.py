"""Python SDK and command line for the vgiga grasp-detection service (no torch, no pybullet).

`Client(url, transport="rest" | "grpc")` gives typed results (`DetectResponse`, `Grasp`,
...) and typed exceptions (`InvalidRequest`, `NotFound`, `Unavailable`, ...) that are
the same for both transports. Names are imported on first use, so that `vgiga --help`
(which loads `vgiga_client.commands`) does not pay for grpc.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vgiga_client.client import Client
    from vgiga_client.errors import (
        CheckpointRejected,
        ConnectionFailed,
        DeadlineExceeded,
        InvalidRequest,
        NotFound,
        PermissionDenied,
        RequestTooLarge,
        ServerError,
        Unauthenticated,
        Unavailable,
        VgigaError,
    )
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

_WHERE = {
    "Client": "client",
    **{name: "errors" for name in (
        "CheckpointRejected", "ConnectionFailed", "DeadlineExceeded", "InvalidRequest",
        "NotFound", "PermissionDenied", "RequestTooLarge", "ServerError", "Unauthenticated",
        "Unavailable", "VgigaError")},
    **{name: "types" for name in (
        "DepthView", "DetectResponse", "Grasp", "Mesh", "ModelInfo", "ModelList", "ModelRef",
        "ModelVersionInfo", "Quaternion", "RejectedVersion", "ReloadResult", "Vec3",
        "VersionChange")},
}

__all__ = [
    "CheckpointRejected", "Client", "ConnectionFailed", "DeadlineExceeded", "DepthView",
    "DetectResponse", "Grasp", "InvalidRequest", "Mesh", "ModelInfo", "ModelList", "ModelRef",
    "ModelVersionInfo", "NotFound", "PermissionDenied", "Quaternion", "RejectedVersion",
    "ReloadResult",
    "RequestTooLarge", "ServerError", "Unauthenticated", "Unavailable", "Vec3",
    "VersionChange", "VgigaError",
]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'vgiga_client' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"vgiga_client.{_WHERE[name]}"), name)
    globals()[name] = value
    return value
