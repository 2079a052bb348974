"""Joining (or starting) the Ray cluster that `--ray ADDRESS` names, for data generation
and evaluation alike."""

from __future__ import annotations

import socket
from typing import Any

REACH_TIMEOUT_S = 5.0


def check_reachable(address: str) -> str | None:
    """Why `address` cannot be a Ray cluster to join, or None when something listens
    there ('auto' is left to Ray). Ray itself would retry an address where nothing
    listens for minutes, printing only warnings."""
    if address == "auto":
        return None
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        return (f"--ray {address!r}: give HOST:PORT (the head node's GCS address, as `ray "
                "start --head` prints it), ray://HOST:PORT, auto, or local")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=REACH_TIMEOUT_S):
            return None
    except OSError as exc:
        return (f"--ray {address}: no Ray cluster answers there ({exc}); start one with "
                "`ray start --head`, or use --ray local for a private one on this machine")


def start_ray(address: str, workers: int, error: type[Exception]) -> tuple[Any, bool]:
    """(the ray module, whether this call started Ray, so the caller shuts it down):
    'local' starts a private instance with `workers` CPUs, anything else joins a running
    cluster. Raises `error` with what to do when Ray is missing or the address is dead."""
    try:
        import ray
    except ModuleNotFoundError as exc:
        raise error("--ray needs the [ray] extra: pip install 'vgiga[ray]'") from exc
    if ray.is_initialized():
        return ray, False
    if address == "local":
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        return ray, True
    problem = check_reachable(address)
    if problem is not None:
        raise error(problem)
    ray.init(address=address, log_to_driver=False)
    return ray, True
