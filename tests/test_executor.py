"""The harness's one parallel executor (`vgiga_sim.executor`) and its retry rule: a task
whose worker dies or raises is tried again on a fresh worker, at most MAX_RETRIES more
times, then comes back failed while the other tasks go on. Same rule in this process and
in spawned worker processes (Ray: tests/datagen, tests/evaluate)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from vgiga_sim.executor import MAX_RETRIES, WorkerSpec, run_tasks


class Flaky:
    """Task (name, failures, how): fails its first `failures` tries by raising, or by
    killing its worker process; the tries are counted in files under the config folder,
    so they survive a dead worker."""

    def __init__(self, folder: str) -> None:
        self.folder = Path(folder)
        self.pid = os.getpid()

    def run(self, task: tuple[str, int, str]) -> tuple[str, int]:
        name, failures, how = task
        tries = self.folder / f"{name}.tries"
        n = int(tries.read_text()) + 1 if tries.exists() else 1
        tries.write_text(str(n))
        if n <= failures:
            if how == "die":
                os._exit(7)
            raise ValueError(f"{name} fails try {n}")
        return name, self.pid


def _run(tmp_path: Path, tasks: list[tuple[str, int, str]], **kw) -> tuple[dict, list[str]]:
    lines: list[str] = []
    outcomes = run_tasks(WorkerSpec(Flaky, str(tmp_path)), tasks, log=lines.append,
                         describe=lambda t: f"task {t[0]}", **kw)
    return {o.task[0]: o for o in outcomes}, lines


@pytest.mark.parametrize("placement", [
    pytest.param({"workers": 1, "in_process": True}, marks=pytest.mark.quick), {"workers": 2}])
def test_a_raising_task_is_retried_then_reported_and_the_others_go_on(tmp_path, placement):
    tasks = [("ok", 0, "raise"), ("twice", MAX_RETRIES, "raise"),
             ("always", MAX_RETRIES + 1, "raise")]
    done, lines = _run(tmp_path, tasks, **placement)
    assert done["ok"].error is None and done["ok"].result[0] == "ok"
    assert done["twice"].error is None and done["twice"].result[0] == "twice"
    assert "ValueError: always fails try 3" in done["always"].error
    assert done["always"].result is None
    assert (tmp_path / "always.tries").read_text() == str(1 + MAX_RETRIES)  # not more
    assert sum("task twice" in line and "retrying" in line for line in lines) == MAX_RETRIES
    assert [line for line in lines if "giving up" in line] == [
        line for line in lines if line.startswith("task always") and "giving up after 3" in line]
    in_process = placement.get("in_process", False)
    assert (done["ok"].result[1] == os.getpid()) == in_process


def test_a_dead_worker_is_replaced_and_its_task_retried(tmp_path):
    tasks = [("dies", 1, "die"), ("a", 0, "raise"), ("b", 0, "raise")]
    done, lines = _run(tmp_path, tasks, workers=2)
    assert all(o.error is None for o in done.values()), done
    assert (tmp_path / "dies.tries").read_text() == "2"
    died = [line for line in lines if line.startswith("task dies: worker pid")]
    assert len(died) == 1 and "died (exit code 7); retrying (try 2 of 3)" in died[0]


def test_a_task_that_kills_every_worker_fails_alone(tmp_path):
    done, _ = _run(tmp_path, [("dies", 99, "die"), ("a", 0, "raise")], workers=2)
    assert done["a"].error is None
    assert "died (exit code 7)" in done["dies"].error
    assert (tmp_path / "dies.tries").read_text() == str(1 + MAX_RETRIES)


@pytest.mark.quick
def test_no_tasks_starts_no_worker(tmp_path):
    assert _run(tmp_path, [], workers=4) == ({}, [])
