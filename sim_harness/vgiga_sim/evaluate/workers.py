"""Where rounds run: `vgiga_sim.executor` (in this process for one worker, in spawned
worker processes, or on Ray actors), each worker with its own World and client."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

from vgiga_sim.evaluate.rounds import RoundRunner
from vgiga_sim.evaluate.server import FATAL, RETRYABLE
from vgiga_sim.evaluate.settings import EvalConfig, EvaluationError, ModelRef
from vgiga_sim.executor import WorkerSpec, run_tasks

Task = tuple[ModelRef, int, int, bool]  # model, seed, round, capture the figure steps


def run_task(runner: RoundRunner, task: Task) -> dict[str, Any]:
    """Run a round; the server's errors come back as a record: "failed" (worth a rerun:
    down, overloaded) or "fatal" (it refused the request)."""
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
    return failed_round(task, status, f"{type(error).__name__}: {error}")


def failed_round(task: Task, status: str, error: str) -> dict[str, Any]:
    model, seed, round_id, _ = task
    return {"status": status, "model": model.label, "seed": seed, "round": round_id,
            "error": error, "time": time.time()}


class RoundWorker:
    """What one worker owns: a RoundRunner (a World, a camera, a gripper, a client)."""

    def __init__(self, cfg_dict: dict[str, Any]) -> None:
        self.runner = RoundRunner(EvalConfig.from_dict(cfg_dict))

    def run(self, task: Task) -> dict[str, Any]:
        return run_task(self.runner, task)

    def close(self) -> None:
        self.runner.close()


def round_results(cfg: EvalConfig, tasks: list[Task], log: Callable[[str], None]
                  ) -> Iterator[dict[str, Any]]:
    """Yield task results as they finish. A round whose worker died or raised on every
    try (the executor's retry rule) comes back as a "failed" record: a rerun retries it."""
    outcomes = run_tasks(WorkerSpec(RoundWorker, cfg.to_dict()), tasks, workers=cfg.workers,
                         ray_address=cfg.ray_address, in_process=True, log=log,
                         describe=lambda t: f"{t[0].label} seed {t[1]} round {t[2]}",
                         error=EvaluationError)
    try:
        for outcome in outcomes:
            yield (outcome.result if outcome.error is None
                   else failed_round(outcome.task, "failed", outcome.error))
    finally:
        outcomes.close()
