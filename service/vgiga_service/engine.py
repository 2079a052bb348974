"""Runs inference off the event loop, with bounded concurrency and a bounded queue.

Requests wait in one queue; `workers` threads each take the oldest request plus every
queued request for the same model version (up to `max_batch`) and run them through the
encoder in one `detect_batch` call. A lone request therefore never waits for company
(no added latency with one client), and under load requests batch by themselves; an
optional `batch_delay_ms` lets a worker wait a little for a fuller batch where the
model gains from it. A full queue answers 503 / UNAVAILABLE at once (with Retry-After)
instead of letting latency grow without bound; a request whose deadline passes while
queued is dropped before it costs any compute, and so is one whose caller went away (an
HTTP client that closed its connection, a gRPC call cancelled or past its deadline): each
such drop counts in `vgiga_dropped_requests`. A request that would decode more grasp
samples than `max_samples` (band centres x num_samples) is refused with 422 before any
network runs, so one request cannot hold the worker for seconds or take the pod's memory.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import torch

from vgiga.grasps import DetectParams, DetectResult, TsdfVolume
from vgiga.inference import CancelledError as DetectCancelledError
from vgiga.inference import WorkLimitError
from vgiga_service.errors import ErrorKind, ServiceError
from vgiga_service.metrics import ServiceMetrics
from vgiga_service.repository import LoadedVersion

log = logging.getLogger("vgiga.service.engine")


@dataclass
class _Job:
    entry: LoadedVersion
    volume: TsdfVolume
    params: DetectParams
    deadline: float | None  # time.monotonic() after which the caller has given up
    request_id: str = "-"  # for the server's log
    enqueued: float = field(default_factory=time.monotonic)
    future: concurrent.futures.Future = field(default_factory=concurrent.futures.Future)


def _all_late(jobs: list[_Job]) -> bool:
    """Every caller of a running batch has given up (its deadline passed): the batch may
    stop part-way (`vgiga.inference.CancelledError`), freeing the worker for requests
    that someone still waits for."""
    now = time.monotonic()
    return all(j.deadline is not None and now >= j.deadline for j in jobs)


def _stopped(job: _Job) -> None:
    job.future.set_exception(ServiceError(
        ErrorKind.DEADLINE_EXCEEDED, "the request's deadline passed during its inference, "
        "which was stopped there"))


@dataclass
class EngineResult:
    result: DetectResult
    queue_ms: float
    inference_ms: float
    batch_size: int


class InferenceEngine:
    def __init__(
        self,
        *,
        workers: int = 1,
        max_batch: int = 8,
        batch_delay_ms: float = 0.0,
        max_queue: int = 64,
        max_samples: int | None = None,
        metrics: ServiceMetrics | None = None,
    ) -> None:
        if workers < 1 or max_batch < 1 or max_queue < 0 or batch_delay_ms < 0:
            raise ValueError("workers and max_batch must be >= 1, max_queue and "
                             "batch_delay_ms >= 0")
        if max_samples is not None and max_samples < 1:
            raise ValueError("max_samples must be >= 1 (or None: no limit)")
        self.max_samples = max_samples
        self.workers = workers
        self.max_batch = max_batch
        self.batch_delay_s = batch_delay_ms / 1000.0
        self.max_queue = max_queue
        self.metrics = metrics
        self._queue: deque[_Job] = deque()
        self._cond = threading.Condition()
        self._running = 0  # jobs being computed now
        self._stopping = False
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        """Start the workers; returns once each has taken its torch thread count."""
        ready = []
        for i in range(self.workers):
            started = threading.Event()
            t = threading.Thread(target=self._work, args=(started,), name=f"vgiga-infer-{i}",
                                 daemon=True)
            t.start()
            self._threads.append(t)
            ready.append(started)
        for started in ready:
            started.wait()

    def stop(self, timeout: float = 30.0) -> None:
        """Finish what is queued and running, then end the workers."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        end = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, end - time.monotonic()))

    @property
    def pending(self) -> int:
        """Queued plus running requests."""
        with self._cond:
            return len(self._queue) + self._running

    # --- the caller's side (event loop) ---------------------------------------------------

    def submit(self, entry: LoadedVersion, volume: TsdfVolume, params: DetectParams,
               deadline: float | None, request_id: str = "-") -> concurrent.futures.Future:
        """Queue one request; raises UNAVAILABLE when the queue is full."""
        job = _Job(entry, volume, params, deadline, request_id)
        with self._cond:
            if self._stopping:
                raise ServiceError(ErrorKind.UNAVAILABLE, "the server is shutting down; retry "
                                   "on another replica", retry_after=1.0)
            if len(self._queue) >= self.max_queue:
                self._purge()
            if len(self._queue) >= self.max_queue:
                raise ServiceError(ErrorKind.UNAVAILABLE, f"overloaded: {len(self._queue)} "
                                   f"requests queued (limit {self.max_queue}); retry later",
                                   retry_after=1.0)
            self._queue.append(job)
            self._cond.notify()
        return job.future

    def _purge(self) -> None:
        """Drop queued jobs whose callers gave up, so they hold no queue slot (lock held)."""
        live = [j for j in self._queue if not j.future.cancelled()]
        self._dropped("cancelled", len(self._queue) - len(live))
        self._queue.clear()
        self._queue.extend(live)

    def _dropped(self, reason: str, n: int = 1) -> None:
        if self.metrics is not None and n:
            self.metrics.dropped.labels(reason).inc(n)

    async def run(self, entry: LoadedVersion, volume: TsdfVolume, params: DetectParams,
                  deadline: float | None, request_id: str = "-",
                  gone: Callable[[], Awaitable[Any]] | None = None) -> EngineResult:
        """Queue a request and await its result without blocking the event loop.

        The job is cancelled (dropped unseen if still queued; a job already running
        finishes unseen) when the deadline passes, when the awaiting task is cancelled
        (a gRPC cancel), or when `gone()` returns (an HTTP client that disconnected)."""
        fut = self.submit(entry, volume, params, deadline, request_id)
        wrapped = asyncio.wrap_future(fut)
        watcher = asyncio.ensure_future(gone()) if gone is not None else None
        timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
        try:
            done, _ = await asyncio.wait({wrapped} | ({watcher} if watcher else set()),
                                         timeout=timeout,
                                         return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:
            fut.cancel()
            raise
        finally:
            if watcher is not None:
                watcher.cancel()
        if wrapped in done:
            return wrapped.result()
        fut.cancel()
        wrapped.cancel()
        if watcher is not None and watcher in done:
            raise ServiceError(ErrorKind.DEADLINE_EXCEEDED, "the client closed the "
                               "connection before its grasps were ready; its work was dropped")
        raise ServiceError(ErrorKind.DEADLINE_EXCEEDED, "the request's deadline passed "
                           "before its grasps were ready")

    # --- the workers ------------------------------------------------------------------------

    def _take_batch(self) -> list[_Job] | None:
        with self._cond:
            while not self._queue:
                if self._stopping:
                    return None
                self._cond.wait()
            first = self._queue.popleft()
            batch = [first]
            self._collect(batch)
            if self.batch_delay_s > 0:
                until = time.monotonic() + self.batch_delay_s
                while len(batch) < self.max_batch and (left := until - time.monotonic()) > 0:
                    self._cond.wait(left)
                    self._collect(batch)
            self._running += len(batch)
            return batch

    def _collect(self, batch: list[_Job]) -> None:
        """Move queued jobs for the same model version into `batch` (lock held)."""
        entry = batch[0].entry
        keep: deque[_Job] = deque()
        while self._queue and len(batch) < self.max_batch:
            job = self._queue.popleft()
            (batch if job.entry is entry else keep).append(job)
        keep.extend(self._queue)
        self._queue.clear()
        self._queue.extend(keep)

    def _work(self, started: threading.Event) -> None:
        # torch's intra-op thread count is per thread, taken from the process's setting at
        # the thread's first torch call, and a detect lowers that setting for a moment
        # (`vgiga.inference.Detector`: the encoder beside the noise lane): take it now,
        # at start, so that a worker's first request cannot catch it lowered for good.
        torch.get_num_threads()
        started.set()
        while (batch := self._take_batch()) is not None:
            try:
                self._run_batch(batch)
            finally:
                with self._cond:
                    self._running -= len(batch)

    def _run_batch(self, batch: list[_Job]) -> None:
        now = time.monotonic()
        live = []
        for job in batch:
            if not job.future.set_running_or_notify_cancel():
                self._dropped("cancelled")  # the caller gave up while it was queued
                continue
            if job.deadline is not None and now >= job.deadline:
                self._dropped("deadline")
                job.future.set_exception(ServiceError(
                    ErrorKind.DEADLINE_EXCEEDED, "the request's deadline passed while it was "
                    "queued"))
                continue
            live.append(job)
        if live:
            self._compute(live, now)

    def _compute(self, live: list[_Job], now: float) -> None:
        model = live[0].entry.model
        t0 = time.perf_counter()
        try:
            if len(live) == 1:
                results = [model.detect(live[0].volume, live[0].params,
                                        max_samples=self.max_samples,
                                        cancelled=functools.partial(_all_late, live))]
            else:
                results = model.detect_batch([(j.volume, j.params) for j in live],
                                             max_samples=self.max_samples,
                                             cancelled=functools.partial(_all_late, live))
        except DetectCancelledError:
            for job in live:
                _stopped(job)
            return
        except WorkLimitError as exc:  # nothing ran: refuse those, compute the others
            for i, job in enumerate(live):
                if i in exc.over:
                    self._refuse(job, *exc.over[i], exc.limit)
            rest = [job for i, job in enumerate(live) if i not in exc.over]
            if rest:
                self._compute(rest, now)
            return
        except Exception as exc:  # a failing model must not kill the worker
            if len(live) == 1:
                self._fail(live[0], exc)
                return
            # One bad request must not fail the others batched with it: each is run
            # alone (a batched request gets the grasps it gets alone), and only the
            # ones that fail alone fail.
            log.warning("batch of %d failed (%s: %s); running its requests one by one",
                        len(live), type(exc).__name__, exc)
            for job in live:
                self._run_one(job, now)
            return
        inference_ms = (time.perf_counter() - t0) * 1000.0
        if self.metrics is not None:
            self.metrics.batch_size.observe(len(live))
        for job, result in zip(live, results, strict=True):
            job.future.set_result(EngineResult(result, (now - job.enqueued) * 1000.0,
                                               inference_ms, len(live)))

    def _run_one(self, job: _Job, now: float) -> None:
        if job.deadline is not None and time.monotonic() >= job.deadline:
            job.future.set_exception(ServiceError(
                ErrorKind.DEADLINE_EXCEEDED, "the request's deadline passed while its batch "
                "was retried one by one"))
            return
        t0 = time.perf_counter()
        try:
            result = job.entry.model.detect(job.volume, job.params,
                                            max_samples=self.max_samples,
                                            cancelled=functools.partial(_all_late, [job]))
        except DetectCancelledError:
            _stopped(job)
            return
        except WorkLimitError as exc:
            self._refuse(job, *exc.over[0], exc.limit)
            return
        except Exception as exc:
            self._fail(job, exc)
            return
        if self.metrics is not None:
            self.metrics.batch_size.observe(1)
        job.future.set_result(EngineResult(result, (now - job.enqueued) * 1000.0,
                                           (time.perf_counter() - t0) * 1000.0, 1))

    @staticmethod
    def _refuse(job: _Job, centres: int, samples: int, limit: int) -> None:
        """422 for a request over the work limit: which knob to turn, and why."""
        n = samples // max(centres, 1)
        field = "tsdf" if centres > limit else "num_samples"
        job.future.set_exception(ServiceError(
            ErrorKind.INVALID_ARGUMENT,
            f"{field}: the request needs {samples} grasp samples ({centres} grasp centres in the "
            f"grid's near-surface band x {n} per centre), over this server's limit of "
            f"{limit} (VGIGA_MAX_SAMPLES). A camera's view of a table has ~5000-8000 "
            f"centres; many more means free space is sent as ~1 where it should be 0 "
            f"(docs/api.md, the far field), else lower num_samples", field=field))

    @staticmethod
    def _fail(job: _Job, exc: Exception) -> None:
        log.error("inference failed for request %s (%s version %d)", job.request_id,
                  job.entry.name, job.entry.version, exc_info=exc)
        job.future.set_exception(ServiceError(
            ErrorKind.INTERNAL, f"inference failed: {type(exc).__name__}: {exc}"))
