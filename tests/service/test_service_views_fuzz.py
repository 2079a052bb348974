"""Fuzzing the depth path (hypothesis): whatever a client puts in a views request, the
contract answers with the fused grid or a ServiceError naming a field of the request;
it never raises anything else (which the transports would turn into a 500)."""

from __future__ import annotations

import base64
import contextlib
import copy
import re

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vgiga_service.contract import request_from_json
from vgiga_service.errors import ServiceError

W, H = 32, 24
CAMERA = {"position": {"x": 0.15, "y": -0.37, "z": 0.40},  # the side view, looking at
          "orientation": {"x": -0.9659258, "y": 0.0, "z": 0.0, "w": 0.2588190}}  # the table


def _good() -> dict:
    z = np.full((H, W), 0.55, np.float32)
    return {"views": [{"depth": {"shape": [H, W], "dtype": "float32",
                                 "data": base64.b64encode(z.tobytes()).decode()},
                       "intrinsics": {"fx": 27.0, "fy": 27.0, "cx": 16.0, "cy": 12.0,
                                      "width": W, "height": H},
                       "camera_pose": CAMERA}],
            "workspace": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                          "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}


def _paths(obj: object, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*prefix, i))
    return out


PATHS = [p for p in _paths(_good()) if p]
JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12)
    | st.sampled_from(["float32", "uint16", "png", "raw", "AAAA", "iVBORw0KGgo="]),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=8)
TOP = re.compile(r"^([^.\[]*)")


def _names_the_request(field: str | None, body: dict) -> bool:
    """The field starts with a key the body has (or must have): views[0].depth.data,
    workspace.orientation, an unknown key the client sent."""
    if not field:
        return False
    top = TOP.match(field).group(1)
    return top in body or top in ("views", "workspace", "body")


def _set(body: dict, path: tuple, value: object) -> None:
    target = body
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.sampled_from(PATHS), JSON), min_size=1, max_size=3))
def test_any_edit_of_a_views_request_is_answered_or_refused_naming_a_field(edits) -> None:
    body = copy.deepcopy(_good())
    for path, value in edits:
        with contextlib.suppress(KeyError, IndexError, TypeError):
            _set(body, path, value)  # fails where an earlier edit replaced a parent
    try:
        req = request_from_json(body)
    except ServiceError as err:
        assert _names_the_request(err.field, body), err.field
        assert err.message.startswith(err.field)
        assert err.kind.http_status in (413, 422)
        return
    assert req.views is not None and req.volume.values.shape == (40, 40, 40)
    assert np.isfinite(req.volume.values).all()


DEPTH = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                  st.sampled_from([0.0, 0.55, 550.0]))


@settings(max_examples=200, deadline=None)
@given(fill=DEPTH, patches=st.lists(st.tuples(st.integers(0, W * H - 1), DEPTH), max_size=30),
       scale=st.one_of(st.none(), st.floats(-1, 2)), uint16=st.booleans())
def test_any_depth_values_fuse_or_are_refused(fill, patches, scale, uint16) -> None:
    body = _good()
    arr = np.full(W * H, fill, dtype=np.float32)
    for i, v in patches:
        arr[i] = v
    image = body["views"][0]["depth"]
    if uint16:  # the same values read as millimetres, wrapped into uint16
        with np.errstate(invalid="ignore", over="ignore"):
            arr = np.nan_to_num(arr * 1000, nan=0, posinf=0, neginf=0)
        raw = np.clip(arr, 0, 65535).astype(np.uint16)
        image["dtype"] = "uint16"
    else:
        raw = arr
    image["data"] = base64.b64encode(raw.reshape(H, W).tobytes()).decode()
    if scale is not None:
        body["views"][0]["depth_scale"] = scale
    try:
        req = request_from_json(body)
    except ServiceError as err:
        assert err.field is not None and err.field.startswith("views[0].")
        return
    values = req.volume.values
    assert np.isfinite(values).all() and values.min() >= 0.0 and values.max() <= 1.0
    assert (values > 0).any()  # a fused request saw the surface in the workspace
