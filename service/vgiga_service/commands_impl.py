"""Handler of `vgiga serve` (imports the server stack only when the command runs)."""

from __future__ import annotations

import argparse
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
    from vgiga_service.server import run

    return run(settings)
