"""The benchmark arithmetic on hand-made cases: GSR/DR, flip-symmetric coverage, pose NMS."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgiga_sim import metrics
from vgiga_sim.metrics import RoundTally

pytestmark = pytest.mark.quick


def _q(*euler_deg: float, seq: str = "xyz") -> np.ndarray:
    return Rotation.from_euler(seq, euler_deg, degrees=True).as_quat()


def test_gsr_and_dr_are_pooled_over_rounds():
    rounds = [RoundTally(objects=5, attempts=4, successes=3),
              RoundTally(objects=4, attempts=2, successes=0),
              RoundTally(objects=5, attempts=0, successes=0)]  # ended before any attempt
    assert metrics.grasp_success_rate(rounds) == pytest.approx(100 * 3 / 6)
    # DR's denominator keeps the round that had no attempt (GIGA's definition).
    assert metrics.declutter_rate(rounds) == pytest.approx(100 * 3 / 14)


def test_gsr_zero_attempt_guard_and_bad_tallies():
    assert metrics.grasp_success_rate([RoundTally(5, 0, 0)]) == 0.0
    assert metrics.declutter_rate([]) == 0.0
    with pytest.raises(ValueError, match="more successes than attempts"):
        RoundTally(objects=5, attempts=1, successes=2)
    with pytest.raises(ValueError, match="more successes than objects"):
        RoundTally(objects=1, attempts=3, successes=2)


def test_seed_summary_uses_population_std():
    per_seed = {1: [RoundTally(5, 5, 5)], 0: [RoundTally(5, 4, 2)]}
    s = metrics.seed_summary(per_seed)
    assert s["seeds"] == [0, 1]
    assert s["gsr"]["val"] == pytest.approx([50.0, 100.0])
    assert s["gsr"]["mean"] == pytest.approx(75.0)
    assert s["gsr"]["std"] == pytest.approx(25.0)  # ddof=0; ddof=1 would give 35.36
    assert s["dr"]["val"] == pytest.approx([40.0, 100.0])
    assert (s["rounds"], s["attempts"], s["successes"], s["objects"]) == (2, 9, 7, 10)


def test_consecutive_failure_rule_needs_two_in_a_row():
    rule = metrics.ConsecutiveFailures(2)
    for outcome in (False, True, False):
        rule.record(outcome)
        assert not rule.exhausted
    rule.record(False)
    assert rule.exhausted


def test_rotation_distance_treats_the_flip_as_the_same_grasp():
    base = _q(10, 20, 30)
    flip = (Rotation.from_quat(base) * Rotation.from_euler("z", 180, degrees=True)).as_quat()
    assert metrics.rotation_distance(base, flip)[0, 0] == pytest.approx(0.0, abs=1e-6)
    # A 90-degree yaw is the farthest a yaw can be from the grasp or its flip.
    yaw90 = (Rotation.from_quat(base) * Rotation.from_euler("z", 90, degrees=True)).as_quat()
    assert np.rad2deg(metrics.rotation_distance(base, yaw90)[0, 0]) == pytest.approx(90.0)
    # A flip about another axis is a different grasp (approach reversed).
    xflip = (Rotation.from_quat(base) * Rotation.from_euler("x", 180, degrees=True)).as_quat()
    assert np.rad2deg(metrics.rotation_distance(base, xflip)[0, 0]) == pytest.approx(180.0)
    # q and -q are the same rotation.
    assert metrics.rotation_distance(base, -base)[0, 0] == pytest.approx(0.0, abs=1e-6)


def test_coverage_counts_flipped_and_rejects_far_or_rotated():
    gt_pos = np.array([[0.1, 0.1, 0.1], [0.2, 0.1, 0.1], [0.1, 0.2, 0.1], [0.2, 0.2, 0.1]])
    gt_quat = np.array([_q(0, 0, 0)] * 4)
    pred_pos = np.array([
        [0.1, 0.1, 0.115],   # 1.5 cm off, flipped -> covers gt 0
        [0.2, 0.1, 0.125],   # 2.5 cm off -> too far for gt 1
        [0.1, 0.2, 0.1],     # right place, 40 degrees yaw -> too rotated for gt 2
        [0.2, 0.2, 0.1],     # right place, 25 degrees tilt -> covers gt 3
    ])
    pred_quat = np.array([_q(0, 0, 180), _q(0, 0, 0), _q(0, 0, 40), _q(25, 0, 0)])
    assert metrics.coverage(gt_pos, gt_quat, pred_pos, pred_quat) == pytest.approx(0.5)
    m = metrics.matches(gt_pos, gt_quat, pred_pos, pred_quat, 0.02, 30.0)
    assert m.tolist() == [[True, False, False, False], [False, False, False, False],
                          [False, False, False, False], [False, False, False, True]]
    assert metrics.coverage(gt_pos, gt_quat, pred_pos[:0], pred_quat[:0]) == 0.0
    assert metrics.coverage(gt_pos[:0], gt_quat[:0], pred_pos, pred_quat) == 0.0


def test_pose_nms_counts_distinct_grasps():
    pos = np.array([[0.1, 0.1, 0.1], [0.11, 0.1, 0.1], [0.1, 0.1, 0.1],
                    [0.2, 0.2, 0.1], [0.1, 0.1, 0.1]])
    quat = np.array([_q(0, 0, 0), _q(0, 0, 175),  # 1 cm away, 5 degrees from the flip
                     _q(0, 0, 60),  # same place, another yaw: distinct
                     _q(0, 0, 0),   # 10 cm away: distinct
                     _q(0, 0, 20)])  # duplicate of grasp 0
    quality = np.array([0.9, 0.95, 0.5, 0.7, 0.99])
    kept = metrics.pose_nms(pos, quat, quality)
    # Best first: 4 suppresses 0 and 1 (both within 3 cm / 30 deg of it), then 3, then 2.
    assert kept == [4, 3, 2]
    assert metrics.pose_nms(pos[:0], quat[:0], quality[:0]) == []


def test_rotation_spread_at_shared_centres():
    centres = np.array([[1, 2, 3], [1, 2, 3], [1, 2, 3], [5, 5, 5]])
    quats = np.array([_q(0, 0, 0), _q(0, 0, 30), _q(0, 0, 60), _q(50, 0, 0)])
    s = metrics.spread_at_centres(centres, quats)
    assert s["centres"] == 1  # the lone sample at (5, 5, 5) has no spread
    assert s["mean_deg"] == pytest.approx((30 + 60 + 30) / 3)
    assert s["max_deg"] == pytest.approx(40.0)
    assert s["samples_per_centre"] == pytest.approx(3.0)
    assert metrics.spread_at_centres(centres[3:], quats[3:])["mean_deg"] == 0.0


def test_success_coverage_curve_grows_with_k():
    gt_pos = np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.1]])
    gt_quat = np.array([_q(0, 0, 0)] * 2)
    pred_pos = np.array([[0.1, 0.1, 0.1], [0.25, 0.25, 0.1], [0.2, 0.2, 0.1]])
    pred_quat = np.array([_q(0, 0, 0)] * 3)
    curve = metrics.success_coverage_curve(gt_pos, gt_quat, pred_pos, pred_quat,
                                           np.array([1, 0, 1]))
    assert curve["k"] == [1, 2, 3]
    assert curve["coverage"] == pytest.approx([0.5, 0.5, 1.0])
    assert curve["success"] == pytest.approx([1.0, 0.5, 2 / 3])
    with pytest.raises(ValueError, match="2 outcomes for 3 grasps"):
        metrics.success_coverage_curve(gt_pos, gt_quat, pred_pos, pred_quat, np.array([1, 0]))
