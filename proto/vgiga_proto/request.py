"""The detect request, declared once: every field with its type, default and range, and
the checks of the TSDF grid.

Everything that reads or writes a request reads this module: the service's transports
(REST JSON and raw bodies, gRPC, the Open Inference Protocol on both), the model core's
`DetectParams` (its defaults and the bounds that are part of a value's meaning), the
client SDK (the types it sends) and the `vgiga detect` command line (its flags). numpy
only, so the client can import it without the service or the model core.

Errors are `FieldError`s that name the field; the service answers them as
422 / INVALID_ARGUMENT, the client raises them as `InvalidRequest`, with the same text.

Adding a request field is one entry in `FIELDS` (and the field in `vgiga.proto`'s
`DetectRequest`, whose agreement with this table a test checks); a field of a new kind
of value also needs one entry in `KINDS` (its parser, JSON schema, command-line option
and proto form). The model core reads a `target="params"` field from `DetectParams`, a
`target="volume"` field from `TsdfVolume`; a "route" field is `DetectRequest`'s.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vgiga_proto import grid

# A model's name, as requests give it and as the model repository's folders are named:
# 1-64 letters, digits, '.', '_' or '-', starting with a letter or digit (the
# repository's scan skips dot folders).
MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
TSDF_DTYPE = "float32"
TSDF_NBYTES = int(np.prod(grid.SHAPE)) * 4  # 256000
ORIGIN_LIMIT_M = 1000.0
MAX_SEED = 2**63 - 1
MAX_VERSION = 2**31 - 1


class FieldError(ValueError):
    """A request value that is wrong: `field` names it, `problem` says what is wrong
    ("must be >= 1, got 0"); str() is "field: problem"."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem


Target = Literal["volume", "params", "route"]


@dataclass(frozen=True)
class FieldSpec:
    """One request field.

    kind: the value's type, a key of `KINDS`. target: what it tunes: the grid's placement ("volume":
    `TsdfVolume`), the detection ("params": `DetectParams`), or which model answers
    ("route"). lo / hi: the range a request may use (lo_open: lo itself is not allowed).
    hi_in_core: hi is part of the value's meaning (a probability's 1), so in-process
    callers are held to it too; otherwise hi is only the service's limit on one request.
    """

    name: str
    kind: str
    target: Target
    description: str
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_in_core: bool = False

    @property
    def flag(self) -> str:
        """The command line's option for this field."""
        return "--" + self.name.replace("_", "-")


# The request's volume input, declared beside FIELDS: either `tsdf` (the grid itself) or
# depth `views` that the server fuses in the `workspace` pose, with `frame` (the caller
# frame's name, echoed back) and `include_tsdf` (return the fused grid) (docs/api.md,
# "Detect from depth"). Their structured values are parsed by the service's views layer;
# every other request field is in FIELDS.
INPUT_FIELDS = frozenset({"tsdf", "views", "workspace", "frame", "include_tsdf"})

FIELDS: dict[str, FieldSpec] = {
    f.name: f
    for f in (
        FieldSpec("origin", "vec3", "volume", "m, corner of voxel (0, 0, 0) in the caller's "
                  "frame", (0.0, 0.0, 0.0), -ORIGIN_LIMIT_M, ORIGIN_LIMIT_M),
        FieldSpec("voxel_size", "float", "volume", "m, edge of one voxel", grid.VOXEL_SIZE,
                  0.0, 1.0, lo_open=True),
        FieldSpec("model", "str", "route", "model name (default: the server's default model)"),
        FieldSpec("version", "int", "route", "model version (default: the latest)", None, 1,
                  MAX_VERSION),
        FieldSpec("num_samples", "int", "params", "latent samples per grasp centre "
                  "(ignored by deterministic models)", 10, 1, 64),
        FieldSpec("max_grasps", "int", "params", "at most this many grasps, best first",
                  32, 1, 1024),
        FieldSpec("min_quality", "float", "params", "drop grasps of lower predicted quality",
                  0.5, 0.0, 1.0, hi_in_core=True),
        FieldSpec("temperature", "float", "params", "scale of the latent noise; 0 = mean "
                  "grasp only", 1.0, 0.0, 5.0),
        FieldSpec("seed", "int", "params", "same seed, input and model version = same answer",
                  0, 0, MAX_SEED),
        FieldSpec("include_mesh", "bool", "params", "add the reconstructed surface mesh",
                  False),
    )
}


# --- values as a request carries them ----------------------------------------------------


def _bound(v: float) -> str:
    """A range bound as the caller should read it: integers exactly (2^63 - 1, not
    9.22337e+18), other numbers in short form."""
    return str(v) if isinstance(v, int) else f"{v:g}"


def _check_range(spec: FieldSpec, name: str, value: float) -> None:
    if spec.lo is not None and (value < spec.lo or (spec.lo_open and value == spec.lo)):
        op = ">" if spec.lo_open else ">="
        raise FieldError(name, f"must be {op} {_bound(spec.lo)}, got {value!r}")
    if spec.hi is not None and value > spec.hi:
        raise FieldError(name, f"must be <= {_bound(spec.hi)}, got {value!r}")


def _as_int(spec: FieldSpec, name: str, value: Any, from_text: bool) -> int:
    if from_text and isinstance(value, str):
        try:
            value = int(value.strip())
        except ValueError:
            raise FieldError(name, f"must be an integer, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, int):
        raise FieldError(name, f"must be an integer, got {value!r}")
    return value


def _as_float(spec: FieldSpec, name: str, value: Any, from_text: bool) -> float:
    if from_text and isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise FieldError(name, f"must be a number, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FieldError(name, f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise FieldError(name, f"must be finite, got {value!r}")
    return value


def _as_bool(spec: FieldSpec, name: str, value: Any, from_text: bool) -> bool:
    if from_text and isinstance(value, str):
        text = value.strip().lower()
        if text in ("true", "1", "yes"):
            return True
        if text in ("false", "0", "no"):
            return False
        raise FieldError(name, f"must be true or false, got {value!r}")
    if not isinstance(value, bool):
        raise FieldError(name, f"must be true or false, got {value!r}")
    return value


def _as_str(spec: FieldSpec, name: str, value: Any, from_text: bool) -> str:
    if not isinstance(value, str) or not MODEL_NAME.fullmatch(value):
        raise FieldError(name, "must be a model name of 1-64 letters, digits, '.', '_' or "
                         f"'-', got {value!r}")
    return value


def _as_vec3(spec: FieldSpec, name: str, value: Any,
             from_text: bool) -> tuple[float, float, float]:
    if from_text and isinstance(value, str):
        value = value.split(",")
    if isinstance(value, Mapping):
        value = [value.get(k) for k in "xyz"] if set(value) == {"x", "y", "z"} else None
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise FieldError(name, f"must be 3 numbers (x, y, z), got {value!r}")
    parts = []
    for axis, v in zip("xyz", value, strict=True):
        c = _as_float(spec, f"{name}.{axis}", v, from_text)
        _check_range(spec, f"{name}.{axis}", c)
        parts.append(c)
    return (parts[0], parts[1], parts[2])


def _plain_vec3(spec: FieldSpec, value: Any) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise FieldError(spec.name, f"must be 3 numbers (x, y, z), got {value!r}") from None
    if arr.shape != (3,) or arr.dtype.kind not in "iuf":
        raise FieldError(spec.name, f"must be 3 numbers (x, y, z), got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _plain_str(spec: FieldSpec, value: Any) -> str:
    if not isinstance(value, str):
        raise FieldError(spec.name, f"must be a model name (a string), got {value!r}")
    return value


def _vec3_to_proto(message: Any, name: str, value: tuple[float, float, float]) -> None:
    sub = getattr(message, name)
    sub.SetInParent()  # present even when every component is 0
    sub.x, sub.y, sub.z = value


@dataclass(frozen=True)
class KindSpec:
    """One kind of request value: how every layer reads, describes and carries it.

    parse(spec, name to blame, value, from_text): the value as the service takes it
    (JSON, proto, or text when from_text), type checked; for a `ranged` kind the
    field's lo / hi are checked after it. plain(spec, value): a sender's value (numpy
    types taken) as the plain Python value of the type, ranges left to the service
    (default: numpy scalars as Python ones, then `parse`). json_schema: its JSON
    schema. cli: the argparse keywords of its option. from_proto / to_proto: its value
    in a `vgiga.v1.DetectRequest` field (default: the field's own value).
    """

    parse: Callable[[FieldSpec, str, Any, bool], Any]
    json_schema: Mapping[str, Any]
    cli: Mapping[str, Any]
    ranged: bool = False
    plain: Callable[[FieldSpec, Any], Any] | None = None
    from_proto: Callable[[Any], Any] = lambda value: value
    to_proto: Callable[[Any, str, Any], None] = setattr


KINDS: dict[str, KindSpec] = {
    "int": KindSpec(_as_int, {"type": "integer"}, {"type": int}, ranged=True),
    "float": KindSpec(_as_float, {"type": "number"}, {"type": float}, ranged=True),
    "bool": KindSpec(_as_bool, {"type": "boolean"}, {"action": "store_const", "const": True}),
    "str": KindSpec(_as_str, {"type": "string"}, {"type": str}, plain=_plain_str),
    "vec3": KindSpec(_as_vec3, {"type": "array", "items": {"type": "number"}, "minItems": 3,
                                "maxItems": 3},
                     {"type": float, "nargs": 3, "metavar": ("X", "Y", "Z")},
                     plain=_plain_vec3, from_proto=lambda v: (v.x, v.y, v.z),
                     to_proto=_vec3_to_proto),
}


def parse_value(spec: FieldSpec, value: Any, *, from_text: bool = False,
                where: str = "") -> Any:
    """One field's value, type and range checked. `from_text`: `value` may be text (a
    query parameter, an OIP string parameter). `where` prefixes the field name in errors."""
    name = f"{where}{spec.name}"
    kind = KINDS[spec.kind]
    out = kind.parse(spec, name, value, from_text)
    if kind.ranged:
        _check_range(spec, name, out)
    return out


def parse_fields(raw: Mapping[str, Any], *, from_text: bool, where: str = "") -> dict[str, Any]:
    """Validate the optional fields of a request (everything but the TSDF itself).

    `raw` maps field names to JSON values, proto values, or strings when `from_text`
    (query parameters, OIP string parameters). None means absent. Unknown names are an
    error, so a typo never silently falls back to a default.
    """
    out: dict[str, Any] = {}
    for name, value in raw.items():
        spec = FIELDS.get(name)
        if spec is None:
            known = ", ".join(["tsdf", *FIELDS])
            raise FieldError(f"{where}{name}", f"unknown field; known fields: {known}")
        if value is not None:
            out[name] = parse_value(spec, value, from_text=from_text)
    return out


def plain_value(spec: FieldSpec, value: Any) -> Any:
    """A sender's value (numpy scalars and arrays taken as their values) as the plain
    Python value of the field's type, with the words the service uses for a wrong type;
    ranges are left to the service."""
    kind = KINDS[spec.kind]
    if kind.plain is not None:
        return kind.plain(spec, value)
    if isinstance(value, np.generic):
        value = value.item()
    return kind.parse(spec, spec.name, value, False)


def check_in_core(spec: FieldSpec, value: Any) -> str | None:
    """What is wrong with an in-process value of a numeric field (the model core's
    `DetectParams`), held to the bounds of its meaning rather than the service's limits;
    None when it is fine. numpy scalars are taken."""
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            return f"must be an integer, got {value!r}"
    elif spec.kind == "float":
        if isinstance(value, bool) or not isinstance(value, int | float | np.number):
            return f"must be a number, got {value!r}"
    else:
        return None
    hi = spec.hi if spec.hi_in_core else None
    ok = ((spec.kind == "int" or math.isfinite(float(value)))
          and (spec.lo is None or value >= spec.lo) and (hi is None or value <= hi))
    if ok:
        return None
    if hi is not None:
        return f"must be in [{_bound(spec.lo)}, {_bound(hi)}], got {value}"
    finite = " and finite" if spec.kind == "float" else ""
    return f"must be >= {_bound(spec.lo)}{finite}, got {value}"


# --- the TSDF grid -----------------------------------------------------------------------


def check_header(shape: Any, dtype: Any, field: str = "tsdf") -> None:
    """A grid's declared shape and dtype (JSON, gRPC's `Tsdf`, a .npy header, an OIP
    tensor), before any of its data is read."""
    if dtype != TSDF_DTYPE:
        raise FieldError(f"{field}.dtype", f"must be {TSDF_DTYPE!r}, got {dtype!r}")
    if not isinstance(shape, list | tuple) or list(shape) != list(grid.SHAPE):
        raise FieldError(f"{field}.shape", f"must be {list(grid.SHAPE)}, got {shape!r}")


def check_values(values: np.ndarray, field: str = "tsdf.data") -> None:
    """Finite values in the wire encoding's [0, 1]."""
    lo, hi = float(values.min()), float(values.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        bad = int(np.count_nonzero(~np.isfinite(values)))
        first = tuple(int(i) for i in np.argwhere(~np.isfinite(values))[0])
        raise FieldError(field, f"{bad} values are NaN or infinite (first at voxel {first}); "
                         "the wire encoding is finite, in [0, 1]")
    if lo < 0.0 or hi > 1.0:
        raise FieldError(field, "values must lie in [0, 1] (the wire encoding (t + 1) / 2, "
                         f"0 = unobserved), got min {lo:g}, max {hi:g}")


def check_grid(values: np.ndarray, field: str = "tsdf") -> np.ndarray:
    """Check a decoded grid: shape, dtype, finiteness and the [0, 1] value range.

    Returns a C-contiguous native-endian float32 (40, 40, 40) array.
    """
    if values.dtype != np.float32:
        raise FieldError(f"{field}.dtype", f"must be float32, got {values.dtype.name}")
    if tuple(values.shape) != grid.SHAPE:
        raise FieldError(f"{field}.shape", f"must be {list(grid.SHAPE)}, got "
                         f"{list(values.shape)}")
    values = np.ascontiguousarray(values, dtype=np.float32)
    check_values(values, f"{field}.data")
    return values


def grid_from_bytes(data: bytes, field: str = "tsdf") -> np.ndarray:
    """Raw little-endian float32 C-order bytes of a 40^3 grid."""
    if len(data) != TSDF_NBYTES:
        raise FieldError(f"{field}.data", f"expected {TSDF_NBYTES} bytes (40x40x40 "
                         f"little-endian float32), got {len(data)}")
    return check_grid(np.frombuffer(data, dtype="<f4").reshape(grid.SHAPE), field)


def grid_from_npy(data: bytes) -> np.ndarray:
    """A .npy file's bytes, loaded without pickle; any float32 byte order. The header's
    shape and dtype are checked before any data is read, so a header that declares a
    huge array costs nothing."""
    stream = io.BytesIO(data)
    try:
        major, _ = np.lib.format.read_magic(stream)
        read_header = (np.lib.format.read_array_header_1_0 if major == 1
                       else np.lib.format.read_array_header_2_0)
        shape, _, dtype = read_header(stream)
    except (ValueError, EOFError) as exc:
        if data[:4] == b"PK\x03\x04":  # a zip: np.savez's .npz
            raise FieldError("tsdf", "a .npy file must hold one array, not an archive") from None
        raise FieldError("tsdf", f"not a .npy file ({exc})") from None
    if dtype.hasobject:
        raise FieldError("tsdf", "not a readable .npy array without pickle (an object array)")
    if dtype.kind != "f" or dtype.itemsize != 4:
        raise FieldError("tsdf.dtype", f"must be float32, got {dtype.name}")
    if tuple(shape) != grid.SHAPE:
        raise FieldError("tsdf.shape", f"must be {list(grid.SHAPE)}, got {list(shape)}")
    left = len(data) - stream.tell()
    if left != TSDF_NBYTES:
        raise FieldError("tsdf", f"the .npy file holds {left} bytes of data after its header; "
                         f"a (40, 40, 40) float32 array is {TSDF_NBYTES} (a truncated file, or "
                         "bytes after the array)")
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:
        raise FieldError("tsdf", f"not a readable .npy array without pickle ({exc})") from None
    except (OSError, EOFError) as exc:
        raise FieldError("tsdf", f"not a .npy file ({exc})") from None
    if not isinstance(arr, np.ndarray):
        raise FieldError("tsdf", "a .npy file must hold one array, not an archive")
    if arr.dtype.kind == "f" and arr.dtype.itemsize == 4:
        arr = arr.astype(np.float32, copy=False)
    return check_grid(arr)
