"""Clutter-removal evaluation against a live server (random-initialised checkpoints):
valid logs and summary, identical scenes for every model and worker count, the CLI over
gRPC, and the protocol lock on resume."""

import csv
import json
import multiprocessing
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from evalsetup import eval_config, run_in_thread

from vgiga_sim import diversity, evaluate, household
from vgiga_sim.evaluate_cli import (
    DEVELOPMENT_SEEDS,
    TEST_SEEDS,
    VALIDATION_SEEDS,
    split_selection,
)

GRASP_KEYS = {"model", "seed", "round", "step", "position", "orientation", "quality",
              "success", "outcome", "model_version", "model_digest", "latency_ms"}


def _strip_timing(rec: dict) -> dict:
    """A round record without wall-clock fields (which differ run to run)."""
    rec = dict(rec)
    for k in ("seconds", "retries", "phases_s"):
        rec.pop(k)
    rec["requests"] = [{k: v for k, v in q.items() if k not in ("latency_ms", "server_ms")}
                       for q in rec["requests"]]
    rec["steps"] = [{k: v for k, v in s.items()
                     if k not in ("latency_ms", "server_timing_ms", "integration_s")}
                    for s in rec["steps"]]
    return rec


def test_one_round_writes_valid_logs_and_summary(live_server, tmp_path):
    out = tmp_path / "run"
    summary = evaluate.run_evaluation(eval_config(live_server.url, out))
    assert list(summary) == ["vgiga"]  # the server's default model
    s = summary["vgiga"]
    assert s["seeds"] == [0] and s["rounds"] == 1 and s["missing_rounds"] == 0
    assert s["versions"] == [1]

    rec = json.loads((out / "rounds" / "vgiga" / "0-0.json").read_text())
    assert rec["objects"] >= 1
    assert rec["end"] in {"cleared", "consecutive_failures", "no_detection", "empty_cloud"}
    assert rec["attempts"] == len(rec["steps"]) and rec["successes"] <= rec["attempts"]
    assert len(rec["requests"]) >= rec["attempts"]

    lines = [json.loads(x) for x in (out / "grasps.jsonl").read_text().splitlines()]
    assert len(lines) == rec["attempts"] == s["attempts"]
    for g in lines:
        assert set(g) >= GRASP_KEYS
        assert 0.0 <= g["quality"] <= 1.0 and g["latency_ms"] > 0
        assert len(g["position"]) == 3 and len(g["orientation"]) == 4
    assert [g["step"] for g in lines] == list(range(len(lines)))

    rows = list(csv.DictReader((out / "rounds.csv").open()))
    assert len(rows) == 1 and int(rows[0]["attempts"]) == rec["attempts"]

    doc = json.loads((out / "summary.json").read_text())
    assert list(doc) == ["vgiga"]
    gsr, dr = doc["vgiga"]["gsr"], doc["vgiga"]["dr"]
    expect_gsr = 100 * rec["successes"] / rec["attempts"] if rec["attempts"] else 0.0
    assert gsr["val"] == pytest.approx([expect_gsr]) and gsr["std"] == 0.0
    assert dr["val"] == pytest.approx([100 * rec["successes"] / rec["objects"]])
    assert (doc["vgiga"]["scene"], doc["vgiga"]["object_set"]) == ("pile",
                                                                   "household/pile/test")
    assert json.loads((out / "config.json").read_text())["noise"] == "dex"
    assert (out / "table.md").read_text().startswith("| Method | Pile GSR (%) | Pile DR (%) |")
    report = (out / "report.md").read_text()
    assert "## Table I" in report and "![grasps](grasps.png)" in report
    assert list((out / "figures" / "vgiga").glob("0-0-0.npz"))

    # A rerun has nothing left to do and leaves the finished round untouched.
    before = (out / "rounds" / "vgiga" / "0-0.json").read_bytes()
    again = evaluate.run_evaluation(eval_config(live_server.url, out))
    assert again["vgiga"]["gsr"] == s["gsr"]
    assert (out / "rounds" / "vgiga" / "0-0.json").read_bytes() == before


def test_models_see_identical_scenes_whatever_the_workers(live_server, tmp_path):
    cfg = eval_config(live_server.url, tmp_path / "w1", rounds=1, models=["vgiga", "giga:1"],
                      figure_steps=0)
    evaluate.run_evaluation(cfg)
    evaluate.run_evaluation({**cfg, "out": str(tmp_path / "w2"), "workers": 2})
    evaluate.run_evaluation({**cfg, "out": str(tmp_path / "ray"), "workers": 2,
                             "ray_address": "local"})
    for r in range(1):
        a = json.loads((tmp_path / "w1" / "rounds" / "vgiga" / f"0-{r}.json").read_text())
        b = json.loads((tmp_path / "w1" / "rounds" / "giga-v1" / f"0-{r}.json").read_text())
        assert a["scene_seed"] == b["scene_seed"] == evaluate.scene_seed(0, r)
        assert a["scene"] == b["scene"] and a["objects"] == b["objects"]
        # Two processes, or two Ray actors, reproduce the one-process run exactly.
        for label in ("vgiga", "giga-v1"):
            one = json.loads((tmp_path / "w1" / "rounds" / label / f"0-{r}.json").read_text())
            for other in ("w2", "ray"):
                rec = json.loads((tmp_path / other / "rounds" / label / f"0-{r}.json")
                                 .read_text())
                assert _strip_timing(one) == _strip_timing(rec)
    rounds_csv = [(row["model"], row["round"])
                  for row in csv.DictReader((tmp_path / "w2" / "rounds.csv").open())]
    assert rounds_csv == [("vgiga", "0"), ("giga-v1", "0")]
    table = (tmp_path / "w2" / "table.md").read_text().splitlines()
    assert [line.split("|")[1].strip() for line in table[2:]] == ["vgiga", "giga-v1"]


def test_cli_over_grpc_prints_the_summary(live_server, tmp_path):
    out = tmp_path / "cli"
    proc = subprocess.run(
        [sys.executable, "-m", "vgiga_cli", "evaluate", "--server", live_server.grpc, "--grpc",
         "--model", "giga", "--rounds", "1", "--seeds", "3", "--out", str(out),
         "--num-samples", "2", "--max-grasps", "8", "--no-progress", "--figure-steps", "0"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "\ngiga: GSR " in "\n" + proc.stdout
    assert json.loads((out / "config.json").read_text())["transport"] == "grpc"
    assert (out / "rounds" / "giga" / "3-0.json").exists()


def test_cli_split_validation_runs_the_validation_objects(live_server, tmp_path):
    out = tmp_path / "val"
    proc = subprocess.run(
        [sys.executable, "-m", "vgiga_cli", "evaluate", "--server", live_server.url,
         "--model", "giga", "--scene", "packed", "--split", "validation", "--rounds", "1",
         "--seeds", str(VALIDATION_SEEDS[0]), "--out", str(out), "--num-samples", "2",
         "--max-grasps", "8", "--no-progress", "--figure-steps", "0"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())["giga"]
    assert summary["object_set"] == "household/packed/validation"
    assert summary["seeds"] == [VALIDATION_SEEDS[0]]
    rec = json.loads((out / "rounds" / "giga" / f"{VALIDATION_SEEDS[0]}-0.json").read_text())
    validation = {f"household/{i.name}" for i in household.items("validation", packed=True)}
    assert rec["scene"]["objects"]
    assert {o["name"] for o in rec["scene"]["objects"]} <= validation


def test_split_selection_reserves_seeds() -> None:
    assert split_selection(None, None, None) == (None, list(DEVELOPMENT_SEEDS))
    assert split_selection("validation", None, None) == ("household/validation",
                                                         list(VALIDATION_SEEDS))
    assert split_selection("test", None, None) == ("household/test", list(TEST_SEEDS))
    assert split_selection("test", "blocks", [7]) == ("blocks", [7])
    assert not set(VALIDATION_SEEDS) & set(TEST_SEEDS)
    assert not set(DEVELOPMENT_SEEDS) & (set(VALIDATION_SEEDS) | set(TEST_SEEDS))
    with pytest.raises(ValueError, match="--split must be one of test, validation"):
        split_selection("train", None, None)


def recorded(config: dict) -> dict:
    """config.json as a run writes it: the object set by the name it resolves to."""
    cfg = evaluate.EvalConfig.from_dict(config)
    cfg.object_set = evaluate.check_scenes(cfg)
    return cfg.to_dict()


def test_unknown_model_and_changed_protocol_are_refused(live_server, tmp_path):
    with pytest.raises(evaluate.EvaluationError, match="no model 'nope'; it serves: giga, vgiga"):
        evaluate.run_evaluation(eval_config(live_server.url, tmp_path / "a", models=["nope"]))
    with pytest.raises(evaluate.EvaluationError, match="has no version 7"):
        evaluate.run_evaluation(eval_config(live_server.url, tmp_path / "a", models=["giga:7"]))
    out = tmp_path / "b"
    (out).mkdir()
    (out / "config.json").write_text(json.dumps(recorded(eval_config(live_server.url, out))))
    with pytest.raises(evaluate.EvaluationError, match="noise: was 'dex', now 'none'"):
        evaluate.run_evaluation(eval_config(live_server.url, out, noise="none"))
    with pytest.raises(evaluate.EvaluationError, match="unknown object set 'nope'"):
        evaluate.run_evaluation(eval_config(live_server.url, tmp_path / "c", object_set="nope"))
    with pytest.raises(ValueError, match="unknown depth noise 'foo'; choose one of none, dex"):
        evaluate.EvalConfig.from_dict(eval_config(live_server.url, tmp_path, noise="foo"))
    with pytest.raises(ValueError, match="unknown EvalConfig keys \\['roundz'\\]"):
        evaluate.EvalConfig.from_dict({"server": "x", "out": "y", "roundz": 3})
    with pytest.raises(ValueError, match="seeds must be >= 0"):
        evaluate.EvalConfig.from_dict(eval_config(live_server.url, tmp_path, seeds=[-1]))
    # a rerun may add seeds, rounds and models, not leave some out (its report would drop
    # the rounds already run)
    for change, says in (({"seeds": [1]}, "seeds [0]"), ({"models": ["giga"]}, "models")):
        with pytest.raises(evaluate.EvaluationError, match=re.escape(f"leaves out {says}")):
            evaluate.run_evaluation(eval_config(live_server.url, out, **change))
    (out / "config.json").write_text(json.dumps(recorded(
        eval_config(live_server.url, out, rounds=3))))
    with pytest.raises(evaluate.EvaluationError, match=re.escape("leaves out rounds 1..2")):
        evaluate.run_evaluation(eval_config(live_server.url, out))


def test_options_the_server_refuses_stop_the_run_before_any_scene(live_server, tmp_path):
    """The server is the judge of detect options; asked first, it saves minutes of
    ground truth (diversity) or a failed first round (evaluate)."""
    t0 = time.monotonic()
    cfg = {"server": live_server.url, "out": str(tmp_path / "d"), "models": ["vgiga", "giga"],
           "scenes": 1, "gt_points": 6, "num_samples": 1000, "progress": False}
    with pytest.raises(evaluate.EvaluationError,
                       match=r"refuses the detect options \(num_samples 1000, max_grasps 64.*"
                             r"for vgiga: num_samples: .*1000"):
        diversity.run_diversity(cfg)
    with pytest.raises(evaluate.EvaluationError, match=r"temperature 9\.0\) for vgiga: "
                                                        r"temperature: "):
        diversity.run_diversity(dict(cfg, num_samples=None, temperatures=[0.0, 9.0]))
    assert not list((tmp_path / "d").glob("gt/*"))
    with pytest.raises(evaluate.EvaluationError, match="for giga: max_grasps: "):
        evaluate.run_evaluation(eval_config(live_server.url, tmp_path / "e", models=["giga"],
                                            max_grasps=5000))
    assert not (tmp_path / "e" / "config.json").exists()
    assert time.monotonic() - t0 < 60


def test_cli_errors_are_one_line_before_any_round(live_server, tmp_path):
    (tmp_path / "afile").write_text("x")
    cases = [
        (["--server", "ftp://x:1"], 2, "unknown scheme 'ftp'"),
        (["--server", "http://127.0.0.1:1", "--retry-budget", "0.5"], 1, "error:"),
        (["--server", live_server.url, "--out", str(tmp_path / "afile")], 2,
         "is a file, not a folder"),
        (["--server", live_server.url, "--merge", str(tmp_path / "nodir")], 2,
         "--merge: no summary.json"),
        (["--server", live_server.url, "--seeds", "-1"], 2, "seeds must be >= 0"),
    ]
    for args, code, says in cases:
        argv = [sys.executable, "-m", "vgiga_cli", "evaluate", "--rounds", "1", "--seeds", "0",
                "--out", str(tmp_path / "o"), "--no-progress", "--figure-steps", "0", *args]
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
        assert proc.returncode == code, (args, proc.stderr)
        assert says in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "o" / "rounds").exists()
    # `vgiga demo` checks the same before it starts a server
    for args, says in ((["--rounds", "0"], "rounds must be >= 1"),
                       (["--out", str(tmp_path / "afile")], "is a file, not a folder")):
        proc = subprocess.run([sys.executable, "-m", "vgiga_cli", "demo", *args],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and says in proc.stderr, proc.stderr
        assert "[demo] starting the server" not in proc.stdout


def test_resume_refuses_rounds_answered_by_another_version(live_server, tmp_path):
    out = tmp_path / "run"
    evaluate.run_evaluation(eval_config(live_server.url, out))
    done = out / "rounds" / "vgiga" / "0-0.json"
    rec = json.loads(done.read_text())
    assert {q["model_version"] for q in rec["requests"]} == {1}
    # as if the round had been answered before version 1 replaced a version 0
    for q in rec["requests"]:
        q["model_version"] = 0
    done.write_text(json.dumps(rec))
    with pytest.raises(evaluate.EvaluationError,
                       match="answered by version 0, but the server now answers with "
                             "version 1; use another --out, or pin"):
        evaluate.run_evaluation(eval_config(live_server.url, out))
    # the same version number, other weights (a version replaced in place): the digest
    # the round recorded, in the fields the evaluation itself writes
    for q in rec["requests"]:
        assert len(q["model_digest"]) == 64
        q["model_version"], q["model_digest"] = 1, "f" * 64
    done.write_text(json.dumps(rec))
    with pytest.raises(evaluate.EvaluationError, match="answered by other weights "
                                                        "\\(digest ffffffffffff, now"):
        evaluate.run_evaluation(eval_config(live_server.url, out))
    # a round written before requests recorded digests: its steps have them
    for q in rec["requests"]:
        del q["model_digest"]
    assert rec["steps"], "the round executed no grasp"
    for st in rec["steps"]:
        st["model_digest"] = "f" * 64
    done.write_text(json.dumps(rec))
    with pytest.raises(evaluate.EvaluationError, match="answered by other weights "
                                                        "\\(digest ffffffffffff, now"):
        evaluate.run_evaluation(eval_config(live_server.url, out))


def test_tiny_diversity_run_writes_metrics_and_plots(live_server, tmp_path):
    cfg = {"server": live_server.url, "out": str(tmp_path), "models": ["vgiga", "giga"],
           "scenes": 1, "gt_points": 6, "max_grasps": 6, "top_k": 3, "num_samples": 3,
           "min_quality": 0.0, "temperatures": [0.0, 1.0], "progress": False}
    result = diversity.run_diversity(cfg)
    assert len(result["scenes"]) == 1 and result["scenes"][0]["gt_points"] == 6
    gt = np.load(next((tmp_path / "gt").glob("*.npz")))
    assert gt["positions"].shape[0] == result["gt_total"] == result["scenes"][0]["gt"]
    for label in ("vgiga", "giga"):
        m = result["models"][label]
        assert 0.0 <= m["coverage"] <= 1.0 and 0.0 <= m["precision"] <= 1.0
        assert m["returned"] <= 6 and m["distinct"] <= m["returned"]
        assert len(m["curve"]["k"]) == m["returned"]
        assert [p["temperature"] for p in result["sweep"][label]] == [0.0, 1.0]
    # The deterministic model returns one grasp per centre, so it has no spread.
    assert result["models"]["giga"]["spread_deg"] == 0.0
    report = (tmp_path / "report.md").read_text()
    assert "## Diversity" in report and "![trade-off](tradeoff.png)" in report
    assert (tmp_path / "success_coverage.png").stat().st_size > 1000
    # a rerun with one model, measured the same way, keeps the other model's results
    again = diversity.run_diversity(dict(cfg, models=["giga"]))
    assert set(again["models"]) == {"vgiga", "giga"} and set(again["sweep"]) == {"vgiga", "giga"}
    assert again["models"]["vgiga"] == result["models"]["vgiga"]
    on_disk = json.loads((tmp_path / "diversity.json").read_text())
    assert set(on_disk["models"]) == {"vgiga", "giga"}
    # ... and one measured another way is refused before it measures anything
    with pytest.raises(evaluate.EvaluationError, match="gt_points: was 6, now 7"):
        diversity.run_diversity(dict(cfg, gt_points=7))
    with pytest.raises(ValueError, match="scene_seed must be >= 0"):
        diversity.DiversityConfig.from_dict(dict(cfg, scene_seed=-1))


def test_a_dead_worker_is_replaced_and_its_round_retried(live_server, tmp_path, capfd):
    """The executor's retry rule: a killed worker is replaced, the round it was playing
    runs again on the new one, and the run finishes with every round."""
    out = tmp_path / "run"
    cfg = eval_config(live_server.url, out, rounds=3, workers=2, figure_steps=0)
    thread, result = run_in_thread(cfg)
    first = out / "rounds" / "vgiga"
    end = time.monotonic() + 120
    while not (first.exists() and any(first.glob("*.json"))):
        assert thread.is_alive() and time.monotonic() < end
        time.sleep(0.02)
    workers = multiprocessing.active_children()
    assert workers, "no worker process to kill"
    os.kill(workers[0].pid, signal.SIGKILL)
    thread.join(240)
    assert not thread.is_alive()
    assert "error" not in result, result
    assert result["summary"]["vgiga"]["rounds"] == 3
    assert sorted(p.name for p in first.glob("*.json")) == ["0-0.json", "0-1.json", "0-2.json"]
    assert not (out / "failures.jsonl").exists()
    assert f"worker pid {workers[0].pid} died" in capfd.readouterr().err
