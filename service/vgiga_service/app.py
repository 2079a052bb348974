"""The service object both transports call: model repository, engine, metrics, control.

REST routes and gRPC servicers only translate between their wire form and the calls
here, so a request means the same thing on every transport. Every detect, whatever
carried it, takes one path: the transport opens a `Call` (request id, deadline) and
hands `Service.detect` its decoder; the decoder turns the wire form into one validated
`DetectRequest`; the service resolves the model version and runs it on the engine; the
one `DetectOutcome` (the detector's result arrays, who answered, timings) goes back to
the transport's encoder.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import hmac
import logging
import threading
import time
import uuid
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from vgiga_service import views
from vgiga_service.contract import (
    DetectOutcome,
    DetectRequest,
    ModelRef,
    check_request_id,
    fields_checked,
)
from vgiga_service.engine import InferenceEngine
from vgiga_service.errors import ErrorKind, ServiceError
from vgiga_service.metrics import ServiceMetrics
from vgiga_service.repository import Change, ModelRepository
from vgiga_service.settings import Settings

log = logging.getLogger("vgiga.service")


def new_request_id() -> str:
    return uuid.uuid4().hex


@dataclass
class Call:
    """One detect call as its transport received it: the request id (the caller's, else a
    new one; a decoder may replace it with one the body names), the caller's deadline
    (time.monotonic(), None = none) and when the transport started on it
    (time.perf_counter(), for the "parse" and "total" timings)."""

    request_id: str
    deadline: float | None = None
    t_start: float = field(default_factory=time.perf_counter)
    # returns once the caller has gone away (an HTTP client that disconnected): its
    # queued work is dropped; a gRPC cancel cancels the handler's task instead
    gone: Callable[[], Awaitable[Any]] | None = None

    @classmethod
    def begin(cls, request_id: str | None) -> Call:
        """A call with the caller's request id (checked) or a new one."""
        t0 = time.perf_counter()
        return cls(check_request_id(request_id, new_request_id), t_start=t0)

    def rename(self, request_id: str | None) -> None:
        """The id the request itself names (OIP's `id`), when it names one."""
        if request_id:
            self.request_id = check_request_id(request_id, new_request_id)


def in_fresh_thread(fn: Callable[..., Any], *args: Any) -> asyncio.Future:
    """Run `fn(*args)` on a new thread that ends with it, awaitably.

    Model loading and verification run torch, and a thread that ran torch keeps an OpenMP
    thread team for as long as it lives. libgomp counts every team: once the teams hold
    more threads than there are CPUs it stops spin-waiting between parallel regions, and
    every one of the pipeline's ~400 small parallel regions per detect then pays a futex
    wake-up (measured: a detect on a 2-core machine took 2x as long). A long-lived pool
    thread (asyncio.to_thread) would keep its team; a thread that exits frees it, so the
    inference worker's team stays the only one."""
    fut: concurrent.futures.Future = concurrent.futures.Future()

    def run() -> None:
        if not fut.set_running_or_notify_cancel():
            return
        try:
            fut.set_result(fn(*args))
        except BaseException as exc:  # handed to the awaiting coroutine
            fut.set_exception(exc)

    threading.Thread(target=run, name="vgiga-control", daemon=True).start()
    return asyncio.wrap_future(fut)


class Service:
    def __init__(self, settings: Settings, repository: ModelRepository | None = None) -> None:
        self.settings = settings
        self.metrics = ServiceMetrics()
        if repository is None:
            from vgiga_service.loadguard import LoadLimits

            repository = ModelRepository(settings.models, settings.default_model,
                                         load_limits=LoadLimits(settings.load_timeout_s,
                                                                settings.load_memory_mb))
        self.repository = repository
        self.engine = InferenceEngine(workers=settings.workers, max_batch=settings.max_batch,
                                      batch_delay_ms=settings.batch_delay_ms,
                                      max_queue=settings.max_queue,
                                      max_samples=settings.max_samples or None,
                                      metrics=self.metrics)
        self.draining = False
        self.started = time.time()
        # Told whenever readiness may have changed (a reload, SIGHUP, drain): the gRPC
        # health service follows /readyz through it.
        self.on_readiness: list[Callable[[bool], Awaitable[None]]] = []

    async def readiness_changed(self) -> None:
        for hook in self.on_readiness:
            await hook(self.ready)

    def start(self) -> list[Change]:
        """Check the configuration, load every model version, start the workers."""
        self.prepare()
        return self.load_models()

    def prepare(self) -> None:
        """Check the configuration and start the workers; no model is loaded yet (the
        server opens its ports now, live but not ready, and loads in the background)."""
        if self.settings.torch_threads > 0:
            import torch

            torch.set_num_threads(self.settings.torch_threads)
        self.repository.check_default()
        self.engine.start()

    def load_models(self, after_each: Callable[[], None] | None = None) -> list[Change]:
        """Load every model, the default first (readiness waits only for it);
        `after_each()` runs after each model (the server re-evaluates readiness)."""
        default = self.repository.default_model
        names = self.repository.model_names()
        changes: list[Change] = []
        # until its turn comes, a model is listed as loading and its requests are told to
        # retry, not that it does not exist
        self.repository.expect_loading(names)
        try:
            for name in sorted(names, key=lambda n: n != default):
                try:
                    changes += self.repository.reload(name)
                except ServiceError as exc:  # the folder went away meanwhile
                    log.warning("model %s: %s", name, exc.message)
                self._record_changes(changes)
                if after_each is not None:
                    after_each()
        finally:
            self.repository.expect_loading(())
        return changes

    @property
    def ready(self) -> bool:
        return not self.draining and self.repository.ready

    def model_ready(self, name: str, version: int | None) -> bool:
        """OIP's model readiness: a model still loading after start-up is known and not
        ready; an unknown model or version raises NOT_FOUND, as OIP servers answer."""
        if name in self.repository.loading():
            return False
        self.repository.resolve(name, version)
        return not self.draining

    async def detect(self, call: Call, decode: Callable[[], DetectRequest]) -> DetectOutcome:
        """The one detect pipeline: `decode()` the transport's request (a `FieldError`
        is 422 naming the field), run it on the version it names (or the default,
        latest), and return the outcome for the transport to encode."""
        with fields_checked():
            # off the event loop: a depth request's decoding and fusion take tens of ms,
            # which would hold up every other request and health check meanwhile
            req = await asyncio.to_thread(decode)
        parse_ms = (time.perf_counter() - call.t_start) * 1000.0
        if self.draining:
            raise ServiceError(ErrorKind.UNAVAILABLE, "the server is shutting down; retry on "
                               "another replica", retry_after=1.0)
        entry = self.repository.resolve(req.model, req.version)
        self.metrics.queue_depth.set(self.engine.pending)
        res = await self.engine.run(entry, req.volume, req.params, call.deadline,
                                    call.request_id, call.gone)
        result, frame, tsdf = res.result, None, None
        if req.views is not None:  # detected in the grid frame: into the caller's
            result = views.result_to_caller(result, req.views.workspace)
            frame = req.views.frame
            tsdf = req.volume.values if req.include_tsdf else None
        timing = {"parse": parse_ms, "queue": res.queue_ms, "inference": res.inference_ms}
        if req.views is not None:
            timing["fusion"] = req.fusion_ms
        for stage, ms in res.result.timing_ms.items():
            timing[f"model.{stage.removesuffix('_ms')}"] = ms
        timing["total"] = (time.perf_counter() - call.t_start) * 1000.0
        self.metrics.observe_stages({k: timing[k] for k in ("parse", "queue", "inference",
                                                            "total")})
        return DetectOutcome(result=result, request_id=call.request_id, timing_ms=timing,
                             model=ModelRef(entry.name, entry.version, entry.digest),
                             frame=frame, tsdf=tsdf)

    # --- control --------------------------------------------------------------------------

    def check_token(self, authorization: str | None) -> None:
        """Control calls need `Authorization: Bearer <token>`; without a token they are off."""
        token = self.settings.control_token
        if not token:
            raise ServiceError(ErrorKind.PERMISSION_DENIED, "control endpoints are disabled; "
                               "start the server with --control-token / VGIGA_CONTROL_TOKEN")
        scheme, _, given = (authorization or "").strip().partition(" ")
        given = given.strip()
        if (scheme.lower() != "bearer" or not given
                or not hmac.compare_digest(given.encode(), token.encode())):
            raise ServiceError(ErrorKind.UNAUTHENTICATED, "a valid 'Authorization: Bearer "
                               "<control token>' is required")

    async def reload(self, name: str) -> tuple[dict, list[Change]]:
        """Rescan one model off the event loop; rejected versions raise CHECKPOINT_REJECTED."""
        changes = await in_fresh_thread(self.repository.reload, name)
        self._record_changes(changes)
        await self.readiness_changed()
        if not self.repository.loaded().get(name):
            return {"name": name, "versions": []}, changes
        return self.repository.describe_model(name), changes

    def reload_all(self) -> list[Change]:
        """SIGHUP: rescan every model (run it with `in_fresh_thread`)."""
        changes = self.repository.load_all()
        self._record_changes(changes)
        return changes

    def _record_changes(self, changes: list[Change]) -> None:
        for c in changes:
            if c.status != "unchanged":
                self.metrics.reloads.labels(c.name, c.status).inc()
        self.metrics.model_loaded.clear()
        for name, versions in self.repository.loaded().items():
            for v, entry in versions.items():
                self.metrics.model_loaded.labels(name, str(v), entry.digest).set(1)
        self.metrics.model_rejected.clear()
        for c in self.repository.rejected():
            self.metrics.model_rejected.labels(c.name, str(c.version)).set(1)


def rejected_error(name: str, changes: list[Change]) -> ServiceError | None:
    """The CHECKPOINT_REJECTED error for a reload that refused some version, else None."""
    bad = [c for c in changes if c.status == "rejected"]
    if not bad:
        return None
    detail = "; ".join(f"version {c.version}: {c.reason}" for c in bad)
    applied = [f"version {c.version} {c.status}" for c in changes
               if c.status in ("loaded", "reloaded", "removed")]
    after = (f"the other changes were applied ({', '.join(applied)})" if applied
             else "the serving versions are unchanged")
    return ServiceError(ErrorKind.CHECKPOINT_REJECTED, f"model {name!r}: checkpoint rejected "
                        f"({detail}); {after}", field="model")
