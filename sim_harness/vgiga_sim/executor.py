"""The one parallel executor of the harness's long jobs, data generation and evaluation.

A job is a list of independent tasks and a worker: `WorkerSpec(factory, config)`, where
`factory(config)` (module-level, so that it pickles) builds an object that owns what a
task needs (a PyBullet world, a client) and whose `run(task)` returns the task's
result. Tasks run in this process (`in_process=True` and one worker), in spawned worker
processes, or on Ray actors (`ray_address`); results come back to this process, which
alone writes the job's files, so every way gives the same files.

Retry rule, the same for every job and every way of running it: a task whose worker
dies (killed, crashed) or whose `run` raises is tried again on a fresh worker, at most
`MAX_RETRIES` more times; after 1 + MAX_RETRIES tries it comes back as failed, with the
reason, and the other tasks go on. A failure the job expects (a server that is down) is
the job's own to handle: its `run` returns it as a result instead of raising.

Worker processes are spawned, not forked (PyBullet and Open3D hold threads and native
state that a forked child must not inherit), run one BLAS/OpenMP thread each (W workers
share the cores; more threads would only contend and make float sums order-dependent),
ignore Ctrl-C (this process decides) and get one task at a time over their own pipe, so
that a worker killed mid-send cannot block the others.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

MAX_RETRIES = 2  # a task is tried at most 1 + MAX_RETRIES times


@dataclass(frozen=True)
class WorkerSpec:
    """How to build a worker: `factory(config)` -> an object with `run(task)` (and
    optionally `close()`); both must pickle (a module-level function, plain data)."""

    factory: Callable[[Any], Any]
    config: Any


@dataclass(frozen=True)
class Outcome:
    """One task's end: its result, or (after every try failed) why it failed."""

    task: Any
    result: Any = None
    error: str | None = None


def run_tasks(spec: WorkerSpec, tasks: Sequence[Any], *, workers: int,
              ray_address: str | None = None, in_process: bool = False,
              log: Callable[[str], None], describe: Callable[[Any], str] = str,
              error: type[Exception] = RuntimeError) -> Iterator[Outcome]:
    """Yield an Outcome per task as tasks finish (in no fixed order). `describe(task)`
    names a task in the log's retry lines; `error` is raised when Ray cannot be used.
    Closing the iterator early (an exception in the caller, Ctrl-C) stops the workers."""
    if not tasks:
        return
    workers = max(1, min(workers, len(tasks)))
    if ray_address is not None:
        yield from _ray(spec, tasks, workers, ray_address, log, describe, error)
    elif in_process and workers == 1:
        yield from _in_process(spec, tasks, log, describe)
    else:
        pool = _LocalPool(spec, workers, log)
        finished = False
        try:
            yield from pool.run(tasks, describe)
            finished = True
        finally:
            pool.close(terminate=not finished)


class _Tries:
    """The retry rule's bookkeeping: tries per task, and the log line of each failure."""

    def __init__(self, log: Callable[[str], None], describe: Callable[[Any], str]) -> None:
        self.log, self.describe = log, describe
        self.count: dict[int, int] = {}

    def start(self, i: int) -> None:
        self.count[i] = self.count.get(i, 0) + 1

    def failed(self, i: int, task: Any, message: str, queue: deque[int]) -> list[Outcome]:
        """Task `i` just failed with `message`: put it back at the head of `queue` for
        another try ([]), or, its tries used up, [its failed Outcome]."""
        tries = self.count[i]
        if tries <= MAX_RETRIES:
            self.log(f"{self.describe(task)}: {message}; retrying "
                     f"(try {tries + 1} of {1 + MAX_RETRIES})")
            queue.appendleft(i)
            return []
        self.log(f"{self.describe(task)}: {message}; giving up after {tries} tries")
        return [Outcome(task, error=message)]


def _in_process(spec: WorkerSpec, tasks: Sequence[Any], log: Callable[[str], None],
                describe: Callable[[Any], str]) -> Iterator[Outcome]:
    tries = _Tries(log, describe)
    worker = spec.factory(spec.config)
    try:
        queue = deque(range(len(tasks)))
        while queue:
            i = queue.popleft()
            tries.start(i)
            try:
                result = worker.run(tasks[i])
            except Exception:
                yield from tries.failed(i, tasks[i], f"raised:\n{traceback.format_exc()}", queue)
                continue
            yield Outcome(tasks[i], result)
    finally:
        _close(worker)


def _close(worker: Any) -> None:
    close = getattr(worker, "close", None)
    if close is not None:
        close()


# -- worker processes ------------------------------------------------------------------
def _worker_main(spec: WorkerSpec, conn: multiprocessing.connection.Connection) -> None:
    """Worker process: one worker object, tasks on request until None or EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides about Ctrl-C
    worker = spec.factory(spec.config)
    try:
        while True:
            try:
                job = conn.recv()
            except EOFError:
                return
            if job is None:
                return
            i, task = job
            try:
                conn.send(("done", i, worker.run(task)))
            except Exception:
                conn.send(("error", i, traceback.format_exc()))
    finally:
        _close(worker)


@dataclass
class _Worker:
    process: multiprocessing.process.BaseProcess
    conn: multiprocessing.connection.Connection
    index: int | None = None  # the task it works on


class _LocalPool:
    def __init__(self, spec: WorkerSpec, workers: int, log: Callable[[str], None]) -> None:
        self.spec = spec
        self.ctx = multiprocessing.get_context("spawn")
        self.log = log
        self.workers = [self._start() for _ in range(workers)]

    def _start(self) -> _Worker:
        parent, child = self.ctx.Pipe()
        env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
        os.environ.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        try:
            process = self.ctx.Process(target=_worker_main, args=(self.spec, child),
                                       daemon=True)
            process.start()
        finally:
            for k, v in env.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        return _Worker(process, parent)

    def run(self, tasks: Sequence[Any], describe: Callable[[Any], str]) -> Iterator[Outcome]:
        tries = _Tries(self.log, describe)
        queue = deque(range(len(tasks)))
        while queue or any(w.index is not None for w in self.workers):
            for n, w in enumerate(self.workers):
                if w.index is None and queue:
                    if not w.process.is_alive():  # died after its last result
                        self.log(f"worker pid {w.process.pid} died while idle (exit code "
                                 f"{w.process.exitcode}); starting another")
                        w = self.workers[n] = self._start()
                    w.index = queue.popleft()
                    tries.start(w.index)
                    with contextlib.suppress(OSError):  # a dead worker shows as a crash
                        w.conn.send((w.index, tasks[w.index]))
            waitables = {w.conn: w for w in self.workers if w.index is not None}
            waitables.update({w.process.sentinel: w for w in self.workers
                              if w.index is not None})
            for ready in multiprocessing.connection.wait(list(waitables)):
                w = waitables[ready]
                if w.index is None:
                    continue  # already handled through its other handle
                try:
                    kind, _, payload = w.conn.recv() if w.conn.poll() else (None,) * 3
                except (EOFError, OSError):
                    kind = None
                i, w.index = w.index, None
                if kind == "done":
                    yield Outcome(tasks[i], payload)
                    continue
                if kind == "error":
                    message = f"raised:\n{payload}"
                else:
                    w.process.join(timeout=5)
                    message = (f"worker pid {w.process.pid} died (exit code "
                               f"{w.process.exitcode})")
                    self.workers[self.workers.index(w)] = self._start()
                yield from tries.failed(i, tasks[i], message, queue)

    def close(self, terminate: bool = False) -> None:
        for w in self.workers:
            if terminate:
                w.process.terminate()
            else:
                with contextlib.suppress(OSError):
                    w.conn.send(None)
        for w in self.workers:
            w.process.join(timeout=10)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()


# -- Ray --------------------------------------------------------------------------------
class _RayWorker:
    """A Ray actor holding one worker object for its lifetime."""

    def __init__(self, spec: WorkerSpec) -> None:
        self.worker = spec.factory(spec.config)

    def run(self, task: Any) -> Any:
        return self.worker.run(task)


def _ray(spec: WorkerSpec, tasks: Sequence[Any], workers: int, address: str,
         log: Callable[[str], None], describe: Callable[[Any], str],
         error: type[Exception]) -> Iterator[Outcome]:
    """`workers` actors of the Ray cluster at `address` ('local' starts a private
    instance). Ray restarts an actor that died; the retry rule is this module's (Ray's
    own task retries are off), so a task fails the same way here as on local workers."""
    from vgiga_sim.cluster import start_ray

    ray, started = start_ray(address, workers, error)
    actors: list[Any] = []
    try:
        actor = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=0)(_RayWorker)
        actors = [actor.remote(spec) for _ in range(workers)]
        tries = _Tries(log, describe)
        queue = deque(range(len(tasks)))
        running: dict[Any, tuple[Any, int]] = {}
        while queue or running:
            for a in actors:
                if queue and all(a is not b for b, _ in running.values()):
                    i = queue.popleft()
                    tries.start(i)
                    running[a.run.remote(tasks[i])] = (a, i)
            ready, _ = ray.wait(list(running), num_returns=1)
            _, i = running.pop(ready[0])
            try:
                result = ray.get(ready[0])
            except (ray.exceptions.RayError, OSError) as exc:
                yield from tries.failed(i, tasks[i], f"failed on Ray: {exc}", queue)
                continue
            yield Outcome(tasks[i], result)
    finally:
        for a in actors:
            ray.kill(a)
        if started:
            ray.shutdown()
