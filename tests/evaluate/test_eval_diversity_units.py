"""Diversity aggregation on hand-made per-scene results (no server, no simulator)."""

import numpy as np
import pytest

from vgiga_sim import diversity
from vgiga_sim.diversity import DiversityConfig, GroundTruth

pytestmark = pytest.mark.quick


def test_coverage_is_averaged_only_over_scenes_with_ground_truth():
    scenes = [
        {"gt": 0, "returned": 4, "coverage": 0.0, "precision": 0.5, "distinct": 2,
         "spread_deg": 10.0, "curve": {"k": [1, 2], "coverage": [0.0, 0.0],
                                       "success": [1.0, 0.5]}},
        {"gt": 5, "returned": 2, "coverage": 0.4, "precision": 1.0, "distinct": 1,
         "spread_deg": 0.0, "curve": {"k": [1, 2, 3], "coverage": [0.2, 0.4, 0.4],
                                      "success": [1.0, 1.0, 2 / 3]}},
    ]
    agg = diversity._aggregate(scenes)
    assert agg["coverage"] == pytest.approx(0.4) and agg["coverage_scenes"] == 1
    assert agg["precision"] == pytest.approx(0.75) and agg["distinct"] == pytest.approx(1.5)
    assert agg["curve"]["coverage"] == pytest.approx([0.2, 0.4, 0.4])


def test_mean_curve_uses_the_scenes_that_reach_each_k():
    curve = diversity._mean_curve([
        {"k": [1], "coverage": [0.5], "success": [1.0]},
        {"k": [1, 2], "coverage": [0.1, 0.3], "success": [0.0, 0.5]},
    ])
    assert curve["k"] == [1, 2]
    assert curve["coverage"] == pytest.approx([0.3, 0.3])
    assert curve["success"] == pytest.approx([0.5, 0.5])


def test_measure_counts_top_k_precision_and_nms():
    cfg = DiversityConfig(server="x", out="y", top_k=2)
    q = np.array([[0.0, 0.0, 0.0, 1.0]] * 3)
    gt = GroundTruth(np.array([[0.1, 0.1, 0.1]]), q[:1], 10)
    g = {"positions": np.array([[0.1, 0.1, 0.1], [0.1, 0.1, 0.105], [0.2, 0.2, 0.1]]),
         "quats": q, "quality": np.array([0.9, 0.8, 0.7]),
         "centres": np.array([[1, 1, 1], [1, 1, 1], [5, 5, 5]])}
    m = diversity.measure(cfg, gt, g, np.array([True, False, True]), with_curve=True)
    assert m["precision"] == pytest.approx(0.5)  # top 2: one success
    assert m["distinct"] == 2 and m["coverage"] == 1.0 and m["gt"] == 1
    assert m["curve"]["success"] == pytest.approx([1.0, 0.5, 2 / 3])


def test_bad_diversity_config_is_refused():
    with pytest.raises(ValueError, match="top_k must be >= 1"):
        DiversityConfig(server="x", out="y", top_k=0)
    with pytest.raises(ValueError, match="temperatures must be >= 0"):
        DiversityConfig(server="x", out="y", temperatures=[-1.0])
    with pytest.raises(ValueError, match="unknown DiversityConfig keys"):
        DiversityConfig.from_dict({"server": "x", "out": "y", "scenez": 2})


def test_detect_seed_zero_keeps_the_published_seeds_and_others_move_them():
    from vgiga_sim.evaluate import derive_seed

    base = DiversityConfig(server="x", out="y")
    assert diversity.detect_seed(base, 1234, 2) == derive_seed(1234, 2, 13)
    moved = DiversityConfig(server="x", out="y", detect_seed=3)
    seeds = {diversity.detect_seed(DiversityConfig(server="x", out="y", detect_seed=k), 1234, 2)
             for k in range(5)}
    assert len(seeds) == 5
    assert diversity.detect_seed(moved, 1234, 2) == derive_seed(1234, 2, 13) + 3 * 7919
    with pytest.raises(ValueError, match="detect_seed"):
        DiversityConfig(server="x", out="y", detect_seed=-1)
