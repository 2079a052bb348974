"""Report pieces on hand-made inputs: Table I layout, glyph projection, report files."""

import json

import numpy as np
import pytest

from vgiga_sim import report


def _summary(gsr: list[float], dr: list[float]) -> dict:
    return {"gsr": {"mean": float(np.mean(gsr)), "std": float(np.std(gsr)), "val": gsr},
            "dr": {"mean": float(np.mean(dr)), "std": float(np.std(dr)), "val": dr}}


@pytest.mark.quick
def test_table_one_has_the_papers_layout():
    table = report.table_one({
        "packed": {"giga": _summary([80.0, 78.0], [79.0, 77.0])},
        "pile": {"giga": _summary([70.0, 66.0], [50.0, 48.0]),
                 "vgiga": _summary([63.0, 63.0], [51.0, 49.0])},
    })
    lines = table.strip().splitlines()
    assert lines[0] == "| Method | Pile GSR (%) | Pile DR (%) | Packed GSR (%) | Packed DR (%) |"
    assert lines[2] == "| giga | 68.00 ± 2.00 | 49.00 ± 1.00 | 79.00 ± 1.00 | 78.00 ± 1.00 |"
    assert lines[3] == "| vgiga | 63.00 ± 0.00 | 50.00 ± 1.00 | – | – |"


@pytest.mark.quick
def test_projection_matches_the_pinhole_model():
    K = np.array([[540.0, 0, 320.0], [0, 540.0, 240.0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.0]  # world origin 1 m in front of the camera
    uv = report.project(np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 0.0], [0, 0, -2.0]]), K, T)
    np.testing.assert_allclose(uv[0], [320.0, 240.0])
    np.testing.assert_allclose(uv[1], [320.0 + 54.0, 240.0 - 108.0])
    assert np.isnan(uv[2]).all()  # behind the camera


@pytest.mark.quick
def test_gripper_glyph_puts_fingers_at_half_width_along_y():
    segs = report.gripper_segments([0.1, 0.1, 0.1], [0, 0, 0, 1], 0.06)
    np.testing.assert_allclose(segs[0], [[0.1, 0.07, 0.1], [0.1, 0.07, 0.15]])
    np.testing.assert_allclose(segs[1], [[0.1, 0.13, 0.1], [0.1, 0.13, 0.15]])


def test_write_report_from_a_summary_and_a_snapshot(tmp_path):
    summary = {"giga": {**_summary([50.0, 60.0], [40.0, 45.0]), "seeds": [0, 1],
                        "per_seed": {"0": {"rounds": 1, "attempts": 2, "successes": 1,
                                           "objects": 5},
                                     "1": {"rounds": 1, "attempts": 5, "successes": 3,
                                           "objects": 5}},
                        "missing_rounds": 0, "versions": [1], "latency_ms_mean": 12.0,
                        "round_seconds_mean": 1.5,
                        "end_reasons": {"consecutive_failures": 2}}}
    cfg = {"scene": "pile", "noise": "dex", "rounds": 1, "seeds": [0, 1], "num_objects": 5,
           "max_consecutive_failures": 2, "server": "http://x", "transport": "rest"}
    summary["giga"].update(scene="pile", object_set="pile/test")
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    fig = tmp_path / "figures" / "giga"
    fig.mkdir(parents=True)
    K = np.array([[540.0, 0, 320.0], [0, 540.0, 240.0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [-0.15, -0.15, 0.6]
    np.savez(fig / "0-0-0.npz", rgb=np.zeros((480, 640, 3), np.uint8), K=K, extrinsic=T,
             positions=np.array([[0.15, 0.15, 0.1]]), quats=np.array([[0, 0, 0, 1.0]]),
             widths=np.array([0.08]), qualities=np.array([0.9]), chosen=0,
             outcome=np.array("success"), seed=0, round=0, step=0)
    path = report.write_report(tmp_path)
    text = path.read_text()
    assert "| giga | 55.00 ± 5.00 | 42.50 ± 2.50 |" in text
    assert "| giga | 1 | 60.00 | 45.00 | 1 | 5 | 3 | 5 |" in text
    for png in ("per_seed.png", "grasps.png"):
        assert (tmp_path / png).stat().st_size > 1000
        assert f"]({png})" in text



@pytest.mark.quick
def test_merged_table_holds_both_scene_kinds(tmp_path):
    for scene, gsr in (("pile", 60.0), ("packed", 80.0)):
        (tmp_path / scene).mkdir()
        (tmp_path / scene / "summary.json").write_text(json.dumps(
            {"vgiga": {**_summary([gsr], [gsr - 10]), "scene": scene}}))
    report.write_table(tmp_path / "pile", merge=[tmp_path / "packed"])
    lines = (tmp_path / "pile" / "table.md").read_text().splitlines()
    assert lines[0].startswith("| Method | Pile GSR (%) | Pile DR (%) | Packed GSR (%)")
    assert lines[2] == "| vgiga | 60.00 ± 0.00 | 50.00 ± 0.00 | 80.00 ± 0.00 | 70.00 ± 0.00 |"
