"""Helpers for the service and client tests: a real `vgiga serve` subprocess on free
loopback ports over a model repository of randomly initialised checkpoints written in the
real format by `vgiga.checkpoint.save_random_checkpoint`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vgiga_proto import grid

# Small requests keep each detect well under a second on two CPU cores.
FAST = {"num_samples": 2, "max_grasps": 4, "min_quality": 0.0, "seed": 7}


def demo_grid() -> np.ndarray:
    """A deterministic TSDF in the wire encoding: a box and a cylinder on the table."""
    idx = np.stack(np.meshgrid(*[np.arange(grid.RESOLUTION)] * 3, indexing="ij"), -1)
    p = grid.voxel_centers(idx)
    table = grid.TABLE_HEIGHT
    box = np.max(np.abs(p - [0.12, 0.15, table + 0.03]) - [0.03, 0.02, 0.03], axis=-1)
    cyl = np.maximum(np.hypot(p[..., 0] - 0.2, p[..., 1] - 0.12) - 0.025,
                     np.abs(p[..., 2] - (table + 0.04)) - 0.04)
    sdf = np.minimum(np.minimum(box, cyl), p[..., 2] - table)
    t = np.clip(sdf / (4 * grid.VOXEL_SIZE), -1.0, 1.0)
    return grid.encode_tsdf(t)


def write_version(repo: Path, name: str, version: int, seed: int, model: str = "vgiga") -> Path:
    """A checkpoint written to a hidden folder and renamed into place (as a deploy would)."""
    from vgiga.checkpoint import save_random_checkpoint

    tmp = repo / name / f".incoming-{version}"
    save_random_checkpoint(tmp, model, seed=seed)
    final = repo / name / str(version)
    os.replace(tmp, final)
    return final


@dataclass
class Server:
    proc: subprocess.Popen
    http_port: int
    grpc_port: int
    log: Path
    lines: list[str] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def grpc(self) -> str:
        return f"grpc://127.0.0.1:{self.grpc_port}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


def start_server(repo: Path, log: Path, *args: str, env: dict | None = None,
                 cwd: Path | None = None, wait_for: str = "loaded") -> Server:
    """Start `vgiga serve` and wait for its `wait_for` event line on stdout: "listening"
    (ports open, models still loading), "loaded" (the start-up load finished, ready or
    not) or "ready" (the default model is verified)."""
    cmd = [sys.executable, "-m", "vgiga_cli", "serve", "--models", str(repo),
           "--host", "127.0.0.1", "--http-port", "0", "--grpc-port", "0",
           "--drain-timeout-s", "10", "--log-level", "warning", *args]
    full_env = {k: v for k, v in os.environ.items() if not k.startswith("VGIGA_")}
    full_env.update(env or {})
    errf = open(log, "w")  # noqa: SIM115 - the server writes to it for its whole life
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=errf, text=True, env=full_env,
                            cwd=cwd)
    lines: list[str] = []
    events: dict[str, dict] = {}
    seen = threading.Event()

    def read() -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            lines.append(line)
            if line.startswith("{"):
                event = json.loads(line)
                events.setdefault(event.get("event", ""), event)
                if wait_for in events:
                    seen.set()
        seen.set()  # stdout closed: the server exited

    threading.Thread(target=read, daemon=True).start()
    if not seen.wait(240) or wait_for not in events:
        proc.kill()
        raise RuntimeError(f"server did not reach {wait_for!r}: {log.read_text()[-3000:]}")
    ports = events["listening"]
    return Server(proc, ports["http_port"], ports["grpc_port"], log, lines)


def metric(text: str, name: str) -> float:
    """One series' value in Prometheus text (`name` with its labels as exposed), else 0."""
    for line in text.splitlines():
        if line.split(" ")[0] == name:
            return float(line.rsplit(" ", 1)[1])
    return 0.0


OIP_DTYPES = {"FP64": "<f8", "FP32": "<f4", "INT32": "<i4"}


def oip_binary_outputs(content: bytes, header_length: int) -> tuple[dict, dict[str, np.ndarray]]:
    """An OIP REST answer with binary outputs: (its JSON header, {name: array}); checks
    that the tensors fill the body exactly."""
    meta, offset, outputs = json.loads(content[:header_length]), header_length, {}
    for o in meta["outputs"]:
        size = o["parameters"]["binary_data_size"]
        outputs[o["name"]] = np.frombuffer(content[offset:offset + size],
                                           dtype=OIP_DTYPES[o["datatype"]]).reshape(o["shape"])
        offset += size
    assert offset == len(content)
    return meta, outputs
