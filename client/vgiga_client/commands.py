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
            help="ranked grasps for a TSDF file from a running server",
            description="Send TSDF (a .npy of a (40, 40, 40) float grid in the wire "
            "encoding, or a dataset scene .npz with a 'tsdf' array) to a vgiga "
            "server and print the ranked grasps. Unset options take the server's "
            "defaults.")
    p.add_argument("tsdf", help="TSDF.npy or scene .npz")
    _server_args(p)
    for spec in FIELDS.values():  # one option per request field, as declared
        _field_arg(p, spec)

    p = add("models", handler="vgiga_client.cli:models", extra=None,
            help="list the models and versions a running server serves")
    _server_args(p)
