"""Server settings: command-line flags, else `VGIGA_*` environment variables, else defaults."""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from pathlib import Path

ENV_ONLY = frozenset({"grpc_max_connection_age_s"})  # settings without a `vgiga serve` flag


@dataclass(frozen=True)
class Settings:
    models: Path = Path("models")  # VGIGA_MODELS: the model repository
    host: str = "0.0.0.0"  # VGIGA_HOST
    http_port: int = 8000  # VGIGA_HTTP_PORT
    grpc_port: int = 50051  # VGIGA_GRPC_PORT (0 = any free port, -1 = no gRPC server)
    default_model: str | None = None  # VGIGA_DEFAULT_MODEL
    control_token: str | None = None  # VGIGA_CONTROL_TOKEN: enables the control endpoints
    # VGIGA_WORKERS: inference threads. One: every thread that runs torch keeps its own
    # OpenMP team, and once the teams outnumber the CPUs libgomp stops spin-waiting and
    # each small parallel region pays a wake-up. On 2 cores a second worker made a lone
    # request ~1.6x slower and did not raise throughput; requests that arrive together
    # are batched through the encoder by the one worker instead.
    workers: int = 1
    # VGIGA_MAX_BATCH: requests per encoder pass. 3, measured on the 2-core machine:
    # batches of 2-3 give 1.04-1.08x the per-request throughput of single requests in
    # both fast and slow phases of the VM, batches of 4-8 0.91x in fast ones (docs/api.md).
    max_batch: int = 3
    batch_delay_ms: float = 0.0  # VGIGA_BATCH_DELAY_MS: wait for a fuller batch
    max_queue: int = 64  # VGIGA_MAX_QUEUE: queued requests before 503 / UNAVAILABLE
    max_body_bytes: int = 2 * 1024 * 1024  # VGIGA_MAX_BODY_BYTES (also gRPC message cap)
    # VGIGA_MAX_SAMPLES: grasp samples one request may decode (band centres x num_samples;
    # 0 = no limit). 2^20: twice the most a simulated table scene needs at n = 64 (8 200
    # centres x 64); ~2 s and ~300 MiB on the 2-core machine (docs/api.md).
    max_samples: int = 1_048_576
    drain_timeout_s: float = 30.0  # VGIGA_DRAIN_TIMEOUT_S: SIGTERM waits this long at most
    grpc_max_connection_age_s: float = 300.0  # VGIGA_GRPC_MAX_CONNECTION_AGE_S
    torch_threads: int = 0  # VGIGA_TORCH_THREADS: 0 = torch's default
    log_level: str = "info"  # VGIGA_LOG_LEVEL
    # VGIGA_VIEWER: serve the browser viewer at GET /viewer (0 = off: those routes answer 404)
    viewer: bool = True
    # VGIGA_LOAD_TIMEOUT_S / VGIGA_LOAD_MEMORY_MB: the deadline and the address-space
    # bound of the child process that loads and verifies each model version before the
    # server loads it (vgiga_service.loadguard; a shipped version needs ~5 s, ~1.3 GiB)
    load_timeout_s: float = 60.0
    load_memory_mb: int = 4096
    # VGIGA_TLS_CERT / VGIGA_TLS_KEY: PEM certificate chain and private key; both given,
    # REST and gRPC serve TLS only (docs/deployment.md, "TLS and the control API")
    tls_cert: Path | None = None
    tls_key: Path | None = None

    def __post_init__(self) -> None:
        """Refuse values the server cannot run with, naming the flag and the variable."""
        at_least = {"workers": 1, "max_batch": 1, "max_queue": 0, "batch_delay_ms": 0,
                    "max_body_bytes": 1, "max_samples": 0, "drain_timeout_s": 0,
                    "grpc_max_connection_age_s": 0, "torch_threads": 0,
                    "load_timeout_s": 0.1, "load_memory_mb": 256}
        for name, low, high in (("http_port", 0, 65535), ("grpc_port", -1, 65535)):
            if not low <= getattr(self, name) <= high:
                raise ValueError(f"--{name.replace('_', '-')} / VGIGA_{name.upper()} must be "
                                 f"{low}..{high}, got {getattr(self, name)}")
        for name, low in at_least.items():
            if getattr(self, name) < low:
                flag = "" if name in ENV_ONLY else f"--{name.replace('_', '-')} / "
                raise ValueError(f"{flag}VGIGA_{name.upper()} must be >= {low}, got "
                                 f"{getattr(self, name)}")

        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("--tls-cert / VGIGA_TLS_CERT and --tls-key / VGIGA_TLS_KEY go "
                             "together: give both, or neither for plaintext")
        for name in ("tls_cert", "tls_key"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise ValueError(f"--{name.replace('_', '-')} / VGIGA_{name.upper()}: {path} "
                                 "is not a readable file")

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None, **overrides: object) -> Settings:
        """Environment variables VGIGA_<FIELD>, then non-None `overrides` (flags) on top."""
        env = os.environ if environ is None else environ
        values: dict[str, object] = {}
        for f in fields(cls):
            raw = env.get(f"VGIGA_{f.name.upper()}")
            if raw is not None and raw != "":
                values[f.name] = _convert(f.name, f.type, raw)
        values.update({k: v for k, v in overrides.items() if v is not None})
        for key in ("models", "tls_cert", "tls_key"):
            if values.get(key) is not None:
                values[key] = Path(values[key])  # type: ignore[arg-type]
        return cls(**values)  # type: ignore[arg-type]


def _convert(name: str, type_name: object, raw: str) -> object:
    kind = str(type_name)
    if kind.startswith("bool"):
        flag = raw.strip().lower()
        if flag in ("1", "true", "yes", "on"):
            return True
        if flag in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"VGIGA_{name.upper()}={raw!r} is not a switch (use 1 or 0)")
    try:
        if kind.startswith("int"):
            return int(raw)
        if kind.startswith("float"):
            return float(raw)
    except ValueError:
        want = "an integer" if kind.startswith("int") else "a number"
        raise ValueError(f"VGIGA_{name.upper()}={raw!r} is not {want}") from None
    return raw
