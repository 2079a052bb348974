"""The request declared once (`vgiga_proto.request`), read by every layer; the result's
arrays encoded as they are; the typed model interface another family can implement."""

from __future__ import annotations

import asyncio
import base64
import re
from pathlib import Path

import numpy as np
import pytest

from vgiga.checkpoint import load_model_version
from vgiga.grasps import DetectParams, DetectResult, TsdfVolume
from vgiga.synthetic import demo_tsdf
from vgiga_client import Client
from vgiga_proto import grid, vgiga_pb2
from vgiga_proto.request import FIELDS, INPUT_FIELDS
from vgiga_service import oip
from vgiga_service.app import Call, Service
from vgiga_service.contract import (
    DetectOutcome,
    ModelRef,
    build_request,
    outcome_to_json,
    outcome_to_proto,
    parse_fields,
    request_from_json,
)
from vgiga_service.errors import ErrorKind, ServiceError
from vgiga_service.repository import ModelRepository, ServedModel
from vgiga_service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
_PROTO_TYPES = {"int": "TYPE_INT64", "float": "TYPE_DOUBLE", "bool": "TYPE_BOOL",
                "str": "TYPE_STRING", "vec3": "TYPE_MESSAGE"}


def test_the_grpc_request_has_every_declared_field_and_no_other() -> None:
    desc = vgiga_pb2.DetectRequest.DESCRIPTOR
    assert set(desc.fields_by_name) - INPUT_FIELDS == set(FIELDS)
    assert set(desc.fields_by_name) >= INPUT_FIELDS
    for name, spec in FIELDS.items():
        f = desc.fields_by_name[name]
        assert f.has_presence, f"{name}: must be `optional` so absent differs from zero"
        assert f.type == getattr(f, _PROTO_TYPES[spec.kind]), name
        if spec.kind == "vec3":
            assert f.message_type.name == "Vec3"


def test_the_api_doc_lists_every_declared_field_with_its_default() -> None:
    text = (ROOT / "docs" / "api.md").read_text()
    table = text.split("Fields (all optional", 1)[1].split("\n\n", 2)[1]
    rows = {m.group(1): line for line in table.splitlines()
            if (m := re.match(r"\| `(\w+)` \|", line))}
    assert set(rows) == set(FIELDS)
    shown = {"vec3": lambda d: "(0, 0, 0)", "bool": lambda d: str(d).lower()}
    for name, spec in FIELDS.items():
        if spec.default is not None:
            assert f"| {shown.get(spec.kind, str)(spec.default)} |" in rows[name], name


def test_the_model_core_takes_its_defaults_and_meaningful_bounds_from_the_declaration(
) -> None:
    p, v = DetectParams(), TsdfVolume(demo_tsdf())
    for name, spec in FIELDS.items():
        if spec.target == "params":
            assert getattr(p, name) == spec.default, name
        elif spec.target == "volume":
            assert getattr(v, name) == spec.default, name
    # the service's limit on one request is not the model core's: in-process callers
    # may ask for more grasps; a quality above 1 means nothing anywhere
    assert DetectParams(max_grasps=5000).max_grasps == 5000
    with pytest.raises(ServiceError, match=r"max_grasps: must be <= 1024, got 5000"):
        parse_fields({"max_grasps": 5000}, from_text=False)
    with pytest.raises(ValueError, match=re.escape("min_quality must be in [0, 1], got 1.5")):
        DetectParams(min_quality=1.5)


def test_each_field_goes_where_its_declaration_says() -> None:
    values = {"origin": (0.1, 0.2, 0.3), "voxel_size": 0.01, "model": "m", "version": 3,
              "num_samples": 7, "max_grasps": 9, "min_quality": 0.25, "temperature": 0.5,
              "seed": 11, "include_mesh": True}
    assert set(values) == set(FIELDS)
    req = build_request(demo_tsdf(), values)
    where = {"volume": req.volume, "params": req.params, "route": req}
    for name, value in values.items():
        assert getattr(where[FIELDS[name].target], name) == value, name
    # a TSDF declared with the wrong dtype is refused by the one header check
    with pytest.raises(ServiceError) as e:
        request_from_json({"tsdf": {"shape": [40, 40, 40], "dtype": "float64", "data": ""}})
    assert e.value.field == "tsdf.dtype" and e.value.kind is ErrorKind.INVALID_ARGUMENT


@pytest.fixture(scope="module")
def result() -> DetectResult:
    m = load_model_version(ROOT / "models" / "giga" / "4")  # predicts a width
    tsdf = np.load(ROOT / "client" / "examples" / "tsdf_packed_seed0.npy")
    return m.detect(TsdfVolume(tsdf, origin=(0.5, -0.5, 0.1)),
                    DetectParams(min_quality=0.0, max_grasps=40, include_mesh=True))


def test_every_encoder_writes_the_result_arrays_row_for_row(result: DetectResult) -> None:
    grasps = result.grasps
    assert len(grasps) == len(result) > 20 and result.mesh is not None
    assert result.widths is not None
    out = DetectOutcome(result, ModelRef("giga", 4, "d" * 64), "r1", {"total": 1.0})
    body = outcome_to_json(out)
    proto = outcome_to_proto(out)
    tensors = {t.name: t.array for t in oip.output_tensors(out)}
    for i, g in enumerate(grasps):
        j = body["grasps"][i]
        assert tuple(j["pose"]["position"].values()) == g.position
        assert tuple(j["pose"]["orientation"].values()) == g.orientation
        assert (j["width"], j["quality"], tuple(j["center"]), j["sample"]) == (
            g.width, g.quality, g.center, g.sample)
        p = proto.grasps[i]
        assert (p.pose.position.x, p.pose.orientation.w, p.width, p.quality,
                tuple(p.center), p.sample) == (g.position[0], g.orientation[3], g.width,
                                               g.quality, g.center, g.sample)
        assert tuple(tensors["grasp_position"][3 * i:3 * i + 3]) == g.position
        assert tuple(tensors["grasp_orientation"][4 * i:4 * i + 4]) == g.orientation
        assert (tensors["grasp_width"][i], tensors["grasp_quality"][i],
                tuple(tensors["grasp_center"][3 * i:3 * i + 3]),
                tensors["grasp_sample"][i]) == (g.width, g.quality, g.center, g.sample)
    assert len(tensors["mesh_vertices"]) == 3 * body["mesh"]["num_vertices"]


class _SurfaceFamily:
    """Another model family, served through the same interface: a top-down grasp at the
    voxels nearest the surface (the wire value 0.5), best first, no network at all."""

    digest = "5" * 64
    predicts_width = False
    stochastic = False
    def __init__(self, name: str) -> None:
        self.card = {"name": name}
        self.config: dict = {}
        self.verified = False

    def verify(self) -> None:
        self.verified = True

    def detect(self, vol: TsdfVolume, params: DetectParams, max_samples: int | None = None,
               cancelled: object = None) -> DetectResult:
        closeness = 1.0 - 2.0 * np.abs(vol.values.astype(np.float64) - 0.5)
        closeness[vol.values == 0] = 0.0
        order = np.argsort(-closeness, axis=None, kind="stable")[:params.max_grasps]
        centers = np.stack(np.unravel_index(order, grid.SHAPE), axis=1).astype(np.int64)
        q = closeness.reshape(-1)[order]
        keep = q >= params.min_quality
        centers, q = centers[keep], q[keep]
        n = len(q)
        return DetectResult(
            positions=grid.voxel_centers(centers, np.asarray(vol.origin), vol.voxel_size),
            orientations=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), widths=None,
            qualities=q, centers=centers, samples=np.zeros(n, np.int64))

    def detect_batch(self, items: list, max_samples: int | None = None,
                     cancelled: object = None) -> list[DetectResult]:
        return [self.detect(v, p) for v, p in items]


def test_the_repository_serves_any_family_that_implements_the_interface(
        tmp_path: Path) -> None:
    (tmp_path / "surface" / "1").mkdir(parents=True)
    loaded: list[_SurfaceFamily] = []

    def loader(path: Path) -> _SurfaceFamily:
        loaded.append(_SurfaceFamily(path.parent.name))
        return loaded[-1]

    assert isinstance(_SurfaceFamily("x"), ServedModel)
    assert isinstance(load_model_version(ROOT / "models" / "giga" / "4"), ServedModel)
    service = Service(Settings(models=tmp_path),
                      ModelRepository(tmp_path, loader=loader))
    service.start()
    try:
        assert service.ready and loaded[0].verified
        tsdf = demo_tsdf()
        body = {"tsdf": {"shape": [40, 40, 40], "dtype": "float32",
                         "data": base64.b64encode(tsdf.tobytes()).decode()},
                "max_grasps": 3, "min_quality": 0.0, "origin": [1.0, 0.0, 0.0]}
        out = asyncio.run(service.detect(Call.begin(None),
                                         lambda: request_from_json(body)))
    finally:
        service.engine.stop()
    assert out.model == ModelRef("surface", 1, "5" * 64)
    j = outcome_to_json(out)
    assert len(j["grasps"]) == 3 and all(g["width"] is None for g in j["grasps"])
    assert j["grasps"][0]["pose"]["position"]["x"] > 1.0  # the origin was applied
    assert "grasp_width" not in {t.name for t in oip.output_tensors(out)}


def test_the_sdk_and_the_cli_take_exactly_the_declared_fields() -> None:
    from vgiga_cli import app

    with Client("http://127.0.0.1:9") as c, pytest.raises(
            TypeError, match="unexpected keyword argument 'max_grasp'"):
        c.detect(demo_tsdf(), max_grasp=3)  # refused before anything is sent
    parser = app.build_parser()
    args = parser.parse_args(["detect", "t.npy", "--origin", "1", "2", "3", "--max-grasps",
                              "4", "--include-mesh", "--model", "giga"])
    given = {name: getattr(args, name) for name in FIELDS}
    assert given == {**dict.fromkeys(FIELDS), "origin": [1.0, 2.0, 3.0], "max_grasps": 4,
                     "include_mesh": True, "model": "giga"}
