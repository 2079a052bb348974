"""The Open Inference Protocol (KServe / Triton v2) view of the detect contract.

Inputs: `tsdf` FP32 [40, 40, 40] (or [1, 40, 40, 40]) in the wire encoding and an
optional `origin` FP32/FP64 [3] (every 3-vector request field is an input tensor); the
other request fields of `vgiga_proto.request.FIELDS` travel as request `parameters`
(num_samples, max_grasps, min_quality, temperature, seed, include_mesh, voxel_size), the
model and version (the "route" fields) in the URL / `model_name` and `model_version`.
Outputs, one row per grasp, best first: `grasp_position` FP64 [N, 3] (m),
`grasp_orientation` FP64 [N, 4] (x, y, z, w), `grasp_width` FP64 [N] (m; only for models
that predict a width), `grasp_quality` FP64 [N], `grasp_center` INT32 [N, 3],
`grasp_sample` INT32 [N]; with include_mesh also `mesh_vertices` FP32 [V, 3] and
`mesh_faces` INT32 [F, 3]. Response parameters carry `model_digest` and `timing_ms`
(a JSON object as a string).

Validation goes through `vgiga_proto.request` and `vgiga_service.contract`, so every
check and message is the one the other transports give. Both OIP transports (REST JSON
with the binary tensor extension, and gRPC) parse into `OipTensor`s and use the
functions here; the outputs are the detector's result arrays as they are.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

import vgiga
from vgiga_proto import grid, oip_pb2
from vgiga_proto.request import FIELDS, check_grid, grid_from_bytes
from vgiga_service import views
from vgiga_service.contract import (
    DetectOutcome,
    DetectRequest,
    build_request,
    fields_checked,
    parse_fields,
    parse_json,
    parse_version,
    request_from_views,
    wire_mesh,
)
from vgiga_service.errors import ErrorKind, ServiceError, invalid

DTYPES = {"FP32": "<f4", "FP64": "<f8", "INT32": "<i4", "INT64": "<i8", "UINT8": "u1",
          "UINT16": "<u2", "BOOL": "?"}
PLATFORM = "vgiga_pytorch"
SERVER_NAME = "vgiga"
EXTENSIONS = ["binary_tensor_data", "parameters"]
# Parameters that steer the protocol itself, not the detect request.
PROTOCOL_PARAMETERS = {"binary_data_output", "binary_data", "binary_data_size"}
# Request fields that are input tensors (3-vectors); the route fields are in the URL /
# model_name and model_version; every other field is a request parameter.
TENSOR_FIELDS = tuple(n for n, s in FIELDS.items() if s.kind == "vec3")
ROUTE_FIELDS = tuple(n for n, s in FIELDS.items() if s.target == "route")
# Detect from depth (docs/api.md): the images and poses are inputs, these parameters.
DEPTH_INPUTS = ("depth", "intrinsics", "camera_pose", "workspace")
DEPTH_PARAMETERS = ("depth_scale", "frame", "include_tsdf")
PARAMETER_FIELDS = tuple(n for n in FIELDS if n not in TENSOR_FIELDS + ROUTE_FIELDS)


@dataclass
class OipTensor:
    name: str
    datatype: str
    shape: list[int]
    array: np.ndarray  # flat, little-endian, of the datatype


def _nbytes(datatype: Any, shape: list[Any], where: str) -> int:
    if not isinstance(datatype, str) or datatype not in DTYPES:
        raise invalid(f"{where}.datatype", f"unsupported datatype {datatype!r} (supported: "
                      f"{', '.join(DTYPES)})")
    if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in shape):
        raise invalid(f"{where}.shape", f"must be non-negative integers, got {shape!r}")
    # Python integers: a shape whose product overflows int64 is still just too large
    return math.prod(shape) * np.dtype(DTYPES[datatype]).itemsize


@fields_checked()
def tensor_from_bytes(name: str, datatype: str, shape: list[int], data: bytes) -> OipTensor:
    where = f"inputs[{name}]"
    want = _nbytes(datatype, shape, where)
    if len(data) != want:
        if name == "tsdf":
            grid_from_bytes(data)  # gives the contract's byte-count message
        raise invalid(f"{where}.data", f"expected {want} bytes for {datatype} {shape}, got "
                      f"{len(data)}")
    return OipTensor(name, datatype, shape, np.frombuffer(data, dtype=DTYPES[datatype]))


def tensor_from_list(name: str, datatype: str, shape: list[int], data: Any) -> OipTensor:
    where = f"inputs[{name}]"
    n = _nbytes(datatype, shape, where) // np.dtype(DTYPES[datatype]).itemsize
    try:
        arr = np.asarray(data, dtype=np.float64 if datatype.startswith("FP") else np.int64)
    except (TypeError, ValueError):
        raise invalid(f"{where}.data", f"must be numbers of datatype {datatype}") from None
    arr = arr.reshape(-1)
    if arr.size != n:
        raise invalid(f"{where}.data", f"expected {n} values for shape {shape}, got {arr.size}")
    return OipTensor(name, datatype, shape, arr.astype(DTYPES[datatype]))


@fields_checked()
def request_from_tensors(tensors: list[OipTensor], parameters: Mapping[str, Any],
                         model: str, version: str | None) -> DetectRequest:
    """Map OIP inputs and parameters onto the detect contract."""
    typed: dict[str, Any] = {}
    text: dict[str, Any] = {}
    depth_params: dict[str, Any] = {}
    for key, value in parameters.items():
        if key in PROTOCOL_PARAMETERS:
            continue
        if key in DEPTH_PARAMETERS:
            depth_params[key] = value
            continue
        if key in ROUTE_FIELDS:
            raise invalid(f"parameters.{key}", "the model and version go in the URL / "
                          "model_name and model_version")
        if key in TENSOR_FIELDS:
            raise invalid(f"parameters.{key}", f"the {key} is an input tensor ({key!r}, "
                          "FP32 or FP64 [3]), not a parameter")
        # A string parameter reads as a query value would ("5", "true"), for clients that
        # send every parameter as a string; any other value must have the field's type.
        (text if isinstance(value, str) else typed)[key] = value
    typed["model"] = model
    fields = parse_fields(typed, from_text=False, where="parameters.")
    fields.update(parse_fields(text, from_text=True, where="parameters."))
    if version:
        fields["version"] = parse_version(version)
    names = [t.name for t in tensors]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise invalid(f"inputs[{twice[0]}]", "given twice; give each input once")
    by_name = {t.name: t for t in tensors}
    unknown = set(by_name) - {"tsdf", *TENSOR_FIELDS, *DEPTH_INPUTS}
    if unknown:
        raise invalid(f"inputs[{sorted(unknown)[0]}]", "unknown input; inputs are "
                      f"{', '.join(['tsdf', *TENSOR_FIELDS, *DEPTH_INPUTS])}")
    if set(DEPTH_INPUTS) & set(by_name):
        if "tsdf" in by_name:
            raise invalid("tsdf", "give either the tsdf input or depth views, not both")
        include = depth_params.get("include_tsdf", False)
        if isinstance(include, str):
            include = {"true": True, "false": False}.get(include.strip().lower(), include)
        if not isinstance(include, bool):
            raise invalid("parameters.include_tsdf", f"must be true or false, got {include!r}")
        return request_from_views(_views_from_tensors(by_name, depth_params), fields, include)
    if depth_params:
        raise invalid(f"parameters.{sorted(depth_params)[0]}", "goes with depth inputs")
    if "tsdf" not in by_name:
        raise invalid("tsdf", "input 'tsdf' (FP32 [40, 40, 40]) is required")
    t = by_name["tsdf"]
    if t.datatype != "FP32":
        raise invalid("tsdf.dtype", f"must be float32 (OIP FP32), got {t.datatype}")
    shape = t.shape[1:] if len(t.shape) == 4 and t.shape[0] == 1 else t.shape
    if list(shape) != list(grid.SHAPE):
        raise invalid("tsdf.shape", f"must be {list(grid.SHAPE)}, got {t.shape}")
    values = check_grid(t.array.astype(np.float32).reshape(grid.SHAPE))
    for name in TENSOR_FIELDS:
        if name in by_name:
            o = by_name[name]
            if o.datatype not in ("FP32", "FP64") or int(np.prod(o.shape)) != 3:
                raise invalid(name, f"must be FP32 or FP64 [3], got {o.datatype} {o.shape}")
            fields.update(parse_fields({name: [float(v) for v in o.array]}, from_text=False))
    return build_request(values, fields)


def _rows(t: OipTensor | None, width: int, n: int, name: str, what: str) -> list[np.ndarray]:
    """`n` rows of `width` numbers from an FP32/FP64 input of shape [width] or [n, width]."""
    if t is None:
        raise invalid(name, f"input {name!r} (FP64 [{width}] or [N, {width}]: {what}) is "
                      "required with depth")
    if t.datatype not in ("FP32", "FP64") or list(t.shape) not in ([width], [n, width]) or (
            list(t.shape) == [width] and n != 1):
        raise invalid(name, f"must be FP32 or FP64 [{width}] (one view) or [N, {width}] "
                      f"({what}), got {t.datatype} {t.shape}")
    return list(t.array.astype(np.float64).reshape(n, width))


def _pose(row: np.ndarray) -> dict:
    return {"position": dict(zip("xyz", map(float, row[:3]), strict=True)),
            "orientation": dict(zip("xyzw", map(float, row[3:]), strict=True))}


def _views_from_tensors(by_name: dict[str, OipTensor], params: Mapping[str, Any]
                        ) -> views.ViewRequest:
    """Depth inputs: `depth` FP32 (m) or UINT16 [H, W] or [N, H, W], `intrinsics`
    [fx, fy, cx, cy] per view, `camera_pose` [x, y, z, qx, qy, qz, qw] per view (the
    camera in the caller's frame, OpenCV axes) and `workspace` [x, y, z, qx, qy, qz, qw]."""
    d = by_name.get("depth")
    if d is None:
        raise invalid("depth", "input 'depth' (FP32 metres or UINT16, [H, W] or [N, H, W]) "
                      "is required with intrinsics, camera_pose and workspace")
    if d.datatype not in ("FP32", "UINT16") or len(d.shape) not in (2, 3):
        raise invalid("depth", f"must be FP32 (metres) or UINT16 [H, W] or [N, H, W], got "
                      f"{d.datatype} {d.shape}")
    shape = [1, *d.shape] if len(d.shape) == 2 else list(d.shape)
    n, h, w = shape
    if n > views.MAX_VIEWS:
        raise ServiceError(ErrorKind.TOO_LARGE, f"depth: {n} views, the limit is "
                           f"{views.MAX_VIEWS}", field="depth")
    intr = _rows(by_name.get("intrinsics"), 4, n, "intrinsics", "fx, fy, cx, cy in pixels")
    cams = _rows(by_name.get("camera_pose"), 7, n, "camera_pose", "x, y, z, qx, qy, qz, qw")
    (ws,) = _rows(by_name.get("workspace"), 7, 1, "workspace", "x, y, z, qx, qy, qz, qw")
    dtype = "float32" if d.datatype == "FP32" else "uint16"
    images = d.array.astype("<f4" if dtype == "float32" else "<u2").reshape(n, h, w)
    scale = params.get("depth_scale")
    if isinstance(scale, str):
        try:
            scale = float(scale)
        except ValueError:
            raise invalid("parameters.depth_scale", f"must be a number, got {scale!r}") from None
    out = []
    for i in range(n):
        k = {"fx": float(intr[i][0]), "fy": float(intr[i][1]), "cx": float(intr[i][2]),
             "cy": float(intr[i][3]), "width": w, "height": h}
        out.append(views.build_view(images[i].tobytes(), [h, w], dtype, "raw", "depth", scale,
                                    k, _pose(cams[i]), f"views[{i}]"))
    return views.ViewRequest(out, views.parse_pose(_pose(ws), "workspace"),
                             views.parse_frame(params.get("frame")))


def params_from_json(params: Any) -> dict[str, Any]:
    """The REST inference header's request `parameters`, checked for type where the
    protocol's own parameters are concerned (`binary_data_output`: true or false)."""
    if params is None:
        return {}
    if not isinstance(params, dict):
        raise invalid("parameters", "must be a JSON object")
    if "binary_data_output" in params:
        params = {**params, "binary_data_output": _flag(params["binary_data_output"],
                                                        "parameters.binary_data_output")}
    return dict(params)


def _flag(value: Any, where: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return value.strip().lower() == "true"
    raise invalid(where, f"must be true or false, got {value!r}")


def params_from_proto(params: Mapping[str, oip_pb2.InferParameter]) -> dict[str, Any]:
    """gRPC request parameters as Python values (an InferParameter with no value set
    counts as absent: the field's default)."""
    out = {}
    for k, p in params.items():
        which = p.WhichOneof("parameter_choice")
        out[k] = None if which is None else getattr(p, which)
    return out


def output_tensors(out: DetectOutcome) -> list[OipTensor]:
    """The result's arrays as the protocol's output tensors, flat and little-endian."""
    r = out.result
    n = len(r)
    tensors = [
        OipTensor("grasp_position", "FP64", [n, 3], r.positions.astype("<f8").reshape(-1)),
        OipTensor("grasp_orientation", "FP64", [n, 4],
                  r.orientations.astype("<f8").reshape(-1)),
    ]
    if r.widths is not None:
        tensors.append(OipTensor("grasp_width", "FP64", [n], r.widths.astype("<f8")))
    tensors += [
        OipTensor("grasp_quality", "FP64", [n], r.qualities.astype("<f8")),
        OipTensor("grasp_center", "INT32", [n, 3], r.centers.astype("<i4").reshape(-1)),
        OipTensor("grasp_sample", "INT32", [n], r.samples.astype("<i4")),
    ]
    mesh = wire_mesh(r)
    if mesh is not None:
        v, f = mesh
        tensors += [OipTensor("mesh_vertices", "FP32", [v.shape[0], 3], v.reshape(-1)),
                    OipTensor("mesh_faces", "INT32", [f.shape[0], 3], f.reshape(-1))]
    if out.tsdf is not None:
        tensors.append(OipTensor("tsdf", "FP32", list(grid.SHAPE),
                                 np.ascontiguousarray(out.tsdf, dtype="<f4").reshape(-1)))
    return tensors


def check_outputs(requested: list[str]) -> None:
    """Refuse unknown output names before any inference is spent on the request."""
    known = {n for n, _, _ in OUTPUTS}
    for name in requested:
        if name not in known:
            raise invalid(f"outputs[{name}]", "unknown output; outputs are "
                          f"{', '.join(n for n, _, _ in OUTPUTS)}")


def select_outputs(tensors: list[OipTensor], requested: list[str]) -> list[OipTensor]:
    """The outputs the client asked for (all of them when it named none); a requested
    output the result does not have (no mesh, no width for this model) is left out."""
    check_outputs(requested)
    if not requested:
        return tensors
    by_name = {t.name: t for t in tensors}
    return [by_name[n] for n in requested if n in by_name]


def response_parameters(out: DetectOutcome) -> dict[str, Any]:
    params = {"model_digest": out.model.digest,
              "timing_ms": json.dumps({k: round(float(v), 3) for k, v in out.timing_ms.items()})}
    if out.frame is not None:
        params["frame"] = out.frame
    return params


def parse_rest_body(body: bytes, header_length: str | None) -> tuple[dict, list[OipTensor]]:
    """An OIP REST infer body: the JSON inference header, then (binary tensor extension,
    `Inference-Header-Content-Length` given) the raw input tensors in input order."""
    if header_length is not None:
        if not header_length.isdigit() or int(header_length) > len(body):
            raise invalid("Inference-Header-Content-Length", f"must be an integer no larger "
                          f"than the body ({len(body)} bytes), got {header_length!r}")
        head, binary = body[:int(header_length)], body[int(header_length):]
    else:
        head, binary = body, b""
    doc = parse_json(head, "the inference header")
    if not isinstance(doc, dict):
        raise invalid("body", "the inference header must be a JSON object")
    if doc.get("id") is not None and not isinstance(doc["id"], str):
        raise invalid("id", f"must be a string, got {doc['id']!r}")
    _check_outputs_json(doc.get("outputs"))
    inputs = doc.get("inputs")
    if not isinstance(inputs, list):
        raise invalid("inputs", "must be a list of tensors")
    tensors, offset = [], 0
    for i, t in enumerate(inputs):
        if not isinstance(t, dict) or not isinstance(t.get("name"), str):
            raise invalid(f"inputs[{i}]", "must be an object with name, datatype, shape")
        name, dtype, shape = t["name"], t.get("datatype"), t.get("shape")
        if not isinstance(shape, list):
            raise invalid(f"inputs[{name}].shape", "must be a list of integers")
        size = _object(t.get("parameters"), f"inputs[{name}].parameters").get(
            "binary_data_size")
        if size is None:
            tensors.append(tensor_from_list(name, dtype, shape, t.get("data")))
            continue
        if isinstance(size, bool) or not isinstance(size, int) or size < 0:
            raise invalid(f"inputs[{name}].parameters.binary_data_size",
                          f"must be a byte count (an integer >= 0), got {size!r}")
        if offset + size > len(binary):
            raise invalid(f"inputs[{name}].parameters.binary_data_size",
                          f"{size!r} does not fit the {len(binary) - offset} binary bytes "
                          "left in the body")
        tensors.append(tensor_from_bytes(name, dtype, shape, binary[offset:offset + size]))
        offset += size
    if offset != len(binary):
        raise invalid("body", f"{len(binary) - offset} binary bytes follow the inputs")
    return doc, tensors


def _object(value: Any, where: str) -> dict:
    """An optional JSON object field: {} when absent."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise invalid(where, f"must be a JSON object, got {value!r}")
    return value


def _check_outputs_json(outputs: Any) -> None:
    """The REST header's `outputs`: a list of {name, parameters?} with known names."""
    if outputs is None:
        return
    if not isinstance(outputs, list):
        raise invalid("outputs", f"must be a list of objects with a name, got {outputs!r}")
    for i, o in enumerate(outputs):
        if not isinstance(o, dict) or not isinstance(o.get("name"), str):
            raise invalid(f"outputs[{i}]", "must be an object with a name")
        par = _object(o.get("parameters"), f"outputs[{o['name']}].parameters")
        if not isinstance(par.get("binary_data", False), bool):
            raise invalid(f"outputs[{o['name']}].parameters.binary_data",
                          f"must be true or false, got {par['binary_data']!r}")
    check_outputs([o["name"] for o in outputs])


def rest_response(out: DetectOutcome, doc: dict, params: Mapping[str, Any]
                  ) -> tuple[bytes, int | None]:
    """The OIP REST infer answer, and the JSON header's length when any output is binary.

    An output is binary when its own `parameters.binary_data` says so, else when the
    request parameter `binary_data_output` does (the binary tensor extension's rule)."""
    requested = doc.get("outputs") or []
    outputs = select_outputs(output_tensors(out), [o["name"] for o in requested])
    default = params.get("binary_data_output") is True
    per_output = {o["name"]: bool(o["parameters"]["binary_data"]) for o in requested
                  if "binary_data" in (o.get("parameters") or {})}
    head: dict[str, Any] = {"model_name": out.model.name, "model_version": str(out.model.version),
                            "id": out.request_id, "parameters": response_parameters(out),
                            "outputs": []}
    blobs = []
    for t in outputs:
        entry: dict[str, Any] = {"name": t.name, "datatype": t.datatype, "shape": t.shape}
        if per_output.get(t.name, default):
            data = t.array.tobytes()
            entry["parameters"] = {"binary_data_size": len(data)}
            blobs.append(data)
        else:
            entry["data"] = t.array.tolist()
        head["outputs"].append(entry)
    text = json.dumps(head, separators=(",", ":")).encode()
    return (text + b"".join(blobs), len(text)) if blobs else (text, None)


INPUTS = [("tsdf", "FP32", list(grid.SHAPE)), *((n, "FP64", [3]) for n in TENSOR_FIELDS)]
OUTPUTS = [("grasp_position", "FP64", [-1, 3]), ("grasp_orientation", "FP64", [-1, 4]),
           ("grasp_width", "FP64", [-1]), ("grasp_quality", "FP64", [-1]),
           ("grasp_center", "INT32", [-1, 3]), ("grasp_sample", "INT32", [-1]),
           ("mesh_vertices", "FP32", [-1, 3]), ("mesh_faces", "INT32", [-1, 3]),
           ("tsdf", "FP32", list(grid.SHAPE))]


def model_metadata(name: str, versions: list[int], predicts_width: bool) -> dict:
    outputs = [o for o in OUTPUTS if predicts_width or o[0] != "grasp_width"]
    return {"name": name, "versions": [str(v) for v in versions], "platform": PLATFORM,
            "inputs": [{"name": n, "datatype": d, "shape": s} for n, d, s in INPUTS],
            "outputs": [{"name": n, "datatype": d, "shape": s} for n, d, s in outputs],
            "parameters": sorted(PARAMETER_FIELDS)}


def server_metadata() -> dict:
    return {"name": SERVER_NAME, "version": vgiga.__version__, "extensions": EXTENSIONS}
