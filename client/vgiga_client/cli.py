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
from vgiga_client.types import DetectResponse, ModelList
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
             f"{resp.timing_ms.get('total', float('nan')):.1f} ms, request {resp.request_id}",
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
    try:
        grid = load_tsdf(Path(args.tsdf))
    except (ValueError, OSError) as exc:
        return _fail(exc)
    try:
        with _client(args) as c:
            resp = c.detect(grid, timeout=args.timeout,
                            **{name: getattr(args, name) for name in FIELDS})
    except (VgigaError, ValueError) as exc:
        return _fail(exc)
    if args.json:
        d = dataclasses.asdict(resp)
        d.pop("mesh")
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
    return "\n".join(lines) if lines else "no models loaded"


def models(args: argparse.Namespace) -> int:
    try:
        with _client(args) as c:
            ml = c.models()
    except (VgigaError, ValueError) as exc:
        return _fail(exc)
    print(json.dumps(dataclasses.asdict(ml), indent=2) if args.json else format_models(ml))
    return 0
