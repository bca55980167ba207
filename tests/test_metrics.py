"""The detection metric definitions on hand-made cases (docs/results.md)."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pallet_bench.detection import Detection
from pallet_bench.evaluation.detection import (average_precision, evaluate_detection, frame_data,
                                               frames_from_logs, pr_curve)
from pallet_bench.evaluation.matching import match, score_order_matches
from pallet_bench.evaluation.records import FrameRecord, SequenceLog
from pallet_bench.scan import GroundTruth

FACING = np.pi  # a face straight ahead, facing the sensor


def det(score, x, y, yaw=None):
    return Detection(score, x, y, yaw)


def frame(dets, truth, i=0, seq="s", hidden=None, has_pallet="auto", failed=False):
    if has_pallet == "auto":
        has_pallet = None if truth is None else bool(len(truth))
    return frame_data(seq, i, dets, truth, hidden, has_pallet, failed)


# --- matching -------------------------------------------------------------------------

def test_radius_boundary_is_inclusive_and_metric():
    gt = np.array([[2.0, 0.0]])
    assert len(match(np.array([[2.29, 0.0]]), gt, 0.3)[0]) == 1
    assert len(match(np.array([[2.31, 0.0]]), gt, 0.3)[0]) == 0
    assert len(match(np.array([[2.0, 0.3]]), gt, 0.3)[0]) == 1    # exactly on the radius
    r = evaluate_detection([frame([det(0.9, 2.29, 0)], [[2, 0, FACING]]),
                            frame([det(0.9, 2.31, 0)], [[2, 0, FACING]], i=1)], threshold=0.5)
    assert (r.detection["tp"], r.detection["fp"], r.detection["fn"]) == (1, 1, 1)


def test_hungarian_beats_greedy():
    # Greedy by distance pairs d0 with g1 (0.1 m) and leaves d1 (0.25 m from g1 only) unmatched;
    # the optimal assignment is d0-g0 (0.2 m) and d1-g1 (0.25 m): two matches.
    gt = np.array([[0.0, 0.0], [0.3, 0.0]])
    d = np.array([[0.2, 0.0], [0.55, 0.0]])
    di, gi, dist = match(d, gt, 0.3)
    assert list(zip(di, gi)) == [(0, 0), (1, 1)]
    np.testing.assert_allclose(dist, [0.2, 0.25])


def test_hungarian_minimises_distance_among_maximum_matchings():
    gt = np.array([[0.0, 0.0], [0.2, 0.0]])
    d = np.array([[0.19, 0.0], [0.01, 0.0]])
    di, gi, _ = match(d, gt, 0.3)
    assert list(zip(di, gi)) == [(0, 1), (1, 0)]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 5), st.integers(0, 4), st.integers(0, 10_000))
def test_score_order_flags_equal_hungarian_count_at_every_threshold(n_det, n_gt, seed):
    rng = np.random.default_rng(seed)
    d = rng.uniform(0, 1, (n_det, 2))
    g = rng.uniform(0, 1, (n_gt, 2))
    s = rng.choice([0.2, 0.5, 0.7, 0.9], n_det)   # ties on purpose
    flags = score_order_matches(d, s, g, 0.3)
    for thr in (0.0, 0.2, 0.5, 0.7, 0.9, 1.0):
        keep = s >= thr
        assert flags[keep].sum() == len(match(d[keep], g, 0.3)[0])


def test_matching_brute_force_small():
    rng = np.random.default_rng(3)
    for _ in range(30):
        d, g = rng.uniform(0, 0.8, (3, 2)), rng.uniform(0, 0.8, (3, 2))
        dist = np.hypot(*(d[:, None] - g[None]).transpose(2, 0, 1))
        best = max(sum(dist[i, p[i]] <= 0.3 for i in range(3)) for p in itertools.permutations(range(3)))
        assert len(match(d, g, 0.3)[0]) == best


# --- AP -------------------------------------------------------------------------------

def test_ap_on_a_known_pr_sequence():
    # ranked: TP, FP, TP, FP with 3 positives -> points (1, 1/3) (.5, 1/3) (2/3, 2/3) (.5, 2/3)
    p, r, t = pr_curve(np.array([0.9, 0.8, 0.7, 0.6]), np.array([True, False, True, False]), 3)
    np.testing.assert_allclose(p, [1, 0.5, 2 / 3, 0.5])
    np.testing.assert_allclose(r, [1 / 3, 1 / 3, 2 / 3, 2 / 3])
    assert average_precision(r, p) == pytest.approx(1 / 3 * 1 + 1 / 3 * 2 / 3)


def test_ap_end_to_end_matches_the_hand_computation():
    truth = [[2, 0, FACING]]
    frames = [frame([det(0.9, 2, 0)], truth, 0),
              frame([det(0.8, 5, 5)], [], 1),           # known negative: a false positive
              frame([det(0.7, 2.05, 0)], truth, 2),
              frame([det(0.6, 2.0, 1.0)], truth, 3)]    # misses its pallet
    r = evaluate_detection(frames, threshold=0.65)
    assert r.detection["ap"] == pytest.approx(5 / 9)
    assert (r.detection["tp"], r.detection["fp"], r.detection["fn"]) == (2, 1, 1)
    assert r.detection["precision"] == pytest.approx(2 / 3)
    assert r.detection["recall"] == pytest.approx(2 / 3)
    assert r.detection["f1"] == pytest.approx(2 / 3)


def test_tied_scores_enter_the_curve_together():
    p, r, t = pr_curve(np.array([0.5, 0.5, 0.5]), np.array([False, True, False]), 1)
    assert list(t) == [0.5] and p[0] == pytest.approx(1 / 3) and r[0] == 1


def test_perfect_detector_has_ap_one_and_no_detections_ap_zero():
    truth = [[3, 1, FACING]]
    assert evaluate_detection([frame([det(0.8, 3, 1)], truth)], 0.5).detection["ap"] == 1.0
    r = evaluate_detection([frame([], truth)], 0.5)
    assert r.detection["ap"] == 0.0 and r.detection["recall"] == 0.0
    # no detection: precision undefined, but F1 = 2 tp / (2 tp + fp + fn) = 0 like recall
    assert r.detection["precision"] is None and r.detection["f1"] == 0.0


# --- nulls and which frames count --------------------------------------------------------

def test_nulls_where_the_data_cannot_support_a_figure():
    r = evaluate_detection([frame([det(0.9, 1, 1)], None)], 0.5)    # poses unknown
    d = r.detection
    assert d["ap"] is None and d["precision"] is None and d["recall"] is None and d["f1"] is None
    assert d["tp"] is None and d["fp"] is None and d["fn"] is None and d["frames_evaluated"] == 0
    assert r.classification["accuracy"] is None
    assert all(r.localisation[k] is None for k in ("position_rmse_m", "position_median_m",
                                                   "yaw_rmse_deg", "yaw_median_deg"))
    neg = evaluate_detection([frame([det(0.9, 1, 1)], [])], 0.5).detection
    assert neg["ap"] is None and neg["recall"] is None      # no positives: no AP, no recall
    assert neg["f1"] is None                                 # ... and no F1
    assert neg["precision"] == 0.0 and neg["fp"] == 1


def test_known_negative_frames_add_false_positives_unknown_frames_nothing():
    truth = [[2, 0, FACING]]
    base = [frame([det(0.9, 2, 0)], truth)]
    r0 = evaluate_detection(base, 0.5).detection
    r1 = evaluate_detection(base + [frame([det(0.9, 1, 1), det(0.7, 3, 3)], [], i=1)], 0.5).detection
    r2 = evaluate_detection(base + [frame([det(0.9, 1, 1), det(0.7, 3, 3)], None, i=1)], 0.5).detection
    assert r0["fp"] == 0 and r1["fp"] == 2
    assert r1["precision"] == pytest.approx(1 / 3) and r1["ap"] < r0["ap"] == 1.0
    assert r2 == r0


def test_hidden_pallet_detections_are_dont_care():
    f = frame([det(0.9, 4, 0)], [], hidden=[[4.1, 0.0]], has_pallet=False)
    d = evaluate_detection([f], 0.5).detection
    assert d["fp"] == 0 and d["tp"] == 0


def test_a_frame_flagged_only_on_a_hidden_pallet_is_left_out_of_the_frame_test():
    on_hidden = frame([det(0.9, 4, 0)], [], 0, hidden=[[4.1, 0.0]], has_pallet=False)
    elsewhere = frame([det(0.9, 4, 0), det(0.8, 1, 1)], [], 1, hidden=[[4.1, 0.0]], has_pallet=False)
    clean = frame([det(0.2, 1, 1)], [], 2, hidden=[[4.1, 0.0]], has_pallet=False)
    c = evaluate_detection([on_hidden], 0.5).classification
    assert c["accuracy"] is None and c["frames_without"] == 0
    c = evaluate_detection([on_hidden, elsewhere, clean], 0.5).classification
    assert c["frames_without"] == 2 and c["flagged_without"] == 1 and c["accuracy"] == 0.5


def test_failed_frame_counts_its_pallets_as_missed():
    r = evaluate_detection([frame([], [[2, 0, FACING]], failed=True)], 0.5).detection
    assert r["fn"] == 1 and r["recall"] == 0.0


def test_classification_accuracy_and_unknown_frames():
    frames = [frame([det(0.9, 2, 0)], [[2, 0, FACING]], 0),     # pallet, detected
              frame([det(0.3, 2, 0)], [[2, 0, FACING]], 1),     # pallet, below threshold
              frame([], [], 2),                                 # no pallet, none
              frame([det(0.6, 9, 9)], [], 3),                   # no pallet, flagged
              frame([det(0.9, 2, 0)], None, 4, has_pallet=None)]  # unknown: not counted
    c = evaluate_detection(frames, 0.5).classification
    assert c["accuracy"] == 0.5 and c["frames_with_pallet"] == 2 and c["frames_without"] == 2
    assert c["detected_with_pallet"] == 1 and c["flagged_without"] == 1


# --- localisation ----------------------------------------------------------------------

def test_yaw_errors_wrap_around():
    truth = [[2, 0, np.radians(179.0)]]
    r = evaluate_detection([frame([det(0.9, 2, 0.1, np.radians(-179.0))], truth)], 0.5)
    assert r.localisation["yaw_median_deg"] == pytest.approx(2.0)
    assert r.localisation["position_median_m"] == pytest.approx(0.1)
    assert r.matches[0]["yaw_error_deg"] == pytest.approx(2.0)      # signed: detection - truth


def test_localisation_over_matched_detections_at_the_threshold_only():
    truth = [[2, 0, FACING], [4, 0, FACING]]
    frames = [frame([det(0.9, 2.1, 0, FACING + 0.1), det(0.4, 4.0, 0.2, None)], truth)]
    loc = evaluate_detection(frames, 0.5).localisation
    assert loc["matched"] == 1 and loc["matched_with_yaw"] == 1
    assert loc["position_rmse_m"] == pytest.approx(0.1)
    assert loc["yaw_rmse_deg"] == pytest.approx(np.degrees(0.1))
    loc = evaluate_detection(frames, 0.3).localisation
    assert loc["matched"] == 2 and loc["matched_with_yaw"] == 1
    assert loc["position_rmse_m"] == pytest.approx(np.sqrt((0.01 + 0.04) / 2))


def test_match_record_geometry():
    # a face at 45 deg left, turned 30 deg away from facing the sensor
    los = np.radians(45)
    truth = [[2 * np.cos(los), 2 * np.sin(los), los + np.pi + np.radians(30)]]
    m = evaluate_detection([frame([det(0.9, truth[0][0], truth[0][1])], truth)], 0.5).matches[0]
    assert m["range_m"] == pytest.approx(2.0) and m["face_yaw_deg"] == pytest.approx(30.0)
    assert m["yaw_error_deg"] is None and m["position_error_m"] == pytest.approx(0.0)


def test_a_detection_on_the_back_face_of_a_pallet_seen_from_behind_is_dont_care():
    def run(yaw, at):
        # one pallet, its named face at (3, 0) not visible; one detection at `at`
        truth = GroundTruth(pallets=np.array([[3.0, 0.0, yaw]]), sensor_poses=np.zeros((1, 3)),
                            visible=np.zeros((1, 1), bool))
        rec = FrameRecord(0, 0.0, np.zeros((0, 3)), np.zeros(0, np.int64), False,
                          detections=[Detection(0.9, at[0], at[1], 0.0)])
        f = frames_from_logs([SequenceLog("s", truth, [rec])])[0]
        return evaluate_detection([f], 0.5).detection["fp"]

    assert run(0.0, (1.8, 0.0)) == 0          # seen from behind: its other end, don't care
    assert run(np.pi, (1.8, 0.0)) == 1        # in front of a pallet facing the sensor: nothing there
    assert run(np.pi, (4.05, 0.0)) == 1       # its back block row seen through the openings: a mistake
