"""Pydantic models of the REST responses, for the OpenAPI docs and for tests that check
real responses against them. (Requests are parsed by `contract`, whose field table also
writes the request schema, so the docs cannot drift from what the server accepts.)"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Position(_Strict):
    x: float
    y: float
    z: float


class Orientation(_Strict):
    """Unit quaternion of the grasp frame (+z approach, fingers closing along y)."""

    x: float
    y: float
    z: float
    w: float


class Pose(_Strict):
    position: Position = Field(description="m, tool centre point, in the caller's frame")
    orientation: Orientation


class GraspOut(_Strict):
    pose: Pose
    width: float | None = Field(description="m; null for models that predict no width")
    quality: float = Field(ge=0.0, le=1.0, description="predicted success probability")
    center: list[int] = Field(min_length=3, max_length=3,
                              description="voxel index (i, j, k) of the grasp centre")
    sample: int = Field(ge=0, description="latent sample at that centre")


class ModelRefOut(_Strict):
    name: str
    version: int
    digest: str


class MeshOut(_Strict):
    num_vertices: int
    num_faces: int
    vertices: str = Field(description="base64 of little-endian float32 (V, 3), m")
    faces: str = Field(description="base64 of little-endian int32 (F, 3)")


class DetectResponse(_Strict):
    grasps: list[GraspOut] = Field(description="ranked by quality, best first")
    model: ModelRefOut = Field(description="the model version that answered")
    timing_ms: dict[str, float] = Field(description="per stage: parse, queue, inference "
                                        "(and the model's own stages), total")
    request_id: str
    mesh: MeshOut | None = None


class ErrorDetail(_Strict):
    code: str = Field(description="see the error table in docs/api.md")
    message: str
    field: str | None = Field(None, description="the request field to blame")
    retry_after_s: float | None = None


class ErrorBody(_Strict):
    error: ErrorDetail
    request_id: str | None = None
