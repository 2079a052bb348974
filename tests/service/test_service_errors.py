"""Every row of the error table (docs/api.md) on both transports, with the same code,
message and field; after each, the server answers the next good request."""

from __future__ import annotations

import base64
import gzip
import io
import json
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from serverproc import FAST, Server, start_server

from vgiga_client import Client, DeadlineExceeded, InvalidRequest, NotFound, Unavailable
from vgiga_proto import oip_pb2, oip_pb2_grpc, vgiga_pb2, vgiga_pb2_grpc

MAX_BODY = 400_000  # fits the JSON of one grid (about 341 kB), not 500 kB of bytes


@pytest.fixture(scope="module")
def server(repo: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start_server(repo, tmp_path_factory.mktemp("log") / "server.log", "--max-body-bytes",
                     str(MAX_BODY), "--max-queue", "1", "--workers", "1", "--max-batch", "1")
    yield s
    s.stop()


@pytest.fixture(scope="module")
def channel(server: Server) -> Iterator[grpc.Channel]:
    with grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch:
        yield ch


@pytest.fixture(autouse=True)
def still_serving(server: Server, channel: grpc.Channel, tsdf: np.ndarray) -> Iterator[None]:
    yield
    assert server.alive()
    cheap = {"num_samples": 1, "max_grasps": 1, "min_quality": 0.0}
    r = httpx.post(f"{server.url}/detect", params={k: str(v) for k, v in cheap.items()},
                   content=tsdf.tobytes(), headers={"Content-Type": "application/octet-stream"},
                   timeout=60)
    assert r.status_code == 200, r.text
    resp = vgiga_pb2_grpc.GraspDetectionStub(channel).Detect(
        _proto(tsdf.tobytes(), **cheap), timeout=60)
    assert len(resp.grasps) == 1


def _proto(data: bytes, shape: list[int] | None = None, dtype: str = "float32",
           **fields: object) -> vgiga_pb2.DetectRequest:
    req = vgiga_pb2.DetectRequest(tsdf=vgiga_pb2.Tsdf(shape=shape or [40, 40, 40], dtype=dtype,
                                                      data=data))
    for k, v in {**FAST, **fields}.items():
        if k == "origin":
            req.origin.CopyFrom(vgiga_pb2.Vec3(x=v[0], y=v[1], z=v[2]))
        else:
            setattr(req, k, v)
    return req


def _json(data: bytes, shape: list[int] | None = None, dtype: str = "float32",
          **fields: object) -> dict:
    return {"tsdf": {"shape": shape or [40, 40, 40], "dtype": dtype,
                     "data": base64.b64encode(data).decode()}, **FAST, **fields}


def rest_error(server: Server, body: dict | None = None, **kw: object) -> tuple[int, dict, dict]:
    if body is not None:
        kw["json"] = body
    r = httpx.post(f"{server.url}/detect", timeout=60, **kw)
    return r.status_code, r.json(), dict(r.headers)


def grpc_error(channel: grpc.Channel, req: vgiga_pb2.DetectRequest,
               timeout: float = 60) -> tuple[grpc.StatusCode, str, dict]:
    with pytest.raises(grpc.RpcError) as info:
        vgiga_pb2_grpc.GraspDetectionStub(channel).Detect(req, timeout=timeout)
    e = info.value
    return e.code(), e.details(), dict(e.trailing_metadata() or ())


def _grid(tsdf: np.ndarray, at: tuple[int, int, int], value: float) -> bytes:
    g = tsdf.copy()
    g[at] = value
    return g.astype("<f4").tobytes()


# name -> (tsdf bytes or a function of the grid, shape, dtype, extra fields, field blamed)
BAD_INPUT = {
    "wrong shape": (lambda t: t[:, :, :20].tobytes(), [40, 40, 20], "float32", {}, "tsdf.shape"),
    "wrong dtype": (lambda t: t.astype("<f2").tobytes(), None, "float16", {}, "tsdf.dtype"),
    "wrong byte count": (lambda t: t.tobytes()[:-4], None, "float32", {}, "tsdf.data"),
    "NaN": (lambda t: _grid(t, (3, 4, 5), np.nan), None, "float32", {}, "tsdf.data"),
    "Inf": (lambda t: _grid(t, (3, 4, 5), np.inf), None, "float32", {}, "tsdf.data"),
    "value above 1": (lambda t: _grid(t, (0, 0, 0), 1.5), None, "float32", {}, "tsdf.data"),
    "value below 0": (lambda t: _grid(t, (0, 0, 0), -0.25), None, "float32", {}, "tsdf.data"),
    "max_grasps 0": (None, None, "float32", {"max_grasps": 0}, "max_grasps"),
    "num_samples 65": (None, None, "float32", {"num_samples": 65}, "num_samples"),
    "min_quality 1.5": (None, None, "float32", {"min_quality": 1.5}, "min_quality"),
    "temperature -1": (None, None, "float32", {"temperature": -1.0}, "temperature"),
    "voxel_size 0": (None, None, "float32", {"voxel_size": 0.0}, "voxel_size"),
    "seed -1": (None, None, "float32", {"seed": -1}, "seed"),
    "version 0": (None, None, "float32", {"version": 0}, "version"),
    "origin far away": (None, None, "float32", {"origin": [0.0, 0.0, 1e9]}, "origin.z"),
    "bad model name": (None, None, "float32", {"model": "a/b"}, "model"),
    # far free space sent as ~1: ~43 000 band centres x 64 samples, over VGIGA_MAX_SAMPLES
    "too many samples": (lambda t: np.full_like(t, 0.9).tobytes(), None, "float32",
                         {"num_samples": 64}, "num_samples"),
}


@pytest.mark.parametrize("row", list(BAD_INPUT))
def test_bad_input_is_422_and_invalid_argument_with_the_same_message(
        row: str, server: Server, channel: grpc.Channel, tsdf: np.ndarray) -> None:
    make, shape, dtype, fields, blamed = BAD_INPUT[row]
    data = make(tsdf) if make else tsdf.tobytes()
    status, body, _ = rest_error(server, _json(data, shape, dtype, **fields))
    assert status == 422, body
    assert body["error"]["code"] == "invalid_argument"
    assert body["error"]["field"] == blamed
    assert body["error"]["message"].startswith(blamed + ":")
    code, message, trailers = grpc_error(channel, _proto(data, shape, dtype, **fields))
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    assert message == body["error"]["message"]
    assert trailers["vgiga-error-field"] == blamed


@pytest.mark.parametrize(("fields", "blamed"), [({"model": "nope"}, "model"),
                                                ({"version": 99}, "version")])
def test_unknown_model_or_version_is_404_and_not_found(
        fields: dict, blamed: str, server: Server, channel: grpc.Channel,
        tsdf: np.ndarray) -> None:
    status, body, _ = rest_error(server, _json(tsdf.tobytes(), **fields))
    assert status == 404 and body["error"]["field"] == blamed
    code, message, _ = grpc_error(channel, _proto(tsdf.tobytes(), **fields))
    assert code == grpc.StatusCode.NOT_FOUND and message == body["error"]["message"]
    # The same over the OIP routes.
    r = httpx.post(f"{server.url}/v2/models/nope/infer", timeout=30, json={
        "inputs": [{"name": "tsdf", "datatype": "FP32", "shape": [40, 40, 40],
                    "data": [0.0] * 64000}]})
    assert r.status_code == 404 and "nope" in r.json()["error"]


def test_oversized_body_is_413_and_resource_exhausted(server: Server, channel: grpc.Channel,
                                                      tsdf: np.ndarray) -> None:
    big = b"\0" * (MAX_BODY + 100_000)
    status, body, _ = rest_error(server, content=big,
                                 headers={"Content-Type": "application/octet-stream"})
    assert status == 413 and body["error"]["code"] == "too_large"
    # A small gzip body that inflates past the cap is refused, not inflated.
    status, body, _ = rest_error(server, content=gzip.compress(big), headers={
        "Content-Type": "application/octet-stream", "Content-Encoding": "gzip"})
    assert status == 413
    code, _, _ = grpc_error(channel, _proto(big))
    assert code == grpc.StatusCode.RESOURCE_EXHAUSTED


def test_overload_is_503_with_retry_after_and_unavailable(
        server: Server, channel: grpc.Channel, tsdf: np.ndarray) -> None:
    slow = dict(FAST, num_samples=32)
    params = {k: str(v) for k, v in slow.items()}

    def rest_call(_: int) -> tuple[int, str | None]:
        r = httpx.post(f"{server.url}/detect", params=params, content=tsdf.tobytes(), timeout=60,
                       headers={"Content-Type": "application/octet-stream"})
        return r.status_code, r.headers.get("retry-after")

    def grpc_call(_: int) -> grpc.StatusCode:
        try:
            vgiga_pb2_grpc.GraspDetectionStub(channel).Detect(_proto(tsdf.tobytes(), **slow),
                                                             timeout=60)
        except grpc.RpcError as e:
            return e.code()
        return grpc.StatusCode.OK

    with ThreadPoolExecutor(6) as pool:
        rest = list(pool.map(rest_call, range(6)))
    assert {s for s, _ in rest} == {200, 503}
    assert all(ra is not None and int(ra) >= 1 for s, ra in rest if s == 503)
    with ThreadPoolExecutor(6) as pool:
        codes = set(pool.map(grpc_call, range(6)))
    assert codes == {grpc.StatusCode.OK, grpc.StatusCode.UNAVAILABLE}


def test_client_deadline_is_504_and_deadline_exceeded(server: Server, channel: grpc.Channel,
                                                     tsdf: np.ndarray) -> None:
    status, body, _ = rest_error(server, _json(tsdf.tobytes(), num_samples=32),
                                 headers={"X-Timeout-Ms": "5"})
    assert status == 504 and body["error"]["code"] == "deadline_exceeded"
    code, _, _ = grpc_error(channel, _proto(tsdf.tobytes(), num_samples=32), timeout=0.005)
    assert code == grpc.StatusCode.DEADLINE_EXCEEDED


def test_sdk_raises_the_same_exceptions_on_both_transports(server: Server,
                                                           tsdf: np.ndarray) -> None:
    for url in (server.url, server.grpc):
        with Client(url) as c:
            with pytest.raises(InvalidRequest) as e:
                c.detect(tsdf, max_grasps=0)
            assert e.value.field == "max_grasps"
            with pytest.raises(InvalidRequest) as e:
                c.detect(tsdf[:, :, :39])
            assert e.value.field == "tsdf.shape"
            with pytest.raises(NotFound):
                c.detect(tsdf, model="nope")
            with pytest.raises(DeadlineExceeded):
                c.detect(tsdf, num_samples=32, timeout=0.005)
            with pytest.raises(NotFound):
                c.model("nope")
    with Client("http://127.0.0.1:9") as c, pytest.raises(Unavailable):
        c.models()


@pytest.mark.parametrize(("kw", "status", "blamed"), [
    ({"content": b"{not json", "headers": {"Content-Type": "application/json"}}, 422, "body"),
    ({"content": b"x", "headers": {"Content-Type": "text/plain"}}, 415, "Content-Type"),
    ({"content": b"x", "headers": {"Content-Type": "application/octet-stream",
                                   "Content-Encoding": "br"}}, 415, "Content-Encoding"),
    ({"content": b"not gzip", "headers": {"Content-Type": "application/octet-stream",
                                          "Content-Encoding": "gzip"}}, 422, "body"),
    ({"content": b"\x93NUMPY garbage", "headers": {"Content-Type": "application/x-npy"}}, 422,
     "tsdf"),
    ({"json": {"tsdf": {"shape": [40, 40, 40], "dtype": "float32", "data": "@@@"}}}, 422,
     "tsdf.data"),
    ({"content": gzip.compress(b"x" * 10) + b"JUNK",
      "headers": {"Content-Type": "application/octet-stream", "Content-Encoding": "gzip"}},
     422, "body"),
    ({"content": bytes(256000), "params": [("max_grasps", "1"), ("max_grasps", "2")],
      "headers": {"Content-Type": "application/octet-stream"}}, 422, "max_grasps"),
    ({"json": {"max_grasp": 3}}, 422, "max_grasp"),
    ({"json": [1, 2]}, 422, "body"),
    ({"json": {}, "headers": {"X-Timeout-Ms": "soon"}}, 422, "X-Timeout-Ms"),
    ({"json": {}, "headers": {"X-Request-Id": "bad id with spaces"}}, 422, "x-request-id"),
    # 2 kB of brackets used to overflow the parser's stack: a 500
    ({"content": b'{"tsdf":' + b"[" * 5000 + b"]" * 5000 + b"}",
      "headers": {"Content-Type": "application/json"}}, 422, "body"),
    ({"content": b'{"max_grasps": 1, "max_grasps": 900}',
      "headers": {"Content-Type": "application/json"}}, 422, "body"),
])
def test_rest_only_rows(kw: dict, status: int, blamed: str, server: Server) -> None:
    code, body, _ = rest_error(server, **kw)
    assert code == status, body
    assert body["error"]["field"] == blamed


def _npy(shape: tuple, descr: str, data: bytes) -> bytes:
    out = io.BytesIO()
    np.lib.format.write_array_header_1_0(out, {"descr": descr, "fortran_order": False,
                                               "shape": shape})
    return out.getvalue() + data


@pytest.mark.parametrize(("body", "blamed", "words"), [
    # a header that declares 8 * 10^18 bytes: refused from the header, nothing allocated
    (_npy((10**6, 10**6, 10**6), "<f4", bytes(1000)), "tsdf.shape", "got [1000000,"),
    (_npy((40, 40, 40), "<f8", bytes(1000)), "tsdf.dtype", "float64"),
    (_npy((40, 40, 40), "<f4", bytes(100)), "tsdf", "holds 100 bytes of data"),
    (b"PK\x03\x04" + bytes(100), "tsdf", "archive"),
    (_npy((40, 40, 40), "<f4", bytes(256000) + b"JUNK"), "tsdf", "256004 bytes of data"),
])
def test_npy_header_is_checked_before_the_data(server: Server, body: bytes, blamed: str,
                                               words: str) -> None:
    code, err, _ = rest_error(server, content=body,
                              headers={"Content-Type": "application/x-npy"})
    assert code == 422 and err["error"]["field"] == blamed, err
    assert words in err["error"]["message"], err


def test_error_answers_echo_the_request_id(server: Server) -> None:
    code, body, headers = rest_error(server, {"max_grasps": 0},
                                     headers={"X-Request-Id": "cell-7:try-2"})
    assert code == 422 and body["request_id"] == "cell-7:try-2"
    assert headers["x-request-id"] == "cell-7:try-2"


def test_every_transport_returns_the_request_id_with_an_error(server: Server,
                                                              channel: grpc.Channel,
                                                              tsdf: np.ndarray) -> None:
    """A robot's log line can be matched to the server's for a refused request too."""
    url = f"{server.url}/v2/models/vgiga/infer"
    r = httpx.post(url, timeout=30, content=b"{not json", headers={"X-Request-Id": "oip-1"})
    assert r.status_code == 422 and r.headers["x-request-id"] == "oip-1", r.text
    r = httpx.post(url, timeout=30, json={"id": "oip-2", "inputs": []})
    assert r.status_code == 422 and r.headers["x-request-id"] == "oip-2", r.text
    r = httpx.post(url, timeout=30, content=b"")
    assert r.status_code == 422 and len(r.headers["x-request-id"]) > 0, r.text
    raw = tsdf.astype("<f4").tobytes()
    head = json.dumps({"id": "oip-3", "parameters": dict(FAST), "inputs": [
        {"name": "tsdf", "datatype": "FP32", "shape": [40, 40, 40],
         "parameters": {"binary_data_size": len(raw)}}]}).encode()
    r = httpx.post(url, timeout=60, content=head + raw,
                   headers={"Inference-Header-Content-Length": str(len(head)),
                            "Content-Type": "application/octet-stream"})
    assert r.status_code == 200 and r.headers["x-request-id"] == "oip-3" == r.json()["id"]

    with pytest.raises(grpc.RpcError) as info:
        vgiga_pb2_grpc.GraspDetectionStub(channel).Detect(
            _proto(tsdf.tobytes(), max_grasps=0), timeout=30,
            metadata=[("x-request-id", "grpc-err-1")])
    assert dict(info.value.trailing_metadata())["x-request-id"] == "grpc-err-1"
    with pytest.raises(grpc.RpcError) as info:
        vgiga_pb2_grpc.GraspDetectionStub(channel).Detect(_proto(b"short"), timeout=30)
    assert len(dict(info.value.trailing_metadata())["x-request-id"]) > 0
    with pytest.raises(grpc.RpcError) as info:
        oip_pb2_grpc.GRPCInferenceServiceStub(channel).ModelInfer(
            oip_pb2.ModelInferRequest(model_name="vgiga", id="grpc-oip-1"), timeout=30)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert dict(info.value.trailing_metadata())["x-request-id"] == "grpc-oip-1"


def test_unknown_routes_and_methods_get_the_error_body(server: Server) -> None:
    r = httpx.get(f"{server.url}/detect", timeout=30)
    assert r.status_code == 405 and r.json()["error"]["code"] == "method_not_allowed"
    assert r.headers["allow"] == "POST" and "GET" in r.json()["error"]["message"]
    r = httpx.post(f"{server.url}/detekt", timeout=30, json={})
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
    assert "/detekt" in r.json()["error"]["message"]


def test_pickled_npy_is_refused(server: Server, tsdf: np.ndarray, tmp_path: Path) -> None:
    arr = np.empty(1, dtype=object)
    arr[0] = {"evil": True}
    np.save(tmp_path / "p.npy", arr, allow_pickle=True)
    code, body, _ = rest_error(server, content=(tmp_path / "p.npy").read_bytes(),
                               headers={"Content-Type": "application/x-npy"})
    assert code == 422 and "pickle" in body["error"]["message"]


def test_oip_bad_input_gives_the_same_message(server: Server, channel: grpc.Channel,
                                              tsdf: np.ndarray) -> None:
    _, body, _ = rest_error(server, _json(tsdf[:, :, :20].tobytes(), [40, 40, 20]))
    expected = body["error"]["message"]
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", timeout=30, json={
        "inputs": [{"name": "tsdf", "datatype": "FP32", "shape": [40, 40, 20],
                    "data": tsdf[:, :, :20].reshape(-1).tolist()}]})
    assert r.status_code == 422 and r.json() == {"error": expected}
    stub = oip_pb2_grpc.GRPCInferenceServiceStub(channel)
    req = oip_pb2.ModelInferRequest(model_name="vgiga")
    req.inputs.add(name="tsdf", datatype="FP32", shape=[40, 40, 20])
    req.raw_input_contents.append(tsdf[:, :, :20].tobytes())
    with pytest.raises(grpc.RpcError) as e:
        stub.ModelInfer(req, timeout=30)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and e.value.details() == expected
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", timeout=30, json={
        "parameters": {"max_grasps": 0},
        "inputs": [{"name": "tsdf", "datatype": "FP32", "shape": [40, 40, 40],
                    "data": [0.0] * 64000}]})
    assert r.status_code == 422 and r.json()["error"].startswith("max_grasps:")


_TSDF_IN = {"name": "tsdf", "datatype": "FP32", "shape": [40, 40, 40], "data": [0.0] * 64000}


@pytest.mark.parametrize(("doc", "blamed"), [
    ({"inputs": [_TSDF_IN], "parameters": {"binary_data_output": "yes"}},
     "parameters.binary_data_output"),
    ({"inputs": [_TSDF_IN], "parameters": {"binary_data_output": 1}},
     "parameters.binary_data_output"),
    ({"inputs": [_TSDF_IN], "parameters": {"max_grasps": 3.5}}, "max_grasps"),
    ({"inputs": [_TSDF_IN], "parameters": {"include_mesh": 1}}, "include_mesh"),
    ({"inputs": [_TSDF_IN], "parameters": {"origin": [0, 0, 0]}}, "parameters.origin"),
    ({"inputs": [_TSDF_IN, dict(_TSDF_IN, shape=[1], data=[0.5])]}, "inputs[tsdf]"),
])
def test_oip_parameters_have_the_fields_types(server: Server, doc: dict, blamed: str) -> None:
    """A typed parameter has its field's JSON type, as in the /detect body (a wrong one
    used to be read as text: binary_data_output "yes" silently meant JSON outputs)."""
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", timeout=30, json=doc)
    assert r.status_code == 422, r.text
    assert r.json()["error"].startswith(f"{blamed}:"), r.text


def test_oip_string_parameters_read_as_query_values(server: Server) -> None:
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", timeout=60, json={
        "inputs": [_TSDF_IN], "parameters": {"max_grasps": "2", "num_samples": "1",
                                             "binary_data_output": "true"}})
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", timeout=60, json={
        "inputs": [_TSDF_IN], "parameters": {"max_grasps": "two"}})
    assert r.status_code == 422 and r.json()["error"].startswith("max_grasps:")


@pytest.mark.parametrize(("body", "says"), [
    (b'{"inputs":' + b"[" * 5000 + b"]" * 5000 + b"}", "nested too deeply"),
    (b'{"inputs": [], "inputs": []}', "names the key 'inputs' twice"),
])
def test_oip_rest_unreadable_header_is_422(server: Server, body: bytes, says: str) -> None:
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", timeout=30, content=body)
    assert r.status_code == 422 and r.json()["error"].startswith("body:"), r.text
    assert says in r.json()["error"]


@pytest.mark.parametrize("method", ["/vgiga.v1.GraspDetection/Detect",
                                    "/inference.GRPCInferenceService/ModelInfer"])
def test_grpc_bytes_that_are_no_message_are_invalid_argument(server: Server,
                                                             channel: grpc.Channel,
                                                             method: str) -> None:
    call = channel.unary_unary(method, request_serializer=None, response_deserializer=None)
    with pytest.raises(grpc.RpcError) as info:
        call(b"\xff\xff\xff\xff\x0f\x01\x02", timeout=30)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT, info.value.details()
    assert info.value.details().startswith("request: not a valid protobuf message")
    trailers = dict(info.value.trailing_metadata())
    assert trailers["vgiga-error-code"] == "invalid_argument"
    assert trailers["vgiga-error-field"] == "request"
    metrics = httpx.get(f"{server.url}/metrics", timeout=30).text
    assert f'route="{method}",status="INVALID_ARGUMENT"' in metrics


def test_grpc_infer_raw_and_contents_together_is_refused(channel: grpc.Channel,
                                                         tsdf: np.ndarray) -> None:
    req = oip_pb2.ModelInferRequest(model_name="vgiga")
    t = req.inputs.add(name="tsdf", datatype="FP32", shape=[40, 40, 40])
    t.contents.fp32_contents.append(0.0)
    req.raw_input_contents.append(tsdf.tobytes())
    with pytest.raises(grpc.RpcError) as info:
        oip_pb2_grpc.GRPCInferenceServiceStub(channel).ModelInfer(req, timeout=30)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.details().startswith("inputs[tsdf].contents:")


def test_every_rest_error_carries_a_request_id(server: Server) -> None:
    for method, path in (("GET", "/models/nope"), ("GET", "/nope"), ("GET", "/detect"),
                         ("GET", "/v2/models/nope")):
        r = httpx.request(method, f"{server.url}{path}", timeout=30,
                          headers={"X-Request-Id": "ask-9"})
        assert r.status_code >= 400 and r.headers["x-request-id"] == "ask-9", (path, r.text)
        if not path.startswith("/v2"):
            assert r.json()["request_id"] == "ask-9"
    r = httpx.get(f"{server.url}/models/nope", timeout=30)
    assert len(r.headers["x-request-id"]) > 0 and r.json()["request_id"] == r.headers[
        "x-request-id"]


@pytest.mark.parametrize(("doc", "blamed"), [
    ({"id": 5, "inputs": [_TSDF_IN]}, "id"),
    ({"inputs": [dict(_TSDF_IN, datatype=["FP32"])]}, "inputs[tsdf].datatype"),
    ({"inputs": [dict(_TSDF_IN, parameters=[1])]}, "inputs[tsdf].parameters"),
    ({"inputs": [dict(_TSDF_IN, shape=[2**70], data=[0.0])]}, "inputs[tsdf].data"),
    ({"inputs": [dict(_TSDF_IN, shape=[40, 40, True])]}, "inputs[tsdf].shape"),
    ({"inputs": [_TSDF_IN], "outputs": 5}, "outputs"),
    ({"inputs": [_TSDF_IN], "outputs": [{"name": "grasp_position", "parameters": [1]}]},
     "outputs[grasp_position].parameters"),
    ({"inputs": [_TSDF_IN], "outputs": [{"name": "grasp_quality",
                                         "parameters": {"binary_data": "yes"}}]},
     "outputs[grasp_quality].parameters.binary_data"),
    ({"inputs": [_TSDF_IN], "outputs": [{"name": "nope"}]}, "outputs[nope]"),
    ({"inputs": [dict(_TSDF_IN, data=None, parameters={"binary_data_size": -5})]},
     "inputs[tsdf].parameters.binary_data_size"),
])
def test_oip_rest_malformed_header_is_422_naming_the_field(server: Server, doc: dict,
                                                           blamed: str) -> None:
    """Wrong JSON types anywhere in the inference header are the caller's error (not a
    500), refused before any inference runs."""
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", timeout=30, json=doc)
    assert r.status_code == 422, r.text
    assert r.json()["error"].startswith(f"{blamed}:"), r.text


def test_oip_rest_binary_data_is_per_output(server: Server, tsdf: np.ndarray) -> None:
    raw = tsdf.astype("<f4").tobytes()
    head = json.dumps({
        "parameters": dict(FAST),
        "inputs": [{"name": "tsdf", "datatype": "FP32", "shape": [40, 40, 40],
                    "parameters": {"binary_data_size": len(raw)}}],
        "outputs": [{"name": "grasp_quality", "parameters": {"binary_data": True}},
                    {"name": "grasp_position", "parameters": {"binary_data": False}}]}).encode()
    r = httpx.post(f"{server.url}/v2/models/vgiga/infer", timeout=60, content=head + raw,
                   headers={"Inference-Header-Content-Length": str(len(head)),
                            "Content-Type": "application/octet-stream"})
    assert r.status_code == 200, r.text
    n = int(r.headers["inference-header-content-length"])
    head = json.loads(r.content[:n])
    quality, position = head["outputs"]
    assert quality["shape"][0] == FAST["max_grasps"]  # grasps to send, so not vacuous
    assert "data" not in quality and len(position["data"]) == 3 * quality["shape"][0]
    assert quality["parameters"]["binary_data_size"] == len(r.content) - n == 8 * len(
        position["data"]) // 3


def test_control_endpoints_are_off_without_a_token(server: Server,
                                                  channel: grpc.Channel) -> None:
    r = httpx.post(f"{server.url}/models/vgiga/reload", timeout=30,
                   headers={"Authorization": "Bearer guess"})
    assert r.status_code == 403 and r.json()["error"]["code"] == "permission_denied"
    with pytest.raises(grpc.RpcError) as e:
        vgiga_pb2_grpc.GraspDetectionStub(channel).ReloadModel(
            vgiga_pb2.ReloadModelRequest(name="vgiga"), timeout=30)
    assert e.value.code() == grpc.StatusCode.PERMISSION_DENIED


def test_error_counts_reach_the_metrics(server: Server) -> None:
    text = httpx.get(f"{server.url}/metrics", timeout=30).text
    assert 'route="/detect",status="422"' in text
    assert 'status="INVALID_ARGUMENT"' in text
    assert json.dumps("503")[1:-1] in text
