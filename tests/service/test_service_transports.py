"""Every transport reaches the same pipeline: REST JSON, REST binary (octet-stream, .npy,
gzip), gRPC, and the Open Inference Protocol (REST JSON, REST binary tensors, gRPC) give
identical grasps for the same request and seed; a second replica gives the same answer."""

from __future__ import annotations

import base64
import gzip
import io
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from serverproc import FAST, Server, oip_binary_outputs, start_server

from vgiga_client import Client
from vgiga_proto import oip_pb2, oip_pb2_grpc, vgiga_pb2, vgiga_pb2_grpc
from vgiga_service.schemas import DetectResponse

QUERY = {k: str(v) for k, v in FAST.items()}


def json_body(tsdf: np.ndarray, **fields: object) -> dict:
    return {"tsdf": {"shape": [40, 40, 40], "dtype": "float32",
                     "data": base64.b64encode(tsdf.astype("<f4").tobytes()).decode()},
            **FAST, **fields}


def canon_rest(body: dict) -> list[tuple]:
    return [(g["pose"]["position"]["x"], g["pose"]["position"]["y"], g["pose"]["position"]["z"],
             g["pose"]["orientation"]["x"], g["pose"]["orientation"]["y"],
             g["pose"]["orientation"]["z"], g["pose"]["orientation"]["w"], g["width"],
             g["quality"], tuple(g["center"]), g["sample"]) for g in body["grasps"]]


def canon_proto(resp: vgiga_pb2.DetectResponse) -> list[tuple]:
    return [(g.pose.position.x, g.pose.position.y, g.pose.position.z, g.pose.orientation.x,
             g.pose.orientation.y, g.pose.orientation.z, g.pose.orientation.w,
             g.width if g.HasField("width") else None, g.quality, tuple(g.center), g.sample)
            for g in resp.grasps]


def canon_oip(outputs: dict[str, np.ndarray]) -> list[tuple]:
    n = len(outputs["grasp_quality"])
    width = outputs.get("grasp_width")
    return [(*map(float, outputs["grasp_position"][i]),
             *map(float, outputs["grasp_orientation"][i]),
             None if width is None else float(width[i]), float(outputs["grasp_quality"][i]),
             tuple(int(c) for c in outputs["grasp_center"][i]), int(outputs["grasp_sample"][i]))
            for i in range(n)]


_NP = {"FP64": "<f8", "FP32": "<f4", "INT32": "<i4"}


def oip_rest_outputs(body: dict) -> dict[str, np.ndarray]:
    return {o["name"]: np.asarray(o["data"], dtype=_NP[o["datatype"]]).reshape(o["shape"])
            for o in body["outputs"]}


@pytest.fixture(scope="module")
def reference(server: Server, tsdf: np.ndarray) -> list[tuple]:
    r = httpx.post(f"{server.url}/detect", json=json_body(tsdf), timeout=60)
    assert r.status_code == 200, r.text
    grasps = canon_rest(r.json())
    assert len(grasps) == FAST["max_grasps"]
    return grasps


def test_rest_json_response_matches_schema(server: Server, tsdf: np.ndarray) -> None:
    r = httpx.post(f"{server.url}/detect", json=json_body(tsdf), timeout=60,
                   headers={"X-Request-Id": "abc-123"})
    body = DetectResponse.model_validate(r.json())
    assert body.request_id == "abc-123" == r.headers["x-request-id"]
    assert body.model.name == "vgiga" and body.model.version == 1
    assert len(body.model.digest) == 64
    assert [g.quality for g in body.grasps] == sorted((g.quality for g in body.grasps),
                                                     reverse=True)
    for g in body.grasps:
        q = g.pose.orientation
        assert abs(np.linalg.norm([q.x, q.y, q.z, q.w]) - 1) < 1e-6
        assert g.width is None  # this model predicts no width
    for stage in ("parse", "queue", "inference", "total"):
        assert body.timing_ms[stage] >= 0


def test_rest_binary_bodies_match_json(server: Server, tsdf: np.ndarray,
                                       reference: list[tuple]) -> None:
    raw = tsdf.astype("<f4").tobytes()
    r = httpx.post(f"{server.url}/detect", params=QUERY, content=raw, timeout=60,
                   headers={"Content-Type": "application/octet-stream"})
    assert canon_rest(r.json()) == reference
    buf = io.BytesIO()
    np.save(buf, tsdf.astype(">f4"))  # big-endian on purpose: the server reads either order
    r = httpx.post(f"{server.url}/detect", params=QUERY, content=buf.getvalue(), timeout=60,
                   headers={"Content-Type": "application/x-npy"})
    assert canon_rest(r.json()) == reference
    r = httpx.post(f"{server.url}/detect", params=QUERY, content=gzip.compress(raw), timeout=60,
                   headers={"Content-Type": "application/octet-stream",
                            "Content-Encoding": "gzip"})
    assert canon_rest(r.json()) == reference
    r = httpx.post(f"{server.url}/detect", content=gzip.compress(
        json.dumps(json_body(tsdf)).encode()), timeout=60,
        headers={"Content-Type": "application/json", "Content-Encoding": "gzip"})
    assert canon_rest(r.json()) == reference


def test_grpc_matches_rest(server: Server, tsdf: np.ndarray, reference: list[tuple]) -> None:
    with grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch:
        stub = vgiga_pb2_grpc.GraspDetectionStub(ch)
        req = vgiga_pb2.DetectRequest(tsdf=vgiga_pb2.Tsdf(shape=[40, 40, 40], dtype="float32",
                                                          data=tsdf.astype("<f4").tobytes()),
                                      **FAST)
        resp = stub.Detect(req, timeout=60, metadata=[("x-request-id", "grpc-1")])
    assert canon_proto(resp) == reference
    assert resp.request_id == "grpc-1"
    assert (resp.model.name, resp.model.version) == ("vgiga", 1)


def test_sdk_same_answer_on_both_transports(server: Server, tsdf: np.ndarray,
                                            reference: list[tuple]) -> None:
    answers = []
    for url, encoding in ((server.url, "binary"), (server.url, "json"), (server.grpc, "binary")):
        with Client(url, encoding=encoding) as c:
            resp = c.detect(tsdf, **FAST)
        answers.append([(*g.position, *g.orientation, g.width, g.quality, g.center, g.sample)
                        for g in resp.grasps])
    assert answers[0] == answers[1] == answers[2] == reference


def test_origin_and_voxel_size_move_grasps_into_the_callers_frame(
        server: Server, tsdf: np.ndarray, reference: list[tuple]) -> None:
    origin = (1.0, -2.0, 0.5)
    r = httpx.post(f"{server.url}/detect", json=json_body(tsdf, origin=list(origin)), timeout=60)
    moved = canon_rest(r.json())
    assert [m[7:] for m in moved] == [g[7:] for g in reference]
    np.testing.assert_allclose([m[:3] for m in moved],
                               np.array([g[:3] for g in reference]) + origin, atol=1e-9)


def test_oip_rest_json_and_binary_match(server: Server, tsdf: np.ndarray,
                                        reference: list[tuple]) -> None:
    params = {k: v for k, v in FAST.items()}
    doc = {"id": "oip-1", "parameters": params,
           "inputs": [{"name": "tsdf", "datatype": "FP32", "shape": [40, 40, 40],
                       "data": tsdf.astype(np.float32).reshape(-1).tolist()}]}
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", json=doc, timeout=60)
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["model_name"], body["model_version"], body["id"]) == ("vgiga", "1", "oip-1")
    assert canon_oip(oip_rest_outputs(body)) == reference
    assert len(body["parameters"]["model_digest"]) == 64

    raw = tsdf.astype("<f4").tobytes()
    head = json.dumps({"parameters": dict(params, binary_data_output=True),
                       "inputs": [{"name": "tsdf", "datatype": "FP32", "shape": [1, 40, 40, 40],
                                   "parameters": {"binary_data_size": len(raw)}}]}).encode()
    r = httpx.post(f"{server.url}/v2/models/vgiga/versions/1/infer", content=head + raw,
                   timeout=60, headers={"Inference-Header-Content-Length": str(len(head)),
                                        "Content-Type": "application/octet-stream"})
    assert r.status_code == 200, r.text
    _, outputs = oip_binary_outputs(r.content, int(r.headers["inference-header-content-length"]))
    assert canon_oip(outputs) == reference


def test_oip_grpc_matches(server: Server, tsdf: np.ndarray, reference: list[tuple]) -> None:
    with grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch:
        stub = oip_pb2_grpc.GRPCInferenceServiceStub(ch)
        assert stub.ServerLive(oip_pb2.ServerLiveRequest()).live
        assert stub.ServerReady(oip_pb2.ServerReadyRequest()).ready
        assert stub.ModelReady(oip_pb2.ModelReadyRequest(name="vgiga", version="1")).ready
        with pytest.raises(grpc.RpcError) as e:  # an unknown model: NOT_FOUND, as in OIP
            stub.ModelReady(oip_pb2.ModelReadyRequest(name="nope"))
        assert e.value.code() is grpc.StatusCode.NOT_FOUND
        md = stub.ModelMetadata(oip_pb2.ModelMetadataRequest(name="vgiga"))
        assert md.versions == ["1"] and md.inputs[0].name == "tsdf"
        req = oip_pb2.ModelInferRequest(model_name="vgiga", model_version="1")
        for k, v in FAST.items():
            p = req.parameters[k]
            if isinstance(v, float):
                p.double_param = v
            else:
                p.int64_param = v
        req.inputs.add(name="tsdf", datatype="FP32", shape=[40, 40, 40])
        req.raw_input_contents.append(tsdf.astype("<f4").tobytes())
        resp = stub.ModelInfer(req, timeout=60)
        outputs = {o.name: np.frombuffer(raw, dtype=_NP[o.datatype]).reshape(o.shape)
                   for o, raw in zip(resp.outputs, resp.raw_output_contents, strict=True)}
        assert canon_oip(outputs) == reference
        # The same tensor as typed contents instead of raw bytes.
        req2 = oip_pb2.ModelInferRequest(model_name="vgiga", parameters=req.parameters)
        t = req2.inputs.add(name="tsdf", datatype="FP32", shape=[40, 40, 40])
        t.contents.fp32_contents.extend(tsdf.reshape(-1).tolist())
        resp2 = stub.ModelInfer(req2, timeout=60)
        assert list(resp2.raw_output_contents) == list(resp.raw_output_contents)


def test_deterministic_model_with_width(server: Server, tsdf: np.ndarray) -> None:
    with Client(server.url) as c:
        resp = c.detect(tsdf, model="giga", max_grasps=3, min_quality=0.0, num_samples=5)
    assert resp.model.name == "giga"
    assert all(g.width is not None and g.width > 0 and g.sample == 0 for g in resp.grasps)


def test_mesh_on_request(server: Server, tsdf: np.ndarray) -> None:
    with Client(server.grpc) as c:
        resp = c.detect(tsdf, include_mesh=True, max_grasps=1, num_samples=1)
    with Client(server.url) as c:
        rest = c.detect(tsdf, include_mesh=True, max_grasps=1, num_samples=1)
    if resp.mesh is None:
        pytest.skip("this random model reconstructs no surface")
    assert resp.mesh.vertices.shape[1] == 3 and resp.mesh.faces.shape[1] == 3
    np.testing.assert_array_equal(resp.mesh.vertices, rest.mesh.vertices)


def test_models_health_metrics_docs(server: Server) -> None:
    c = httpx.Client(base_url=server.url, timeout=30)
    models = c.get("/models").json()
    assert models["default_model"] == "vgiga"
    assert {m["name"] for m in models["models"]} == {"vgiga", "giga"}
    one = c.get("/models/giga").json()
    assert one["latest_version"] == 1 and one["versions"][0]["predicts_width"] is True
    assert c.get("/healthz").status_code == 200
    assert c.get("/readyz").json()["status"] == "ready"
    assert c.get("/v2/health/live").json() == {"live": True}
    assert c.get("/v2/health/ready").json() == {"ready": True}
    assert c.get("/v2").json()["extensions"] == ["binary_tensor_data", "parameters"]
    assert c.get("/v2/models/vgiga/ready").json()["ready"] is True
    assert c.get("/v2/models/vgiga/versions/1").json()["versions"] == ["1"]
    metrics = c.get("/metrics").text
    assert 'vgiga_requests_total{model="vgiga",route="/detect",status="200",transport="http",' \
           'version="1"}' in metrics
    assert 'route="/vgiga.v1.GraspDetection/Detect",status="OK"' in metrics
    assert 'vgiga_stage_seconds_bucket{le="0.001",stage="inference"}' in metrics
    assert "vgiga_in_flight_requests" in metrics
    api = c.get("/openapi.json").json()
    content = api["paths"]["/detect"]["post"]["requestBody"]["content"]
    assert set(content) == {"application/json", "application/octet-stream", "application/x-npy"}
    assert "max_grasps" in content["application/json"]["schema"]["properties"]
    assert c.get("/docs").status_code == 200


def test_grpc_health_and_reflection(server: Server) -> None:
    with grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch:
        health = health_pb2_grpc.HealthStub(ch)
        for name in ("", "vgiga.v1.GraspDetection", "inference.GRPCInferenceService"):
            r = health.Check(health_pb2.HealthCheckRequest(service=name), timeout=10)
            assert r.status == health_pb2.HealthCheckResponse.SERVING
        refl = reflection_pb2_grpc.ServerReflectionStub(ch)
        out = list(refl.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(
            list_services="")]), timeout=10))
        names = {s.name for s in out[0].list_services_response.service}
        assert {"vgiga.v1.GraspDetection", "inference.GRPCInferenceService",
                "grpc.health.v1.Health"} <= names
        out = list(refl.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(
            file_containing_symbol="vgiga.v1.GraspDetection")]), timeout=10))
        assert out[0].file_descriptor_response.file_descriptor_proto
        models = vgiga_pb2_grpc.GraspDetectionStub(ch).ListModels(vgiga_pb2.ListModelsRequest())
        assert models.default_model == "vgiga" and len(models.models) == 2


def test_second_replica_same_answer_and_nothing_written(
        repo: Path, tmp_path: Path, tsdf: np.ndarray, reference: list[tuple]) -> None:
    work = tmp_path / "cwd"
    work.mkdir()
    before = sorted((p.relative_to(repo), p.stat().st_mtime_ns) for p in repo.rglob("*"))
    other = start_server(repo, tmp_path / "replica.log", cwd=work)
    try:
        for _ in range(2):
            r = httpx.post(f"{other.url}/detect", json=json_body(tsdf), timeout=60)
            assert canon_rest(r.json()) == reference
    finally:
        other.stop()
    assert list(work.iterdir()) == []
    assert sorted((p.relative_to(repo), p.stat().st_mtime_ns) for p in repo.rglob("*")) == before


def test_batched_requests_get_the_same_answer_as_alone(server: Server, tsdf: np.ndarray,
                                                       reference: list[tuple]) -> None:
    def batch_stats() -> tuple[float, float]:
        text = httpx.get(f"{server.url}/metrics", timeout=30).text
        get = {ln.split(" ")[0]: float(ln.split(" ")[1]) for ln in text.splitlines()
               if ln.startswith(("vgiga_batch_size_sum", "vgiga_batch_size_count"))}
        return get["vgiga_batch_size_sum"], get["vgiga_batch_size_count"]

    s0, c0 = batch_stats()
    slow = dict(FAST, num_samples=32)
    with Client(server.url) as c:
        alone = c.detect(tsdf, **slow).grasps
    with ThreadPoolExecutor(6) as pool:
        answers = list(pool.map(lambda _: Client(server.grpc).detect(tsdf, **slow).grasps,
                                range(6)))
    s1, c1 = batch_stats()
    assert s1 - s0 > c1 - c0, "no two requests shared an encoder pass"
    assert all(a == alone for a in answers)
