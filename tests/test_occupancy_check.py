"""scripts/occupancy_check.py: the metrics against brute force, and a run on real files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scripts_loader import load_script

from vgiga.checkpoint import save_random_checkpoint
from vgiga.dataset import read_dataset
from vgiga.synthetic import write_dataset

pytestmark = pytest.mark.quick

occ = load_script("occupancy_check")


def test_metrics_equal_brute_force() -> None:
    rng = np.random.default_rng(0)
    labels = rng.random(400) < 0.1
    logits = np.round(rng.normal(size=400) + 2.0 * labels - 2.0, 1)  # ties on purpose
    r = occ.occupancy_metrics(logits, labels)
    pos, neg = logits[labels], logits[~labels]
    auc = np.mean([(p > n) + 0.5 * (p == n) for p in pos for n in neg])
    assert math.isclose(r["auc"], auc, rel_tol=1e-12)
    pred = logits > 0
    assert r["recall"] == (pred & labels).sum() / labels.sum()
    assert r["precision"] == (pred & labels).sum() / pred.sum()
    ious = [((logits >= t) & labels).sum() / ((logits >= t) | labels).sum()
            for t in np.unique(logits)]
    assert math.isclose(r["best_iou"], max(ious), rel_tol=1e-12)
    assert r["bce"] > 0.0 and r["bce_constant"] > 0.0


def test_report_on_a_dataset(tmp_path) -> None:
    ds = write_dataset(tmp_path / "ds", scenes=2, seed=1, grasps_per_scene=4, occ_points=500)
    model = save_random_checkpoint(tmp_path / "models" / "vgiga" / "1", "vgiga", seed=0)
    out = tmp_path / "occ.json"
    assert occ.main([str(ds), "--model", str(model), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    r = report["models"]["vgiga/1"]
    labels = np.concatenate(read_dataset(ds).occ_labels)
    assert report["scenes"] == 2 and r["points"] == labels.size == 1000
    assert math.isclose(r["occupied_fraction"], labels.mean())
    # no fitted level: "at level" is the 0.5 figures
    assert r["at_level"]["logit"] == 0.0 and r["at_level"]["iou"] == r["iou"]
