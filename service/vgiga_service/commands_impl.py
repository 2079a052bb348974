"""Handler of `vgiga serve` (imports the server stack only when the command runs)."""

from __future__ import annotations

import argparse
import os
import sys

from vgiga_service.settings import Settings

_FLAGS = ("models", "host", "http_port", "grpc_port", "default_model", "control_token",
          "workers", "max_batch", "batch_delay_ms", "max_queue", "max_body_bytes",
          "max_samples", "drain_timeout_s", "torch_threads", "log_level", "viewer",
          "load_timeout_s", "load_memory_mb", "tls_cert", "tls_key")


SPINCOUNT = "10000"


def serve(args: argparse.Namespace) -> int:
    try:
        settings = Settings.from_env(**{k: getattr(args, k) for k in _FLAGS})
    except (ValueError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # A bounded OpenMP spin-wait (libgomp's default is 300 000 spins): idle team threads
    # wake fast for the pipeline's back-to-back parallel regions but stop burning the CPU
    # that the event loop and the clients need between requests (docs/api.md, "Serving":
    # the service's 8-client throughput rose from 12.9-13.2 to 12.6-14.4 req/s).
    # Set before torch loads libgomp; an explicit setting wins.
    os.environ.setdefault("GOMP_SPINCOUNT", SPINCOUNT)
    from vgiga_service.server import run

    return run(settings)
