"""scripts/merge_datasets.py: counts add up, scene ids stay apart, selections merge, and
the manifest holds no path of this machine (it is committed and ships in model cards)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from scripts_loader import load_script

from vgiga.dataset import read_dataset
from vgiga.synthetic import write_dataset

pytestmark = pytest.mark.quick


def _merge_module():
    return load_script("merge_datasets")


def test_merge_sums_counts_and_records_relative_sources(tmp_path):
    data = tmp_path / "data"
    a = write_dataset(data / "a", scenes=2, seed=1, grasps_per_scene=8, occ_points=500)
    b = write_dataset(data / "b", scenes=3, seed=1, grasps_per_scene=8, occ_points=500)
    m = _merge_module().merge({"a": a, "b": b}, data / "mixed")
    assert m["scenes"] == 5 and m["grasp_points"] == 40
    merged = read_dataset(data / "mixed")
    assert len(merged.scene_ids) == 5 and len(set(merged.scene_ids)) == 5
    assert {tag: src["path"] for tag, src in m["merged_from"].items()} == {"a": "a", "b": "b"}
    assert m["command"] == "python scripts/merge_datasets.py --out mixed a=a b=b"
    assert str(tmp_path) not in json.dumps(m)


def test_balanced_sources_merge_into_a_selection_training_trusts(tmp_path):
    """The documented merge-then-train path: no 'stale selection' warning, and the
    selection is the union of the sources' selections."""
    import warnings

    from vgiga_sim.datagen_clean import select

    data = tmp_path / "data"
    a = write_dataset(data / "a", scenes=2, seed=1, grasps_per_scene=8, occ_points=500)
    b = write_dataset(data / "b", scenes=3, seed=2, grasps_per_scene=8, occ_points=500)
    counts = [select(a)["balanced"], select(b)["balanced"]]
    m = _merge_module().merge({"a": a, "b": b}, data / "mixed")
    assert m["balanced"] and m["splits"]["scenes"] == 5
    assert m["splits"]["balanced"]["grasp_points"] == sum(c["grasp_points"] for c in counts)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        chosen = read_dataset(data / "mixed", selection="balanced")
    assert len(chosen.label) == m["splits"]["balanced"]["grasp_points"]


def test_refused_merges_write_nothing(tmp_path):
    mod = _merge_module()
    data = tmp_path / "data"
    a = write_dataset(data / "a", scenes=2, seed=1, grasps_per_scene=8, occ_points=500)
    b = write_dataset(data / "b", scenes=1, seed=1, grasps_per_scene=8, occ_points=500)
    (data / "full").mkdir()
    (data / "full" / "x").write_text("x")
    (data / "afile").write_text("x")
    cases = [
        ({"a": a, "b": b}, data / "full", "is not empty"),
        ({"a": a, "b": b}, data / "afile", "is a file"),
        ({"a": a, "b": b}, data / "afile" / "m", "is a file"),
        ({"a": a, "bb": data / "a"}, data / "m", "the same dataset as a="),
        ({"a": a, "b": b}, data / "a" / "m", "may not be --out, inside it or around it"),
        ({"a": a, "b": b}, a, "is not empty"),
        ({"a/b": a}, data / "m", "tag 'a/b'"),
    ]
    for sources, out, says in cases:
        with pytest.raises(mod.MergeError, match=re.escape(says)):
            mod.merge(sources, out)
    assert not (data / "m").exists() and [p.name for p in (data / "full").iterdir()] == ["x"]
    assert not list(data.glob(".*merge-*"))
    (b / "scenes" / next(p.name for p in (b / "scenes").glob("*.npz"))).unlink()
    with pytest.raises(mod.MergeError, match="counts 1 scenes but scenes/ holds 0"):
        mod.merge({"a": a, "b": b}, data / "m")


def test_cli_refuses_a_repeated_tag(tmp_path):
    data = tmp_path / "data"
    a = write_dataset(data / "a", scenes=1, seed=1, grasps_per_scene=8, occ_points=500)
    script = Path(__file__).resolve().parents[1] / "scripts" / "merge_datasets.py"
    r = subprocess.run([sys.executable, str(script), "--out", str(data / "m"), f"x={a}",
                        f"x={a}"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "tag 'x' is given twice" in r.stderr
    r = subprocess.run([sys.executable, str(script), "--out", str(a), f"x={a}"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr
