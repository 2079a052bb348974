"""Detect from depth views (docs/api.md, "Detect from depth"): the recorded example ranks
grasps like the harness's TSDF of the same scene, grasps come back in a caller frame that
is turned and shifted against the workspace, and every error names its field the same
way on REST and gRPC, after which the server keeps serving. A real server on the shipped
models; real renders of real scenes.

Tolerances (stated here, used below): a depth view fused by the server and the same
image fused by the harness are the same grid up to float rounding of the pose product
(at most 0.1 % of the voxels differ by more than 1e-4), so the grasps of a deterministic
model agree to 0.5 mm and 0.5 degree. The recorded PNG is quantised to 1 mm, so against
the harness's TSDF of the un-quantised render the ranked grasps of `giga` have the same
centres in the same order for the top five, positions within 1.5 mm, qualities within
0.03 and orientations within 5 degrees (measured: 0 mm, 0.011, 1.6 degrees); the default
`vgiga-cvae`'s top three grasps come from the same centres (its latent samples make the
orientations at one centre differ more).
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Iterator
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from PIL import Image
from serverproc import OIP_DTYPES, Server, oip_binary_outputs, start_server

from vgiga_client import Client, DepthView, InvalidRequest, RequestTooLarge
from vgiga_sim.camera import CameraIntrinsic, eval_side_view, render
from vgiga_sim.scenes import SceneSpec, build_scene
from vgiga_sim.transform import Transform
from vgiga_sim.tsdf import TSDFVolume
from vgiga_sim.world import World

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "client" / "examples" / "depth"
SPEC = ROOT / "client" / "examples" / "scene_pile_seed0.json"
DETERMINISTIC = {"model": "giga", "max_grasps": 8, "seed": 0, "min_quality": 0.0}
# Two caller frames, turned and shifted against the workspace (the grid's corner in them).
FRAMES = {
    "yaw-shift": Transform.from_pose([0.45, -0.30, 0.72], [0.0, 0.0, 0.38268343, 0.92387953]),
    "tilted": Transform.from_pose([-1.2, 0.4, 0.1], [0.1830127, 0.5, -0.1830127, 0.8235571]),
}
SMALL = CameraIntrinsic(64, 48, 54.0, 54.0, 32.0, 24.0)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start_server(ROOT / "models", tmp_path_factory.mktemp("log") / "server.log")
    yield s
    s.stop()


@pytest.fixture(scope="module")
def scene_depth() -> dict[str, np.ndarray]:
    """The example's scene seen by the side-view camera, at full size and small."""
    with World(0) as world:
        build_scene(world, SceneSpec.load(SPEC))
        return {"full": render(world.client, CameraIntrinsic(), eval_side_view())[0],
                "small": render(world.client, SMALL, eval_side_view())[0]}


def _harness_grid(depth: np.ndarray) -> np.ndarray:
    volume = TSDFVolume()
    volume.integrate(depth, CameraIntrinsic(), eval_side_view())
    return volume.get_grid()


def _intrinsics(intr: CameraIntrinsic) -> dict:
    return {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
            "width": intr.width, "height": intr.height}


def _pose(t: Transform) -> dict:
    return {"position": dict(zip("xyz", map(float, t.translation), strict=True)),
            "orientation": dict(zip("xyzw", map(float, t.quat), strict=True))}


def _camera_in(frame: Transform) -> Transform:
    """The side-view camera's pose in a caller frame where the grid's corner is `frame`."""
    return Transform.from_matrix(frame.as_matrix() @ eval_side_view().inverse().as_matrix())


def _grasps_in_grid(resp, frame: Transform) -> list[tuple[np.ndarray, Transform]]:
    back = frame.inverse()
    out = []
    for g in resp.grasps:
        t = back * Transform.from_pose(list(g.position), list(g.orientation))
        out.append((t.translation, t))
    return out


def _angle_deg(a: Transform, b: Transform) -> float:
    return float(np.degrees((a.rotation.inv() * b.rotation).magnitude()))


@pytest.mark.parametrize("transport", ["rest", "grpc"])
def test_detect_from_the_recorded_example_ranks_like_the_harness_tsdf(
        server: Server, scene_depth: dict, transport: str) -> None:
    url = server.url if transport == "rest" else server.grpc
    workspace = json.loads((EXAMPLE / "workspace.json").read_text())
    frame = Transform.from_pose([workspace["position"][k] for k in "xyz"],
                                [workspace["orientation"][k] for k in "xyzw"])
    view = DepthView(json.loads((EXAMPLE / "intrinsics.json").read_text()),
                     json.loads((EXAMPLE / "camera_pose.json").read_text()),
                     (EXAMPLE / "depth.png").read_bytes(), depth_scale=0.001)
    with Client(url, timeout=120) as c:
        ref = c.detect(_harness_grid(scene_depth["full"]), **DETERMINISTIC)
        got = c.detect_views([view], workspace, frame="base", **DETERMINISTIC)
    assert got.frame == "base" and len(ref.grasps) >= 5
    for r, (pos, pose), g in zip(ref.grasps[:5], _grasps_in_grid(got, frame), got.grasps[:5],
                                 strict=False):
        assert g.center == r.center
        assert np.linalg.norm(pos - np.array(r.position)) < 1.5e-3
        assert abs(g.quality - r.quality) < 0.03
        assert _angle_deg(pose, Transform.from_pose(list(r.position), list(r.orientation))) < 5
    # The default (stochastic) model: its best grasps come from the same grasp centres,
    # each centre's best with the same quality to within the PNG's millimetre rounding of
    # the depth (which may reorder grasps of nearly equal quality, and so which samples of
    # a centre make the cut)
    with Client(url, timeout=120) as c:
        ref = c.detect(_harness_grid(scene_depth["full"]), max_grasps=3, seed=0)
        got = c.detect_views([view], workspace, max_grasps=3, seed=0)

    def best_per_centre(res) -> dict[tuple[int, ...], float]:
        best: dict[tuple[int, ...], float] = {}
        for g in res.grasps:
            best[tuple(g.center)] = max(best.get(tuple(g.center), 0.0), g.quality)
        return best

    b_got, b_ref = best_per_centre(got), best_per_centre(ref)
    assert set(b_got) == set(b_ref)
    assert all(abs(b_got[k] - b_ref[k]) < 0.03 for k in b_got), (b_got, b_ref)


@pytest.mark.parametrize("name", sorted(FRAMES))
@pytest.mark.parametrize("dtype", ["float32", "uint16"])
def test_grasps_come_back_in_a_turned_and_shifted_caller_frame(
        server: Server, scene_depth: dict, name: str, dtype: str) -> None:
    frame = FRAMES[name]
    depth = scene_depth["full"]
    if dtype == "uint16":
        mm = np.round(depth * 1000.0).astype(np.uint16)
        mm[depth > 1.999] = 0
        sent, scale = mm, 0.001
        fused_here = mm.astype(np.float32) * np.float32(0.001)
        fused_here[mm == 0] = 0.0
    else:
        sent, scale, fused_here = depth, None, depth
    view = DepthView(_intrinsics(CameraIntrinsic()), _pose(_camera_in(frame)), sent, scale)
    transport = "rest" if name == "yaw-shift" else "grpc"
    with Client(server.url if transport == "rest" else server.grpc, timeout=120) as c:
        ref = c.detect(_harness_grid(fused_here), **DETERMINISTIC)
        got = c.detect_views(view, _pose(frame), include_tsdf=True, **DETERMINISTIC)
    assert got.frame == "caller" and got.tsdf is not None
    differ = np.abs(got.tsdf - _harness_grid(fused_here)) > 1e-4
    assert differ.mean() <= 1e-3
    assert len(got.grasps) == len(ref.grasps) > 0
    for r, (pos, pose) in zip(ref.grasps, _grasps_in_grid(got, frame), strict=True):
        assert np.linalg.norm(pos - np.array(r.position)) < 5e-4
        assert _angle_deg(pose, Transform.from_pose(list(r.position), list(r.orientation))) < 0.5


# --- errors ---------------------------------------------------------------------------


def _body(depth: np.ndarray | bytes, *, intr: CameraIntrinsic = SMALL, scale: float | None = None,
          camera: dict | None = None, workspace: dict | None = None, **extra: object) -> dict:
    if isinstance(depth, bytes):
        w, h = Image.open(io.BytesIO(depth)).size
        image = {"shape": [h, w], "dtype": "uint16", "encoding": "png",
                 "data": base64.b64encode(depth).decode()}
    else:
        image = {"shape": list(depth.shape), "dtype": depth.dtype.name,
                 "data": base64.b64encode(depth.tobytes()).decode()}
    view: dict = {"depth": image, "intrinsics": _intrinsics(intr),
                  "camera_pose": camera or _pose(eval_side_view().inverse())}
    if scale is not None:
        view["depth_scale"] = scale
    return {"views": [view], "workspace": workspace or _pose(Transform.identity()),
            "max_grasps": 1, "num_samples": 1, **extra}


def _png(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr.astype(np.uint16)).save(buf, format="PNG")
    return buf.getvalue()


def _cases(small: np.ndarray) -> dict[str, tuple[dict, str, int]]:
    """name: (REST JSON body, the field the error names, HTTP status)."""
    turned = eval_side_view().inverse().as_matrix() @ np.diag([-1.0, 1.0, -1.0, 1.0])
    away = _pose(Transform.from_matrix(turned))  # looking away from the workspace
    long = _pose(eval_side_view().inverse())
    long["orientation"] = {k: 2 * v for k, v in long["orientation"].items()}
    mm = np.round(small * 1000).astype(np.uint16)
    return {
        "millimetres as float metres": (_body(small * 1000), "views[0].depth", 422),
        "uint16 without depth_scale": (_body(mm), "views[0].depth_scale", 422),
        "uint16 with metres per unit 1": (_body(mm, scale=1.0), "views[0].depth_scale", 422),
        "no depth point inside the workspace": (
            _body(np.full_like(small, 0.2)), "views[0].depth", 422),
        "camera cannot see the workspace": (_body(small, camera=away),
                                            "views[0].camera_pose", 422),
        "camera orientation not unit": (_body(small, camera=long),
                                        "views[0].camera_pose.orientation", 422),
        "workspace orientation not unit": (
            _body(small, workspace={"position": {"x": 0, "y": 0, "z": 0},
                                    "orientation": {"x": 0, "y": 0, "z": 0, "w": 0.5}}),
            "workspace.orientation", 422),
        "intrinsics do not fit the image": (
            _body(small, intr=CameraIntrinsic(32, 48, 54.0, 54.0, 16.0, 24.0)),
            "views[0].intrinsics", 422),
        "image over the size limit": (
            _body(_png(np.zeros((1100, 4096))), intr=CameraIntrinsic(4096, 1100), scale=0.001),
            "views[0].depth", 413),
        "views and a tsdf": (_body(small, tsdf={"shape": [40, 40, 40], "dtype": "float32",
                                                "data": ""}), "tsdf", 422),
        "origin with views": (_body(small, origin=[0.1, 0, 0]), "origin", 422),
        "no workspace": ({k: v for k, v in _body(small).items() if k != "workspace"},
                         "workspace", 422),
    }


CASE_NAMES = ["millimetres as float metres", "uint16 without depth_scale",
              "uint16 with metres per unit 1", "no depth point inside the workspace",
              "camera cannot see the workspace", "camera orientation not unit",
              "workspace orientation not unit", "intrinsics do not fit the image",
              "image over the size limit", "views and a tsdf", "origin with views",
              "no workspace"]


@pytest.mark.parametrize("case", CASE_NAMES)
def test_bad_views_are_refused_naming_the_field_on_rest_and_grpc(
        server: Server, scene_depth: dict, case: str) -> None:
    body, field, status = _cases(scene_depth["small"])[case]
    r = httpx.post(f"{server.url}/detect", json=body, timeout=60)
    assert r.status_code == status, r.text
    err = r.json()["error"]
    assert err["field"] == field and err["message"].startswith(field), err
    # The same request through the SDK's gRPC path where the SDK can express it.
    if case in ("views and a tsdf", "origin with views", "no workspace"):
        return
    view = body["views"][0]
    image = view["depth"]
    data = base64.b64decode(image["data"])
    depth: np.ndarray | bytes = (data if image.get("encoding") == "png" else
                                 np.frombuffer(data, dtype=image["dtype"]).reshape(image["shape"]))
    with Client(server.grpc, timeout=60) as c:
        expected = RequestTooLarge if status == 413 else InvalidRequest
        with pytest.raises(expected) as info:
            c.detect_views(DepthView(view["intrinsics"], view["camera_pose"], depth,
                                     view.get("depth_scale")), body["workspace"], max_grasps=1)
    assert info.value.field == field and str(info.value).startswith(field)
    # and the server still answers a good request
    with Client(server.url, timeout=60) as c:
        ok = c.detect_views(DepthView(_intrinsics(SMALL), _pose(eval_side_view().inverse()),
                                      scene_depth["small"]), _pose(Transform.identity()),
                            max_grasps=1, num_samples=1)
    assert ok.frame == "caller"


def test_grpc_status_codes_of_depth_errors(server: Server, scene_depth: dict) -> None:
    from vgiga_proto import vgiga_pb2, vgiga_pb2_grpc

    small = scene_depth["small"]
    req = vgiga_pb2.DetectRequest(workspace=vgiga_pb2.Pose(
        orientation=vgiga_pb2.Quaternion(w=1.0)))
    v = req.views.add()
    v.depth.CopyFrom(vgiga_pb2.Image(shape=list(small.shape), dtype="float32",
                                     data=(small * 1000).astype(np.float32).tobytes()))
    v.intrinsics.CopyFrom(vgiga_pb2.Intrinsics(**_intrinsics(SMALL)))
    pose = eval_side_view().inverse()
    v.camera_pose.CopyFrom(vgiga_pb2.Pose(
        position=vgiga_pb2.Vec3(**dict(zip("xyz", pose.translation, strict=True))),
        orientation=vgiga_pb2.Quaternion(**dict(zip("xyzw", pose.quat, strict=True)))))
    with (grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch,
          pytest.raises(grpc.RpcError) as info):
        vgiga_pb2_grpc.GraspDetectionStub(ch).Detect(req, timeout=60)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert dict(info.value.trailing_metadata())["vgiga-error-field"] == "views[0].depth"
    assert "depth_scale" in info.value.details()  # says what to do


# --- Open Inference Protocol ----------------------------------------------------------

def _oip_inputs(depth: np.ndarray, intr: CameraIntrinsic, camera: Transform,
                workspace: Transform) -> list[tuple[str, str, list[int], bytes]]:
    def pose(t: Transform) -> np.ndarray:
        return np.concatenate([t.translation, t.quat]).astype("<f8")
    k = np.array([intr.fx, intr.fy, intr.cx, intr.cy], dtype="<f8")
    return [("depth", "FP32", list(depth.shape), depth.astype("<f4").tobytes()),
            ("intrinsics", "FP64", [4], k.tobytes()),
            ("camera_pose", "FP64", [7], pose(camera).tobytes()),
            ("workspace", "FP64", [7], pose(workspace).tobytes())]


def test_oip_depth_inputs_answer_as_detect_views_does(server: Server, scene_depth: dict
                                                       ) -> None:
    """Named inputs depth / intrinsics / camera_pose / workspace on OIP REST (binary
    tensors) and gRPC give the grasps of the SDK's depth request, in the caller's frame."""
    from vgiga_proto import oip_pb2, oip_pb2_grpc

    frame = FRAMES["yaw-shift"]
    depth = scene_depth["full"]
    inputs = _oip_inputs(depth, CameraIntrinsic(), _camera_in(frame), frame)
    params = {"max_grasps": 4, "min_quality": 0.0, "seed": 0, "frame": "base",
              "include_tsdf": True}
    with Client(server.url, timeout=120) as c:
        ref = c.detect_views(DepthView(_intrinsics(CameraIntrinsic()), _pose(_camera_in(frame)),
                                       depth), _pose(frame), model="giga", frame="base",
                             max_grasps=4, min_quality=0.0, seed=0)
    expected = np.array([list(g.position) for g in ref.grasps])
    blob = b"".join(data for *_, data in inputs)
    head = json.dumps({"parameters": dict(params, binary_data_output=True),
                       "inputs": [{"name": n, "datatype": d, "shape": s,
                                   "parameters": {"binary_data_size": len(data)}}
                                  for n, d, s, data in inputs]}).encode()
    r = httpx.post(f"{server.url}/v2/models/giga/infer", content=head + blob, timeout=120,
                   headers={"Inference-Header-Content-Length": str(len(head)),
                            "Content-Type": "application/octet-stream"})
    assert r.status_code == 200, r.text
    meta, outputs = oip_binary_outputs(r.content,
                                       int(r.headers["inference-header-content-length"]))
    assert meta["parameters"]["frame"] == "base"
    np.testing.assert_allclose(outputs["grasp_position"], expected, atol=1e-9)
    assert outputs["tsdf"].shape == (40, 40, 40)

    with grpc.insecure_channel(server.grpc.removeprefix("grpc://")) as ch:
        req = oip_pb2.ModelInferRequest(model_name="giga")
        req.parameters["max_grasps"].int64_param = 4
        req.parameters["min_quality"].double_param = 0.0
        req.parameters["seed"].int64_param = 0
        for name, dtype, shape, data in inputs:
            req.inputs.add(name=name, datatype=dtype, shape=shape)
            req.raw_input_contents.append(data)
        resp = oip_pb2_grpc.GRPCInferenceServiceStub(ch).ModelInfer(req, timeout=120)
    got = {o.name: np.frombuffer(raw, dtype=OIP_DTYPES[o.datatype]).reshape(o.shape)
           for o, raw in zip(resp.outputs, resp.raw_output_contents, strict=True)}
    np.testing.assert_allclose(got["grasp_position"], expected, atol=1e-9)
    assert "tsdf" not in got  # only with include_tsdf

    # A mistake is named as on the other transports.
    bad = [(n, d, s, (data if n != "depth" else (depth * 1000).astype("<f4").tobytes()))
           for n, d, s, data in inputs]
    head = json.dumps({"inputs": [{"name": n, "datatype": d, "shape": s,
                                   "parameters": {"binary_data_size": len(data)}}
                                  for n, d, s, data in bad]}).encode()
    r = httpx.post(f"{server.url}/v2/models/giga/infer",
                   content=head + b"".join(x[3] for x in bad), timeout=60,
                   headers={"Inference-Header-Content-Length": str(len(head)),
                            "Content-Type": "application/octet-stream"})
    assert r.status_code == 422 and r.json()["error"].startswith("views[0].depth:"), r.text


def test_cli_detects_from_the_recorded_example_in_its_frame(server: Server) -> None:
    import subprocess
    import sys

    args = [sys.executable, "-m", "vgiga_cli", "detect", "--server", server.url, "--json",
            "--depth", str(EXAMPLE / "depth.png"), "--intrinsics", str(EXAMPLE / "intrinsics.json"),
            "--camera-pose", str(EXAMPLE / "camera_pose.json"),
            "--workspace", str(EXAMPLE / "workspace.json"), "--frame", "base",
            "--model", "giga", "--max-grasps", "3", "--min-quality", "0"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["frame"] == "base" and len(out["grasps"]) == 3
    # the grasps lie in the base frame: inside the turned, shifted workspace cube there
    ws = json.loads((EXAMPLE / "workspace.json").read_text())
    frame = Transform.from_pose([ws["position"][k] for k in "xyz"],
                                [ws["orientation"][k] for k in "xyzw"])
    for g in out["grasps"]:
        p = frame.inverse().apply(np.array([g["position"][k] for k in "xyz"]))
        assert np.all(p > 0) and np.all(p < 0.3)
    # a missing pose file is one line naming the flag
    bad = subprocess.run([*args[:7], "--depth", str(EXAMPLE / "depth.png"), "--workspace",
                          str(EXAMPLE / "workspace.json")], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 1 and "--intrinsics" in bad.stderr
