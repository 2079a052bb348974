"""`vgiga detect` and `vgiga models` (base install: argparse only here)."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable


def _server_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", default=os.environ.get("VGIGA_SERVER", "http://localhost:8000"),
                   help="server URL: http://host:port (REST) or grpc://host:port "
                   "(VGIGA_SERVER)")
    p.add_argument("--grpc", action="store_true", help="use gRPC (the server's gRPC port)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--timeout", type=float, default=30.0, help="deadline, s")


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
    p.add_argument("--model", default=None)
    p.add_argument("--version", type=int, default=None)
    p.add_argument("--num-samples", type=int, default=None)
    p.add_argument("--max-grasps", type=int, default=None)
    p.add_argument("--min-quality", type=float, default=None)
    p.add_argument("--temperature", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--origin", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="m, corner of voxel (0, 0, 0) in your frame")
    p.add_argument("--voxel-size", type=float, default=None, help="m")

    p = add("models", handler="vgiga_client.cli:models", extra=None,
            help="list the models and versions a running server serves")
    _server_args(p)
