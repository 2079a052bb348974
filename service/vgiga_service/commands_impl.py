"""Handler of `vgiga serve` (imports the server stack only when the command runs)."""

from __future__ import annotations

import argparse
import os
import sys

from vgiga_service.settings import Settings

_FLAGS = ("models", "host", "http_port", "grpc_port", "default_model", "control_token",
          "workers", "max_batch", "batch_delay_ms", "max_queue", "max_body_bytes",
          "drain_timeout_s", "torch_threads", "log_level")


def serve(args: argparse.Namespace) -> int:
    try:
        settings = Settings.from_env(**{k: getattr(args, k) for k in _FLAGS})
    except (ValueError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # OpenMP threads that spin while idle starve the event loop (and everything else on a
    # small or shared machine): on 2 busy cores a detect took 5-30x longer with the
    # default active wait. Set before torch loads libgomp; an explicit setting wins.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from vgiga_service.server import run

    return run(settings)
