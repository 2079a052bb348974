"""`vgiga serve`: argparse only, so `vgiga --help` stays light."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def register(add: Callable[..., argparse.ArgumentParser]) -> None:
    """Declare the subcommands through `add` (vgiga_cli.app.add_command)."""
    p = add(
        "serve", handler="vgiga_service.commands_impl:serve", extra="service",
        help="run the grasp-detection server (REST + gRPC) on a model repository",
        description="Serve every model under MODELS/<name>/<version>/ over REST (FastAPI) "
                    "and gRPC in one process. Every flag also reads VGIGA_<FLAG> from the "
                    "environment (e.g. VGIGA_HTTP_PORT); a flag given wins.",
    )
    p.add_argument("--models", default=None, help="model repository (VGIGA_MODELS; "
                   "default ./models)")
    p.add_argument("--host", default=None, help="listen address (VGIGA_HOST; default 0.0.0.0)")
    p.add_argument("--http-port", type=int, default=None,
                   help="HTTP port, 0 = any free port (VGIGA_HTTP_PORT; default 8000)")
    p.add_argument("--grpc-port", type=int, default=None, help="gRPC port, 0 = any free "
                   "port, -1 = no gRPC (VGIGA_GRPC_PORT; default 50051)")
    p.add_argument("--default-model", default=None, help="model used when a request names "
                   "none (VGIGA_DEFAULT_MODEL; else MODELS/default or the only model)")
    p.add_argument("--control-token", default=None, help="enables the control endpoints "
                   "(reload) for callers that send it as a Bearer token "
                   "(VGIGA_CONTROL_TOKEN; prefer the environment: flags show in ps)")
    p.add_argument("--workers", type=int, default=None, help="inference threads (VGIGA_WORKERS)")
    p.add_argument("--max-batch", type=int, default=None,
                   help="requests per encoder pass (VGIGA_MAX_BATCH)")
    p.add_argument("--batch-delay-ms", type=float, default=None, help="wait this long for a "
                   "fuller batch (VGIGA_BATCH_DELAY_MS; default 0: batch what is queued)")
    p.add_argument("--max-queue", type=int, default=None,
                   help="queued requests before 503 (VGIGA_MAX_QUEUE)")
    p.add_argument("--max-body-bytes", type=int, default=None,
                   help="request size cap, REST and gRPC (VGIGA_MAX_BODY_BYTES)")
    p.add_argument("--max-samples", type=int, default=None,
                   help="grasp samples one request may decode, band centres x num_samples; "
                   "0 = no limit (VGIGA_MAX_SAMPLES)")
    p.add_argument("--drain-timeout-s", type=float, default=None,
                   help="SIGTERM waits this long for requests in flight (VGIGA_DRAIN_TIMEOUT_S)")
    p.add_argument("--torch-threads", type=int, default=None,
                   help="torch intra-op threads, 0 = torch's default (VGIGA_TORCH_THREADS)")
    p.add_argument("--no-viewer", dest="viewer", action="store_const", const=False,
                   default=None, help="do not serve the browser viewer at /viewer "
                   "(VGIGA_VIEWER=0; default on)")
    p.add_argument("--load-timeout-s", type=float, default=None,
                   help="deadline for loading and verifying one model version in its check "
                   "process (VGIGA_LOAD_TIMEOUT_S; default 60)")
    p.add_argument("--load-memory-mb", type=int, default=None,
                   help="address-space bound of that process, MiB (VGIGA_LOAD_MEMORY_MB; "
                   "default 4096)")
    p.add_argument("--tls-cert", default=None, help="PEM certificate chain: with --tls-key, "
                   "REST and gRPC serve TLS only (VGIGA_TLS_CERT)")
    p.add_argument("--tls-key", default=None, help="PEM private key (VGIGA_TLS_KEY)")
    p.add_argument("--log-level", default=None, choices=["debug", "info", "warning", "error"],
                   help="VGIGA_LOG_LEVEL")
