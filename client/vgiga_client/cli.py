"""Handlers of `vgiga detect` and `vgiga models`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import zipfile
from pathlib import Path

import numpy as np

from vgiga_client.client import Client
from vgiga_client.errors import VgigaError
from vgiga_client.types import DepthView, DetectResponse, ModelList
from vgiga_proto.request import FIELDS


def load_tsdf(path: Path) -> np.ndarray:
    """A .npy grid, or the 'tsdf' array of a dataset scene .npz (float16 there)."""
    if path.is_dir():
        raise ValueError(f"{path}: a directory, not a .npy or .npz grid")
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        data = np.load(path, allow_pickle=False)
        if isinstance(data, np.lib.npyio.NpzFile):
            if "tsdf" not in data.files:
                raise ValueError(f"{path}: an .npz needs a 'tsdf' array (found {data.files})")
            data = data["tsdf"]
    except (EOFError, zipfile.BadZipFile, ValueError, OSError) as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not a readable .npy or .npz grid "
                         f"({type(exc).__name__}: {str(exc).split('. ')[0]})") from None
    if data.dtype.kind != "f":
        raise ValueError(f"{path}: the grid must be floating point, got {data.dtype}")
    return data.astype(np.float32)


def _json_file(path: str, what: str) -> dict:
    try:
        obj = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ValueError(f"{what} {path}: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{what} {path}: not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{what} {path}: must be a JSON object")
    return obj


def load_views(args: argparse.Namespace) -> tuple[list[DepthView], dict]:
    """The --depth / --intrinsics / --camera-pose views and the --workspace pose."""
    n = len(args.depth)
    if len(args.intrinsics) != n or len(args.camera_pose) != n:
        raise ValueError(f"give one --intrinsics and one --camera-pose per --depth ({n} "
                         f"--depth, {len(args.intrinsics)} --intrinsics, "
                         f"{len(args.camera_pose)} --camera-pose)")
    if args.workspace is None:
        raise ValueError("--workspace W.json is required with --depth: the grid's corner in "
                         "your frame")
    views = []
    for d, k, p in zip(args.depth, args.intrinsics, args.camera_pose, strict=True):
        path = Path(d)
        if not path.is_file():
            raise ValueError(f"--depth {d}: no such file")
        if path.suffix.lower() == ".png":
            depth: np.ndarray | bytes = path.read_bytes()
        else:
            try:
                depth = np.load(path, allow_pickle=False)
            except (ValueError, OSError, EOFError) as exc:
                raise ValueError(f"--depth {d}: not a .png or readable .npy ({exc})") from None
        integer = isinstance(depth, bytes) or depth.dtype == np.uint16
        scale = args.depth_scale if args.depth_scale is not None else (0.001 if integer
                                                                       else None)
        views.append(DepthView(_json_file(k, "--intrinsics"), _json_file(p, "--camera-pose"),
                               depth, scale))
    return views, _json_file(args.workspace, "--workspace")


def _client(args: argparse.Namespace) -> Client:
    return Client(args.server, "grpc" if args.grpc or args.server.startswith("grpc://")
                  else "rest", timeout=args.timeout)


def _fail(exc: Exception) -> int:
    code = getattr(exc, "code", "")
    print(f"error: {code + ': ' if code else ''}{exc}", file=sys.stderr)
    return 1


def format_grasps(resp: DetectResponse) -> str:
    m = resp.model
    lines = [f"model {m.name} version {m.version} ({m.digest[:12]}), {len(resp.grasps)} grasps, "
             f"{resp.timing_ms.get('total', float('nan')):.1f} ms, request {resp.request_id}"
             + (f", frame {resp.frame}" if resp.frame else ""),
             f"{'rank':>4} {'quality':>7}  {'x':>7} {'y':>7} {'z':>7}  "
             f"{'qx':>7} {'qy':>7} {'qz':>7} {'qw':>7}  {'width':>6}  center      sample"]
    for i, g in enumerate(resp.grasps):
        width = "-" if g.width is None else f"{g.width:.4f}"
        lines.append(f"{i:>4} {g.quality:7.4f}  {g.position.x:7.4f} {g.position.y:7.4f} "
                     f"{g.position.z:7.4f}  {g.orientation.x:7.4f} {g.orientation.y:7.4f} "
                     f"{g.orientation.z:7.4f} {g.orientation.w:7.4f}  {width:>6}  "
                     f"{tuple(g.center)!s:<11} {g.sample}")
    return "\n".join(lines)


def detect(args: argparse.Namespace) -> int:
    if (args.tsdf is None) == (not args.depth):
        return _fail(ValueError("give a TSDF file or --depth (with --intrinsics, "
                                "--camera-pose and --workspace), not both"
                                if args.depth else "give a TSDF file or --depth images"))
    if args.depth and (args.origin or args.voxel_size is not None):
        return _fail(ValueError("--origin and --voxel-size go with a TSDF file; with --depth "
                                "the --workspace pose places the grid"))
    options = {name: getattr(args, name) for name in FIELDS if FIELDS[name].target != "volume"}
    options["timeout"] = args.timeout
    try:
        if args.depth:
            views, workspace = load_views(args)
        else:
            grid = load_tsdf(Path(args.tsdf))
    except (ValueError, OSError) as exc:
        return _fail(exc)
    try:
        with _client(args) as c:
            if args.depth:
                resp = c.detect_views(views, workspace, frame=args.frame, **options)
            else:
                resp = c.detect(grid, timeout=args.timeout,
                                **{name: getattr(args, name) for name in FIELDS})
    except (VgigaError, ValueError) as exc:
        return _fail(exc)
    if args.json:
        d = dataclasses.asdict(resp)
        d.pop("mesh")
        d.pop("tsdf")
        if d["frame"] is None:
            d.pop("frame")
        for g in d["grasps"]:
            g["position"] = dict(zip("xyz", g["position"], strict=True))
            g["orientation"] = dict(zip("xyzw", g["orientation"], strict=True))
        print(json.dumps(d, indent=2))
    else:
        print(format_grasps(resp))
    return 0


def format_models(ml: ModelList) -> str:
    lines = []
    for m in ml.models:
        mark = " (default)" if m.is_default else ""
        lines.append(f"{m.name}{mark}: latest version {m.latest_version}")
        for v in m.versions:
            kind = "stochastic" if v.stochastic else "deterministic"
            width = "predicts width" if v.predicts_width else "no width"
            lines.append(f"  version {v.version}  {v.digest[:12]}  {kind}, {width}")
    for name in ml.loading:
        lines.append(f"{name}: still loading")
    for r in ml.rejected:
        lines.append(f"{r.name} version {r.version}: rejected: {r.reason}")
    for name, folder in ml.skipped_folders:
        lines.append(f"{name}/{folder}: skipped (not a version number)")
    return "\n".join(lines) if lines else "no models loaded"


def models(args: argparse.Namespace) -> int:
    try:
        with _client(args) as c:
            ml = c.models()
    except (VgigaError, ValueError) as exc:
        return _fail(exc)
    print(json.dumps(dataclasses.asdict(ml), indent=2) if args.json else format_models(ml))
    return 0
