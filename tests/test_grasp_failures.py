"""scripts/grasp_failures.py: outcome counts, the quality AUC and the grasp geometry of an
evaluation's grasps.jsonl, checked on a hand-made file with known answers."""

from __future__ import annotations

import json
import math

import pytest
from scripts_loader import load_script

pytestmark = pytest.mark.quick


def _module():
    return load_script("grasp_failures")


TOP_DOWN = [1.0, 0.0, 0.0, 0.0]  # 180 deg about x: the grasp's +z points straight down
SIDE = [0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)]  # 90 deg about y: +z along +x


def _row(model, success, quality, z, orientation=TOP_DOWN):
    return {"model": model, "success": success, "quality": quality,
            "outcome": "success" if success else "slipped_or_empty",
            "position": [0.15, 0.15, z], "orientation": orientation}


def test_approach_angle():
    mod = _module()
    assert mod.approach_angle_deg(TOP_DOWN) == pytest.approx(0.0, abs=1e-9)
    assert mod.approach_angle_deg(SIDE) == pytest.approx(90.0)
    assert mod.approach_angle_deg([0.0, 0.0, 0.0, 1.0]) == pytest.approx(180.0)


def test_auc_known_cases():
    mod = _module()
    assert mod.auc([0.9, 0.8], [0.1, 0.2]) == 1.0
    assert mod.auc([0.1], [0.9]) == 0.0
    assert mod.auc([0.5, 0.5], [0.5]) == 0.5
    assert mod.auc([], [0.3]) is None


def test_summary_of_a_run(tmp_path, capsys):
    run = tmp_path / "eval-packed"
    run.mkdir()
    rows = [_row("a", True, 0.9, 0.12), _row("a", True, 0.8, 0.12),
            _row("a", False, 0.7, 0.14, SIDE), _row("b", False, 0.6, 0.10)]
    (run / "grasps.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "failures.json"
    assert _module().main([str(run), "--json", str(out)]) == 0
    summary = json.loads(out.read_text())["eval-packed"]
    a = summary["a"]
    assert a["executed"] == 3 and a["success_rate"] == pytest.approx(2 / 3)
    assert a["outcomes"] == {"success": 2, "slipped_or_empty": 1}
    assert a["quality_auc"] == 1.0  # both successes scored above the failure
    assert a["height_cm_median_success"] == pytest.approx(7.0)
    assert a["approach_deg_median_failure"] == pytest.approx(90.0)
    assert summary["b"]["quality_auc"] is None  # no success to rank
    assert "| eval-packed | a | 3 |" in capsys.readouterr().out


def test_missing_file_is_a_clear_error(tmp_path, capsys):
    assert _module().main([str(tmp_path)]) == 2
    assert "grasps.jsonl does not exist" in capsys.readouterr().err
