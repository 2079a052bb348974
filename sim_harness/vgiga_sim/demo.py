"""The main job (`vgiga demo`, the README's first command): start a server on the shipped
default model, run a short clutter-removal evaluation against it through the API, print
GSR/DR and where the report is, and stop the server.

The server is started as a separate `vgiga serve` process and reached only through the
client, exactly as a user's robot stack would: the harness never imports the service.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from vgiga_client import Client
from vgiga_client.errors import VgigaError

# The shipped model repository of a source checkout: <repo>/models.
SHIPPED_MODELS = Path(__file__).resolve().parents[2] / "models"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def resolve_models_dir(arg: str | None) -> Path:
    """--models, else $VGIGA_MODELS, else the repository's shipped `models/`."""
    path = Path(arg or os.environ.get("VGIGA_MODELS") or SHIPPED_MODELS)
    if not path.is_dir():
        raise FileNotFoundError(
            f"model repository {path} not found: pass --models DIR (a folder of "
            "<name>/<version>/ checkpoints) or set VGIGA_MODELS")
    return path


class ServerProcess:
    """`vgiga serve` in a child process on free loopback ports; stopped with SIGTERM
    (graceful drain) and killed if it does not exit."""

    def __init__(self, models: Path, log_path: Path, extra_args: list[str] | None = None
                 ) -> None:
        self.http_port = free_port()
        self.grpc_port = free_port()
        self.log_path = log_path
        cmd = [sys.executable, "-m", "vgiga_cli", "serve", "--models", str(models),
               "--host", "127.0.0.1", "--http-port", str(self.http_port),
               "--grpc-port", str(self.grpc_port), *(extra_args or [])]
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = log_path.open("ab")
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    def wait_ready(self, timeout_s: float) -> None:
        client = Client(self.url)
        deadline = time.monotonic() + timeout_s
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with code {self.proc.returncode}; "
                                   f"see {self.log_path}:\n{self.log_tail()}")
            try:
                client.wait_ready(timeout=min(5.0, max(0.1, deadline - time.monotonic())))
                return
            except (VgigaError, OSError, TimeoutError):
                if time.monotonic() > deadline:
                    raise TimeoutError(f"the server was not ready after {timeout_s:.0f} s; "
                                       f"see {self.log_path}:\n{self.log_tail()}") from None

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def stop(self, timeout_s: float = 20.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()


def run_demo(models_dir: Path, out: Path, scenes: list[str], rounds: int, seeds: list[int],
             workers: int, ready_timeout_s: float = 180.0, progress: bool = True,
             transport: str = "rest", object_set: str | None = None, view: str = "side",
             input_kind: str = "tsdf") -> dict[str, Any]:
    """Serve `models_dir`, evaluate its default model on each scene kind (on `object_set`,
    None = the benchmark's default, seen from `view`, sent as `input_kind`); returns
    {scene kind: summary} (the summary of `run_evaluation`)."""
    from vgiga_sim.evaluate import EvalConfig, format_summary, run_evaluation
    from vgiga_sim.files import atomic_write

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    server = ServerProcess(models_dir, out / "server.log")
    results: dict[str, Any] = {}
    try:
        print(f"[demo] starting the server on {models_dir} ({server.url}, gRPC port "
              f"{server.grpc_port})", flush=True)
        server.wait_ready(ready_timeout_s)
        info = Client(server.url).models()
        name, version = _default_version(info)
        print(f"[demo] server ready in {time.monotonic() - t0:.1f} s; default model: "
              f"{name} (version {version})", flush=True)
        # one folder per model version, so a rerun resumes its own rounds and a new
        # default version starts afresh instead of mixing with the old one's
        out = out / f"{name}-v{version}"
        for kind in scenes:
            print(f"[demo] clutter removal, {kind}: {len(seeds)} seed(s) x {rounds} round(s)",
                  flush=True)
            url = server.url if transport == "rest" else f"grpc://127.0.0.1:{server.grpc_port}"
            cfg = EvalConfig(server=url, out=str(out / _folder(kind, object_set, view,
                                                                 input_kind)),
                             scene=kind, object_set=object_set, view=view, input=input_kind,
                             rounds=rounds, seeds=seeds, workers=workers,
                             progress=progress, transport=transport)
            results[kind] = run_evaluation(cfg)
            print(format_summary(results[kind]), flush=True)
    finally:
        server.stop()
    atomic_write(out / "demo_summary.json", json.dumps(results, indent=2))
    print(f"[demo] done in {time.monotonic() - t0:.0f} s", flush=True)
    for kind in scenes:
        where = out / _folder(kind, object_set, view, input_kind)
        print(f"[demo] {kind}: report {where / 'report.md'}, figures {where / 'figures'}",
              flush=True)
    return results


def _folder(kind: str, object_set: str | None, view: str, input_kind: str) -> str:
    """A scene kind's output folder: its name, plus what differs from the defaults, so that
    a rerun with other objects or cameras starts its own rounds (a folder resumes only the
    protocol it was started with)."""
    parts = [kind]
    if object_set is not None:
        parts.append(object_set.replace("/", "-"))
    if view != "side":
        parts.append(view)
    if input_kind != "tsdf":
        parts.append(input_kind)
    return "-".join(parts)


def _default_version(info: Any) -> tuple[str, int | None]:
    """(name, latest version) of the server's default model, from a ModelList."""
    for m in info.models:
        if m.name == info.default_model:
            return m.name, m.latest_version
    return str(info.default_model), None


def demo_command(args: argparse.Namespace) -> int:
    from vgiga_sim.evaluate import EvalConfig
    from vgiga_sim.files import not_a_folder

    try:
        models = resolve_models_dir(args.models)
        # the evaluation's own checks, before a server is started for it
        for scene in args.scenes:
            EvalConfig.from_dict({"server": "", "out": str(Path(args.out) / scene),
                                  "scene": scene, "rounds": args.rounds, "seeds": args.seeds,
                                  "workers": args.workers, "object_set": args.objects,
                                  "view": args.view, "input": args.input})
        if (blocked := not_a_folder(Path(args.out))) is not None:
            raise ValueError(blocked)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        run_demo(models, Path(args.out), args.scenes, args.rounds, args.seeds, args.workers,
                 progress=not args.quiet, transport="grpc" if args.grpc else "rest",
                 object_set=args.objects, view=args.view, input_kind=args.input)
    except (RuntimeError, TimeoutError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0
