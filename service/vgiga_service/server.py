"""One process, both transports: the HTTP server (uvicorn) and the gRPC server share one
event loop and one `Service`.

Signals: SIGTERM / SIGINT drain (readiness and gRPC health turn NOT_SERVING, the
listeners close so new connections are refused, requests in flight finish, then the
process exits);
SIGHUP rescans the whole model repository (like POST /models/{name}/reload for every
model).

Start-up: the configuration and the repository are checked, both ports are bound (a
port in use ends the process at once, naming it), and only then are the models loaded,
in the background, the default model first: /healthz answers at once (live), /readyz
turns ready when the default model's version is verified. Two JSON lines on stdout tell
scripts the ports ({"event": "listening", ...}) and when the server is ready
({"event": "ready"}).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import socket
import sys
import time
from collections.abc import Iterator

import uvicorn

from vgiga_service.app import Service, in_fresh_thread
from vgiga_service.grpc_server import build_grpc_server, set_health
from vgiga_service.rest import create_app
from vgiga_service.settings import Settings

log = logging.getLogger("vgiga.service")


class _HttpServer(uvicorn.Server):
    """uvicorn without its own signal handlers: this process drains both transports in
    order on SIGTERM, so uvicorn must not exit (or re-raise the signal) on its own."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


def _bound_port(server: uvicorn.Server) -> int:
    for s in server.servers:
        for sock in s.sockets:
            return int(sock.getsockname()[1])
    raise RuntimeError("the HTTP server has no listening socket")


def bind_http(host: str, port: int) -> socket.socket:
    """The HTTP listening socket, bound here (not by uvicorn) so that a busy port or a
    bad host is one clear OSError instead of uvicorn's exit from inside its task."""
    family, kind, proto, _, addr = socket.getaddrinfo(
        host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
    except OSError:
        sock.close()
        raise
    return sock


def check_repository(settings: Settings) -> str | None:
    """Why the model repository cannot be served, in words; None when it can."""
    root = settings.models
    if not root.is_dir():
        return (f"--models / VGIGA_MODELS: {root} is not a directory (the model repository: "
                "<dir>/<model-name>/<version>/, docs/api.md)")
    if not os.access(root, os.R_OK | os.X_OK):
        return (f"--models / VGIGA_MODELS: {root} cannot be read by this process (user id "
                f"{os.getuid()}); give it read and search permission")
    try:
        next(iter(root.iterdir()), None)
    except OSError as exc:
        return f"--models / VGIGA_MODELS: {root} cannot be listed ({exc.strerror})"
    return None


def _print_event(event: str, **fields: object) -> None:
    print(json.dumps({"event": event, **fields}), flush=True)


async def serve(settings: Settings) -> int:
    """Run until SIGTERM / SIGINT; returns the exit status."""
    problem = check_repository(settings)
    if problem:
        log.error("%s", problem)
        return 2
    try:
        http_sock = bind_http(settings.host, settings.http_port)
    except OSError as exc:
        log.error("the HTTP server cannot listen on %s:%d (--http-port / VGIGA_HTTP_PORT): "
                  "%s", settings.host, settings.http_port, exc)
        return 1
    try:
        service = Service(settings)
        await in_fresh_thread(service.prepare)
    except ValueError as exc:
        http_sock.close()
        log.error("%s", exc)
        return 2

    tls = {}
    if settings.tls_cert is not None:
        tls = {"ssl_certfile": str(settings.tls_cert), "ssl_keyfile": str(settings.tls_key)}
    http = _HttpServer(uvicorn.Config(
        create_app(service), host=settings.host, port=settings.http_port,
        log_level=settings.log_level, access_log=False, lifespan="off",
        timeout_graceful_shutdown=int(max(1, settings.drain_timeout_s)), **tls))
    http_task = asyncio.create_task(http.serve(sockets=[http_sock]))
    while not http.started:
        if http_task.done():
            with contextlib.suppress(BaseException):
                await http_task
            log.error("the HTTP server did not start on %s:%d", settings.host,
                      settings.http_port)
            return 1
        await asyncio.sleep(0.01)
    grpc_server = None
    grpc_port: int | None = None  # null on the listening line: no gRPC server
    if settings.grpc_port >= 0:
        try:
            grpc_server, grpc_port, health = await build_grpc_server(service, settings.host,
                                                                     settings.grpc_port)
        except (OSError, RuntimeError) as exc:
            log.error("the gRPC server cannot listen on %s:%d (--grpc-port / "
                      "VGIGA_GRPC_PORT): %s", settings.host, settings.grpc_port, exc)
            http.should_exit = True
            await http_task
            return 1
        service.on_readiness.append(lambda ready: set_health(health, ready))

    announced = asyncio.Event()

    async def announce(ready: bool) -> None:
        if ready and not announced.is_set():
            announced.set()
            log.info("ready: the default model %s is verified",
                     service.repository.default_model)
            _print_event("ready")

    service.on_readiness.append(announce)
    await service.readiness_changed()
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()

    async def reload_all() -> None:
        log.info("SIGHUP: rescanning %s", settings.models)
        for c in await in_fresh_thread(service.reload_all):
            if c.status != "unchanged":
                log.info("model %s version %d: %s %s", c.name, c.version, c.status, c.reason)
        await service.readiness_changed()

    loop.add_signal_handler(signal.SIGTERM, stop.set)
    loop.add_signal_handler(signal.SIGINT, stop.set)
    loop.add_signal_handler(signal.SIGHUP, lambda: loop.create_task(reload_all()))
    # One machine-readable line, so scripts and tests that asked for port 0 learn the ports.
    _print_event("listening", http_port=_bound_port(http), grpc_port=grpc_port,
                 ready=service.ready, tls=bool(tls))

    def each_model_loaded() -> None:
        asyncio.run_coroutine_threadsafe(service.readiness_changed(), loop)

    async def load_in_background() -> None:
        try:
            changes = await in_fresh_thread(service.load_models, each_model_loaded)
        except Exception:  # the server stays up (live, not ready) and says why
            log.exception("loading the model repository %s failed", settings.models)
            changes = []
        for c in changes:
            log.info("model %s version %d: %s %s", c.name, c.version, c.status, c.reason)
        await service.readiness_changed()
        if not service.ready:
            log.warning("not ready: %s; /readyz answers 503 until a reload or SIGHUP loads "
                        "it", service.repository.not_ready_reason())
        _print_event("loaded", ready=service.ready,
                     rejected=[[c.name, c.version] for c in service.repository.rejected()])

    loading = loop.create_task(load_in_background())

    await stop.wait()
    log.info("draining: finishing requests in flight (at most %.0f s)", settings.drain_timeout_s)
    end = time.monotonic() + settings.drain_timeout_s
    service.draining = True
    await service.readiness_changed()
    # Both listeners close now and their requests in flight get the same drain budget,
    # side by side: a pod's terminationGracePeriodSeconds must cover one budget, not three.
    http.should_exit = True
    if grpc_server is not None:
        await asyncio.gather(http_task, grpc_server.stop(grace=settings.drain_timeout_s))
    else:
        await http_task
    loading.cancel()  # a load in progress is abandoned (its check process has a deadline)
    await asyncio.to_thread(service.engine.stop, max(1.0, end - time.monotonic()))
    log.info("stopped")
    return 0


def run(settings: Settings) -> int:
    logging.basicConfig(level=settings.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return asyncio.run(serve(settings))
