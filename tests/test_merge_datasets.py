"""scripts/merge_datasets.py: counts add up, scene ids stay apart, selections merge, and
the manifest holds no path of this machine (it is committed and ships in model cards)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from vgiga.dataset import read_dataset
from vgiga.synthetic import write_dataset

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "merge_datasets.py"


def _merge_module():
    spec = importlib.util.spec_from_file_location("merge_datasets", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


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
