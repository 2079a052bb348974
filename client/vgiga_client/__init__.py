"""Python SDK and command line for the vgiga grasp-detection service (no torch, no pybullet).

`Client(url, transport="rest" | "grpc")` gives typed results (`DetectResponse`, `Grasp`,
...) and typed exceptions (`InvalidRequest`, `NotFound`, `Unavailable`, ...) that are
the same for both transports.
"""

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
    DetectResponse,
    Grasp,
    Mesh,
    ModelInfo,
    ModelList,
    ModelRef,
    ModelVersionInfo,
    Quaternion,
    ReloadResult,
    Vec3,
    VersionChange,
)

__all__ = [
    "CheckpointRejected", "Client", "ConnectionFailed", "DeadlineExceeded", "DetectResponse",
    "Grasp", "InvalidRequest", "Mesh", "ModelInfo", "ModelList", "ModelRef",
    "ModelVersionInfo", "NotFound", "PermissionDenied", "Quaternion", "ReloadResult",
    "RequestTooLarge", "ServerError", "Unauthenticated", "Unavailable", "Vec3",
    "VersionChange", "VgigaError",
]
