"""benchmarks/bench_detect_phases.py summarises only the runs of its own setup."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_summary_leaves_out_runs_of_another_model_in_a_shared_log(tmp_path: Path) -> None:
    log = tmp_path / "phases.jsonl"
    # a run of another model (it has no rows: counting it would fail the summary)
    log.write_text(json.dumps({"model": "other/1", "threads": 2, "peak_gflops": 1.0,
                               "rows": []}) + "\n")
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_detect_phases.py"), "--model",
         str(ROOT / "models" / "vgiga-cvae" / "5"), "--minutes", "0", "--every", "0",
         "--repeats", "1", "--threads", "1", "--log", str(log)],
        capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "1 runs in" in res.stdout and "left out" in res.stdout
    assert "vgiga-cvae/5, 1 threads: 1 runs: factored n = 10 p50" in res.stdout
    assert "same grasps in every run: True" in res.stdout
    assert len(log.read_text().splitlines()) == 2  # the new run is appended, nothing lost


def test_two_models_run_in_each_cycle_and_compare(tmp_path: Path) -> None:
    log = tmp_path / "phases.jsonl"
    fast, giga = (str(ROOT / "models" / m) for m in ("vgiga-cvae/5", "giga/4"))
    cmd = [sys.executable, str(ROOT / "benchmarks" / "bench_detect_phases.py"), "--model",
           fast, "--model", giga, "--minutes", "0", "--every", "0", "--repeats", "1",
           "--threads", "1", "--log", str(log)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    runs = [json.loads(line) for line in log.read_text().splitlines()]
    assert [r["model"] for r in runs] == ["vgiga-cvae/5", "giga/4"]
    assert "vgiga-cvae/5, 1 threads: 1 runs" in res.stdout
    assert "giga/4, 1 threads: 1 runs" in res.stdout
    assert "giga/4 / vgiga-cvae/5, factored p50 in the same cycle, 1 cycles" in res.stdout
    res = subprocess.run([*cmd[:4], "--model", fast, *cmd[6:]], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert res.returncode == 2 and "each model version once" in res.stderr
