"""Where rounds run: in this process, in spawned worker processes or on Ray actors."""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from vgiga_sim.evaluate.rounds import RoundRunner
from vgiga_sim.evaluate.server import FATAL, RETRYABLE
from vgiga_sim.evaluate.settings import EvalConfig, EvaluationError, ModelRef

_RUNNER: RoundRunner | None = None


def _worker_init(cfg_dict: dict[str, Any]) -> None:
    global _RUNNER
    _RUNNER = RoundRunner(EvalConfig.from_dict(cfg_dict))


Task = tuple[ModelRef, int, int, bool]  # model, seed, round, capture the figure steps


def _worker_run(task: Task) -> dict[str, Any]:
    assert _RUNNER is not None, "worker not initialised"
    return run_task(_RUNNER, task)


def run_task(runner: RoundRunner, task: Task) -> dict[str, Any]:
    """Run a round; failures come back as a record instead of killing the pool."""
    model, seed, round_id, capture = task
    try:
        rec, snapshots = runner.run(model, seed, round_id, capture)
        return {"status": "ok", "record": rec, "snapshots": snapshots}
    except RETRYABLE as exc:
        status = "failed"
        error = exc
    except FATAL as exc:
        status = "fatal"
        error = exc
    return {"status": status, "model": model.label, "seed": seed, "round": round_id,
            "error": f"{type(error).__name__}: {error}", "time": time.time()}


class _RayRoundWorker:
    """A Ray actor holding one RoundRunner (one World, one client) for its lifetime."""

    def __init__(self, cfg_dict: dict[str, Any]) -> None:
        self.runner = RoundRunner(EvalConfig.from_dict(cfg_dict))

    def run(self, task: Task) -> dict[str, Any]:
        return run_task(self.runner, task)


def _ray_results(cfg: EvalConfig, tasks: list[Task]) -> Iterator[dict[str, Any]]:
    """Results from `cfg.workers` Ray actors on the cluster at `cfg.ray_address` ("local"
    starts a private instance). Every actor must reach `cfg.server`."""
    from vgiga_sim.cluster import start_ray

    ray, started = start_ray(cfg.ray_address, cfg.workers, EvaluationError)
    from ray.util import ActorPool
    actors: list[Any] = []
    try:
        actor = ray.remote(num_cpus=1)(_RayRoundWorker)
        actors = [actor.remote(cfg.to_dict()) for _ in range(min(cfg.workers, len(tasks)))]
        yield from ActorPool(actors).map_unordered(lambda a, t: a.run.remote(t), tasks)
    finally:
        for a in actors:
            ray.kill(a)
        if started:
            ray.shutdown()


def round_results(cfg: EvalConfig, tasks: list[Task]) -> Iterator[dict[str, Any]]:
    """Yield task results as they finish: in this process for one worker, from a pool of
    spawned processes (each with its own World and client), or from Ray actors."""
    if cfg.ray_address is not None and tasks:
        yield from _ray_results(cfg, tasks)
        return
    if cfg.workers == 1 or len(tasks) <= 1:
        runner = RoundRunner(cfg)
        try:
            for t in tasks:
                yield run_task(runner, t)
        finally:
            runner.close()
        return
    # spawn, not fork: PyBullet and Open3D hold threads and native state that a forked
    # child must not inherit. A worker that dies (or fails to start) breaks the pool with
    # an error instead of being respawned forever.
    pool = ProcessPoolExecutor(min(cfg.workers, len(tasks)),
                               mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(cfg.to_dict(),))
    try:
        futures = [pool.submit(_worker_run, t) for t in tasks]
        for f in as_completed(futures):
            try:
                result = f.result()
            except BrokenProcessPool as exc:
                raise EvaluationError(f"a worker process died ({exc}); finished rounds are "
                                      "kept, rerun the same command to resume") from exc
            yield result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
