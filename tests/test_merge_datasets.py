"""scripts/merge_datasets.py: counts add up, scene ids stay apart, selections merge, and
the manifest holds no path of this machine (it is committed and ships in model cards)."""

from __future__ import annotations

import json

from scripts_loader import load_script

from vgiga.dataset import read_dataset
from vgiga.synthetic import write_dataset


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
