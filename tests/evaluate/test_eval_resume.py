"""A server killed mid-run: finished rounds are kept, failures recorded, and a rerun
waits for the server to come back and resumes where the first run stopped."""

import json
import threading
import time
from pathlib import Path

import pytest
from evalsetup import eval_config, run_in_thread
from serverproc import Server, start_server

from vgiga_client import errors
from vgiga_sim import evaluate


def _wait_for(path: Path, thread: threading.Thread, result: dict, timeout: float = 120.0
              ) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        assert thread.is_alive(), f"the run ended before writing {path}: {result}"
        assert time.monotonic() < end, f"{path} did not appear"
        time.sleep(0.02)


def _kill(server: Server) -> None:
    server.proc.kill()
    server.proc.wait(10)


def _restart(repo: Path, log: Path, like: Server) -> Server:
    return start_server(repo, log, "--http-port", str(like.http_port),
                        "--grpc-port", str(like.grpc_port))


def test_server_killed_mid_run_keeps_rounds_and_the_run_resumes(model_repo, tmp_path, capfd):
    out = tmp_path / "run"
    rounds = out / "rounds" / "vgiga"
    first = start_server(model_repo, tmp_path / "a.log")
    try:
        cfg = eval_config(first.url, out, rounds=2, figure_steps=0, retry_budget_s=6.0,
                          max_failed_rounds=1)
        thread, result = run_in_thread(cfg)
        _wait_for(rounds / "0-0.json", thread, result)
        _kill(first)
        thread.join(120)
    finally:
        first.stop()
    assert isinstance(result.get("error"), evaluate.EvaluationError)
    assert "rerun the same command to resume" in str(result["error"])
    kept = (rounds / "0-0.json").read_bytes()
    assert not (rounds / "0-1.json").exists()
    failures = [json.loads(x) for x in (out / "failures.jsonl").read_text().splitlines()]
    assert failures and failures[0]["status"] == "failed"
    assert "ConnectionFailed" in failures[0]["error"] or "Unavailable" in failures[0]["error"]
    summary = json.loads((out / "summary.json").read_text())["vgiga"]
    assert summary["missing_rounds"] == 1
    assert "Incomplete run" in (out / "report.md").read_text()

    # Rerun before the server is back: the run waits for it (retry with backoff), skips
    # the finished round and completes the rest.
    capfd.readouterr()
    thread, result = run_in_thread({**cfg, "retry_budget_s": 120.0})
    said, end = "", time.monotonic() + 60
    while "retrying in" not in said:  # it says it waits for the server
        assert thread.is_alive(), result
        assert time.monotonic() < end, said
        time.sleep(0.02)
        said += capfd.readouterr().err
    assert thread.is_alive()  # waiting for the server, not failed
    second = _restart(model_repo, tmp_path / "b.log", first)
    try:
        thread.join(180)
    finally:
        second.stop()
    assert "error" not in result, result.get("error")
    assert result["summary"]["vgiga"]["rounds"] == 2
    assert result["summary"]["vgiga"]["missing_rounds"] == 0
    assert (rounds / "0-0.json").read_bytes() == kept  # finished rounds are never redone
    recs = [json.loads((rounds / f"0-{r}.json").read_text()) for r in range(2)]
    lines = [json.loads(x) for x in (out / "grasps.jsonl").read_text().splitlines()]
    assert [(g["round"], g["step"]) for g in lines] == [
        (r["round"], s["step"]) for r in recs for s in r["steps"]]  # in order, no duplicates
    assert "Incomplete run" not in (out / "report.md").read_text()


def test_retry_backs_off_exponentially_within_its_budget():
    calls, waits = [], []

    def flaky() -> str:
        calls.append(time.monotonic())
        if len(calls) < 4:
            raise errors.Unavailable("starting")
        return "ok"

    assert evaluate.retry_call(flaky, initial_s=0.5, max_s=1.0, budget_s=10.0,
                               retryable=evaluate.RETRYABLE, sleep=waits.append) == "ok"
    assert waits == [0.5, 1.0, 1.0]  # doubled, then capped

    def busy() -> str:
        calls.append(time.monotonic())
        if len(calls) < 3:
            raise errors.Unavailable("overloaded", retry_after=3.0)
        return "ok"

    waits.clear()
    calls.clear()
    assert evaluate.retry_call(busy, initial_s=0.5, max_s=1.0, budget_s=10.0,
                               retryable=evaluate.RETRYABLE, sleep=waits.append) == "ok"
    assert waits == [3.0, 3.0]  # the server's Retry-After wins over a shorter backoff

    def down() -> None:
        raise errors.ConnectionFailed("refused")

    with pytest.raises(errors.ConnectionFailed):
        evaluate.retry_call(down, initial_s=0.01, max_s=0.02, budget_s=0.1,
                            retryable=evaluate.RETRYABLE)

    def bad() -> None:
        raise errors.InvalidRequest("tsdf: wrong shape")

    waits.clear()
    with pytest.raises(errors.InvalidRequest):
        evaluate.retry_call(bad, initial_s=0.5, max_s=1.0, budget_s=10.0,
                            retryable=evaluate.RETRYABLE, sleep=waits.append)
    assert waits == []  # a bad request is not retried



@pytest.mark.quick
def test_a_run_recorded_before_object_sets_had_names_resumes_only_on_blocks(tmp_path):
    """config.json of a run made when the default was the procedural test set holds
    object_set null: resuming it on today's default (household) is a changed protocol,
    with --objects blocks it goes on; new runs record the set by its resolved name."""
    from vgiga_sim.evaluate.records import check_resume
    from vgiga_sim.evaluate.settings import check_scenes

    def cfg(**overrides):
        c = evaluate.EvalConfig.from_dict(eval_config("http://127.0.0.1:9", tmp_path,
                                                      scene="pile", **overrides))
        c.object_set = check_scenes(c)  # as run_evaluation records it
        return c

    legacy = cfg(object_set="blocks").to_dict()
    legacy["object_set"] = None
    (tmp_path / "config.json").write_text(json.dumps(legacy))
    household = cfg()
    assert household.object_set == "household/pile/test"
    with pytest.raises(evaluate.EvaluationError, match="object_set: was 'pile/test'"):
        check_resume(household, tmp_path)
    check_resume(cfg(object_set="blocks"), tmp_path)  # the same protocol: no error
