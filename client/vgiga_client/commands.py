"""`vgiga detect` and `vgiga models` (base install: argparse, and the request fields'
declaration in `vgiga_proto.request` for the options)."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable

from vgiga_proto.request import FIELDS, KINDS, FieldSpec


def _server_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", default=os.environ.get("VGIGA_SERVER", "http://localhost:8000"),
                   help="server URL: http://host:port (REST) or grpc://host:port "
                   "(VGIGA_SERVER)")
    p.add_argument("--grpc", action="store_true", help="use gRPC (the server's gRPC port)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--timeout", type=float, default=30.0, help="deadline, s")


def _field_arg(p: argparse.ArgumentParser, spec: FieldSpec) -> None:
    """The option of one request field; unset (None), it leaves the server's default."""
    shown = "" if spec.default is None else f"; unset: the server's default, {spec.default}"
    p.add_argument(spec.flag, dest=spec.name, default=None,
                   help=(spec.description + shown).replace("%", "%%"), **KINDS[spec.kind].cli)


def register(add: Callable[..., argparse.ArgumentParser]) -> None:
    """Declare the subcommands through `add` (vgiga_cli.app.add_command)."""
    p = add("detect", handler="vgiga_client.cli:detect", extra=None,
            help="ranked grasps for a TSDF file or a depth image from a running server",
            description="Send TSDF (a .npy of a (40, 40, 40) float grid in the wire "
            "encoding, or a dataset scene .npz with a 'tsdf' array) to a vgiga "
            "server and print the ranked grasps. Or, instead of TSDF, a depth image "
            "(--depth, repeatable for several views, each with its --intrinsics and "
            "--camera-pose) and --workspace: the server fuses them and answers in "
            "the frame the poses are given in. Unset options take the server's "
            "defaults.")
    p.add_argument("tsdf", nargs="?", default=None, help="TSDF.npy or scene .npz")
    p.add_argument("--depth", action="append", default=[], metavar="D.png|D.npy",
                   help="z-depth image: a 16-bit PNG or a uint16 .npy (units of "
                   "--depth-scale), or a float32 .npy in metres")
    p.add_argument("--intrinsics", action="append", default=[], metavar="K.json",
                   help="{fx, fy, cx, cy, width, height} in pixels, one per --depth")
    p.add_argument("--camera-pose", action="append", default=[], metavar="P.json",
                   help="the camera in your frame, {position {x, y, z}, orientation "
                   "{x, y, z, w}}, OpenCV axes (x right, y down, z forward); one per --depth")
    p.add_argument("--workspace", default=None, metavar="W.json",
                   help="the grid's corner in your frame, {position, orientation}; the table "
                   "at z = 0.05 m in the 0.3 m cube")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="metres per unit of uint16 depth (default 0.001: millimetres)")
    p.add_argument("--frame", default=None, help="name of your frame, echoed in the answer")
    _server_args(p)
    for spec in FIELDS.values():  # one option per request field, as declared
        _field_arg(p, spec)

    p = add("models", handler="vgiga_client.cli:models", extra=None,
            help="list the models and versions a running server serves")
    _server_args(p)
