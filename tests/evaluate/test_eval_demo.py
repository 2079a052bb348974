"""The README's main job, `vgiga demo`, end to end on the shipped models: it starts the
server, evaluates the default model's latest version through the API and stops it; with
`--objects`, `--view` and `--input` it runs that protocol in a folder of its own. Its
report says which cameras it used and tallies the attempts per object aimed at."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from vgiga_sim.demo import SHIPPED_MODELS as REPO_MODELS

pytestmark = pytest.mark.slow


def test_demo_on_blocks_from_a_random_view(tmp_path: Path) -> None:
    default = (REPO_MODELS / "default").read_text().strip()
    latest = max(int(p.name) for p in (REPO_MODELS / default).iterdir() if p.name.isdigit())
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "vgiga_cli", "demo", "--scenes", "pile",
                           "--rounds", "1", "--seeds", "0", "--workers", "1", "--objects",
                           "blocks", "--view", "random", "--quiet", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert f"default model: {default} (version {latest})" in proc.stdout
    run = out / f"{default}-v{latest}" / "pile-blocks-random"
    config = json.loads((run / "config.json").read_text())
    assert (config["object_set"], config["view"], config["input"]) == ("pile/test", "random",
                                                                     "tsdf")
    summary = json.loads((out / f"{default}-v{latest}" / "demo_summary.json").read_text())
    row = next(iter(summary["pile"].values()))
    assert row["object_set"] == "pile/test" and row["rounds"] == 1
    assert row["versions"] == [latest] and row["attempts"] >= 1
    assert row["gsr"]["mean"] == pytest.approx(100.0 * row["successes"] / row["attempts"])
    # every attempt is put down to the object it was aimed at, and a success lifted one
    aimed = row["per_object"]
    assert sum(t["attempts"] for t in aimed.values()) == row["attempts"]
    assert sum(t["successes"] for t in aimed.values()) == row["successes"]
    in_set = {o["name"] for o in json.loads(next((run / "rounds").rglob("*.json")).read_text())
              ["scene"]["objects"]}
    steps = [json.loads(line) for line in (run / "grasps.jsonl").read_text().splitlines()]
    assert {s["target"] for s in steps} <= in_set | {None}
    assert all(s["lifted"] in in_set for s in steps if s["success"])
    report = (run / "report.md").read_text()
    assert "view `random`, input `tsdf`" in report and "## Per object" in report
    assert f"pile: report {run / 'report.md'}" in proc.stdout
