"""Tracking metrics on hand-made cases, and CLEAR-MOT / IDF1 against py-motmetrics."""
from __future__ import annotations

import numpy as np
import pytest

from pallet_bench import ConfigError, GroundTruth
from pallet_bench.evaluation.records import FrameRecord, SequenceLog, TrackSnapshot
from pallet_bench.evaluation.tracking import clear_mot, evaluate_tracking

R = 0.3


def frame(i, truth, tracks, stamp=None, ids=None):
    """truth: list of (x, y) or None (poses unknown); tracks: list of (id, x, y, state)."""
    t = None if truth is None else np.array([(x, y, np.pi) for x, y in truth], float).reshape(-1, 3)
    tid = None if truth is None else np.array(ids if ids is not None else range(len(truth)), np.int64)
    snaps = [TrackSnapshot(k, st, x, y, None, 0.8) for k, x, y, st in tracks]
    return FrameRecord(i, 0.25 * i if stamp is None else stamp, t, tid,
                       None if truth is None else bool(len(truth)), tracks=snaps)


def log(name, frames, truth):
    return SequenceLog(name, truth, frames)


def poses_truth(pallets, n):
    p = np.array(pallets, float).reshape(-1, 3)
    return GroundTruth(pallets=p, sensor_poses=None, visible=np.ones((n, p.shape[0]), bool))


def C(tid, x, y, state="confirmed"):
    return (tid, x, y, state)


def test_empty_frames_give_nulls_not_zeros():
    lg = log("empty", [frame(i, [], []) for i in range(4)], GroundTruth.no_pallet())
    res = evaluate_tracking([lg], R)
    s = res.summary
    assert s["pallets"] == 0 and s["confirmed_tracks"] == 0 and s["false_confirmations"] == 0
    assert s["mota"] is None and s["idf1"] is None and s["mean_time_to_confirm_s"] is None
    assert evaluate_tracking([], R).summary["mota"] is None


def test_perfect_tracking():
    frames = [frame(i, [(3 - 0.2 * i, 0.1)], [C(1, 3 - 0.2 * i + 0.05, 0.1)] if i >= 2 else []) for i in range(6)]
    res = evaluate_tracking([log("p", frames, poses_truth([(3, 0.1, np.pi)], 6))], R)
    seq = res.per_sequence[0]
    assert seq["mot"] == {"gt": 6, "hyp": 4, "matches": 4, "fn": 2, "fp": 0, "id_switches": 0, "idtp": 4, "hidden_ignored": 0}
    assert seq["mota"] == pytest.approx(1 - 2 / 6) and seq["idf1"] == pytest.approx(8 / 10)
    assert seq["confirmed_true"] == 1 and seq["false_confirmations"] == 0
    assert seq["mean_time_to_confirm_s"] == pytest.approx(0.5)  # visible from frame 0, confirmed in frame 2
    assert res.tracks == [{"sequence": "p", "id": 1, "first_stamp": 0.5, "last_stamp": 1.25,
                           "confirmed_at": 0.5, "final_state": "confirmed", "true": True, "other_face": False}]


def test_a_false_positive():
    frames = [frame(i, [(2.0, 0.0)], [C(1, 2.0, 0.0)] + ([C(2, 5.0, 1.0)] if i == 1 else [])) for i in range(4)]
    res = evaluate_tracking([log("fp", frames, poses_truth([(2, 0, np.pi)], 4))], R)
    seq = res.per_sequence[0]
    assert seq["mot"]["fp"] == 1 and seq["mota"] == pytest.approx(1 - 1 / 4)
    assert seq["confirmed_tracks"] == 2 and seq["confirmed_true"] == 1 and seq["false_confirmations"] == 1
    assert {t["id"]: t["true"] for t in res.tracks} == {1: True, 2: False}
    assert {t["id"]: t["final_state"] for t in res.tracks} == {1: "confirmed", 2: "expired"}


def test_an_id_switch():
    frames = [frame(i, [(2.0, 0.0)], [C(1 if i < 3 else 2, 2.0, 0.0)]) for i in range(6)]
    res = evaluate_tracking([log("sw", frames, poses_truth([(2, 0, np.pi)], 6))], R)
    seq = res.per_sequence[0]
    assert seq["mot"]["id_switches"] == 1 and seq["mota"] == pytest.approx(1 - 1 / 6)
    assert seq["idf1"] == pytest.approx(2 * 3 / 12)
    # both tracks stayed on the one pallet: both true, the pallet counted once
    assert seq["confirmed_true"] == 1 and seq["false_confirmations"] == 0


def test_correspondence_is_kept_while_within_radius():
    # hyp 2 comes closer to the pallet than hyp 1, but 1 still holds it: no switch
    frames = [frame(0, [(2.0, 0.0)], [C(1, 2.0, 0.1)]),
              frame(1, [(2.0, 0.0)], [C(1, 2.0, 0.25), C(2, 2.0, 0.0)])]
    c = evaluate_tracking([log("keep", frames, poses_truth([(2, 0, np.pi)], 2))], R).per_sequence[0]["mot"]
    assert c["id_switches"] == 0 and c["fp"] == 1 and c["matches"] == 2


def test_candidates_are_not_hypotheses():
    frames = [frame(i, [(2.0, 0.0)], [C(1, 2.0, 0.0, "candidate"), C(2, 6.0, 0.0, "candidate")]) for i in range(3)]
    seq = evaluate_tracking([log("cand", frames, poses_truth([(2, 0, np.pi)], 3))], R).per_sequence[0]
    assert seq["mot"]["fp"] == 0 and seq["mot"]["fn"] == 3 and seq["mota"] == 0.0
    assert seq["confirmed_tracks"] == 0 and seq["confirmed_true"] == 0


def test_unit_mistakes():
    with pytest.raises(ConfigError, match="metres"):
        evaluate_tracking([], match_radius=300)   # millimetres
    with pytest.raises(ConfigError, match="metres"):
        evaluate_tracking([], match_radius=0)
    # tracks reported in millimetres never match: every frame a miss and a false positive
    frames = [frame(i, [(2.0, 0.0)], [C(1, 2000.0, 0.0)]) for i in range(4)]
    seq = evaluate_tracking([log("mm", frames, poses_truth([(2, 0, np.pi)], 4))], R).per_sequence[0]
    assert seq["mota"] == pytest.approx(-1.0) and seq["idf1"] == 0.0 and seq["false_confirmations"] == 1


def test_count_only_and_negative_sequences():
    # a PDT trajectory: one pallet, pose unknown
    frames = [frame(i, None, [C(1, 2.0, 0.0)] * (i >= 3) + [C(2, 4.0, 0.0)] * (i >= 5)) for i in range(8)]
    neg = [frame(i, [], [C(7, 1.0, 1.0)] * (i >= 2)) for i in range(4)]
    res = evaluate_tracking([log("PalletPositionPaths1/1", frames, GroundTruth.count_only(1)),
                             log("Class2/Scan1", neg, GroundTruth.no_pallet())], R)
    a, b = res.per_sequence
    assert a["pallets"] == 1 and a["confirmed_true"] == 1 and a["false_confirmations"] == 1
    assert a["mean_time_to_confirm_s"] == pytest.approx(0.75) and a["mota"] is None and a["idf1"] is None
    assert b["pallets"] == 0 and b["confirmed_true"] == 0 and b["false_confirmations"] == 1
    assert b["mota"] is None and b["idf1"] == 0.0   # no ground truth: MOTA undefined
    s = res.summary
    assert (s["pallets"], s["confirmed_true"], s["false_confirmations"], s["confirmed_tracks"]) == (1, 1, 2, 3)
    assert s["mota"] is None  # the negative alone has no ground truth objects
    assert {(t["sequence"], t["id"]): t["true"] for t in res.tracks} == {
        ("PalletPositionPaths1/1", 1): True, ("PalletPositionPaths1/1", 2): False, ("Class2/Scan1", 7): False}


def test_false_positives_on_negatives_count_in_the_total_mota():
    pos = [frame(i, [(2.0, 0.0)], [C(1, 2.0, 0.0)]) for i in range(4)]
    neg = [frame(i, [], [C(1, 1.0, 1.0)]) for i in range(2)]
    s = evaluate_tracking([log("p", pos, poses_truth([(2, 0, np.pi)], 4)),
                           log("n", neg, GroundTruth.no_pallet())], R).summary
    assert s["mota"] == pytest.approx(1 - 2 / 4) and s["idf1"] == pytest.approx(2 * 4 / (4 + 6))


def test_unknown_truth_gives_nulls():
    frames = [frame(i, None, [C(1, 2.0, 0.0)]) for i in range(3)]
    s = evaluate_tracking([log("u", frames, GroundTruth.unknown())], R).summary
    assert s["pallets"] is None and s["confirmed_true"] is None and s["false_confirmations"] is None
    assert s["confirmed_tracks"] == 1 and s["mota"] is None


def test_true_track_stays_on_a_pallet_for_most_of_its_life_and_survives_occlusion():
    # two pallets; track 1 sits on pallet 0 (occluded in frames 2-3), track 2 drifts off pallet 1
    pallets = [(2.0, 0.0, np.pi), (4.0, 2.0, np.pi)]
    vis = np.ones((6, 2), bool)
    vis[2:4, 0] = False
    truth = GroundTruth(pallets=np.array(pallets), sensor_poses=np.zeros((6, 3)), visible=vis)
    frames = []
    for i in range(6):
        idx = np.nonzero(vis[i])[0]
        frames.append(frame(i, [pallets[j][:2] for j in idx],
                            [C(1, 2.0, 0.05), C(2, 4.0, 2.0 + 0.2 * i)], ids=idx))
    res = evaluate_tracking([log("two", frames, truth)], R)
    assert {t["id"]: t["true"] for t in res.tracks} == {1: True, 2: False}
    seq = res.per_sequence[0]
    assert seq["pallets"] == 2 and seq["confirmed_true"] == 1 and seq["false_confirmations"] == 1


# -- against py-motmetrics ---------------------------------------------------------------
def random_frames(rng, n_frames=30):
    """Objects random-walking, hypotheses following them with noise, dropouts, identity
    swaps and clutter: every kind of event."""
    gt = rng.uniform(0, 4, (3, 2))
    out = []
    hmap = {0: 10, 1: 11, 2: 12}
    for _ in range(n_frames):
        gt += rng.normal(0, 0.05, gt.shape)
        vis = rng.random(3) > 0.15
        if rng.random() < 0.1:
            a, b = rng.choice(3, 2, replace=False)
            hmap[a], hmap[b] = hmap[b], hmap[a]
        if rng.random() < 0.05:
            hmap[int(rng.integers(3))] = int(rng.integers(20, 100))
        hp, hi = [], []
        for g in range(3):
            if rng.random() > 0.2:
                hp.append(gt[g] + rng.normal(0, 0.15, 2))
                hi.append(hmap[g])
        for _ in range(int(rng.integers(0, 2))):
            hp.append(rng.uniform(0, 4, 2))
            hi.append(int(rng.integers(200, 300)))
        gi = np.nonzero(vis)[0]
        out.append((gt[gi].copy(), gi.astype(np.int64), np.array(hp).reshape(-1, 2),
                    np.array(hi, np.int64)))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_clear_mot_and_idf1_match_motmetrics(seed, monkeypatch):
    mm = pytest.importorskip("motmetrics")
    if not hasattr(np, "asfarray"):  # removed in NumPy 2; py-motmetrics 1.4 still calls it
        monkeypatch.setattr(np, "asfarray", lambda a, dtype=float: np.asarray(a, dtype=dtype), raising=False)
    frames = random_frames(np.random.default_rng(seed))
    ours = clear_mot(frames, R)
    acc = mm.MOTAccumulator(auto_id=True)
    for gp, gi, hp, hi in frames:
        d = np.sqrt(((gp[:, None] - hp[None]) ** 2).sum(-1)) if gi.size and hi.size else np.zeros((gi.size, hi.size))
        d[d > R] = np.nan
        acc.update(gi.tolist(), hi.tolist(), d)
    m = mm.metrics.create().compute(acc, metrics=["num_switches", "num_misses", "num_false_positives",
                                                  "num_matches", "mota", "idf1", "idtp"], name="x")
    assert ours.idsw == int(m["num_switches"].iloc[0])
    assert ours.fn == int(m["num_misses"].iloc[0]) and ours.fp == int(m["num_false_positives"].iloc[0])
    assert ours.matches == int(m["num_matches"].iloc[0]) + ours.idsw  # motmetrics counts switches apart
    assert ours.mota == pytest.approx(float(m["mota"].iloc[0]))
    assert ours.idtp == int(m["idtp"].iloc[0]) and ours.idf1 == pytest.approx(float(m["idf1"].iloc[0]))


def test_clear_mot_count_identities_hold_on_random_scenes():
    from hypothesis import given, settings, strategies as st

    @settings(max_examples=60, deadline=None)
    @given(st.integers(0, 2 ** 32 - 1), st.integers(1, 12))
    def check(seed, n):
        c = clear_mot(random_frames(np.random.default_rng(seed), n), R)
        assert c.matches + c.fn == c.gt and c.matches + c.fp == c.hyp
        assert 0 <= c.idsw <= c.matches and 0 <= c.idtp <= min(c.gt, c.hyp)
        assert c.mota is None or c.mota <= 1.0
        assert c.idf1 is None or 0.0 <= c.idf1 <= 1.0

    check()


def test_metrics_do_not_depend_on_track_order_within_a_frame():
    rng = np.random.default_rng(5)
    frames = random_frames(rng, 20)
    shuffled = []
    for gp, gi, hp, hi in frames:
        p, q = rng.permutation(gi.size), rng.permutation(hi.size)
        shuffled.append((gp[p], gi[p], hp[q], hi[q]))
    assert clear_mot(frames, R) == clear_mot(shuffled, R)


def test_a_track_on_a_hidden_pallet_is_ignored_not_a_false_positive():
    # pallet 0 leaves the field of view in frames 3-5 while its confirmed track coasts on
    # it (the tracker remembers it correctly): those points are neither FP nor matches;
    # track 2 on no pallet stays an FP in every frame
    pallets = [(2.0, 0.0, np.pi)]
    vis = np.ones((6, 1), bool)
    vis[3:, 0] = False
    truth = GroundTruth(pallets=np.array(pallets), sensor_poses=np.zeros((6, 3)), visible=vis)
    frames = [frame(i, [pallets[0][:2]] if vis[i, 0] else [], [C(1, 2.05, 0.0), C(2, 3.0, 3.0)],
                    ids=[0] if vis[i, 0] else []) for i in range(6)]
    seq = evaluate_tracking([log("hid", frames, truth)], R).per_sequence[0]
    assert seq["mot"] == {"gt": 3, "hyp": 9, "matches": 3, "fn": 0, "fp": 6, "id_switches": 0, "idtp": 3,
                          "hidden_ignored": 3}
    assert seq["mota"] == pytest.approx(1 - 6 / 3)
    # a negative sequence has no pallet to hide behind: every confirmed point is an FP
    neg = [frame(i, [], [C(2, 3.0, 3.0)]) for i in range(4)]
    assert evaluate_tracking([log("neg", neg, GroundTruth.no_pallet())], R).summary["mot"]["fp"] == 4


@pytest.mark.parametrize("yaw, other_face", [(0.0, True), (np.pi, False)])
def test_a_track_on_the_back_face_of_a_pallet_seen_from_behind_is_not_false(yaw, other_face):
    # a pallet whose named face is at (3, 0): with yaw 0 its face looks away from the
    # sensor, and its other 800 face (1.2 m nearer, at (1.8, 0)) shows the sensor the same
    # pattern; with yaw pi the named face looks at the sensor and (1.8, 0) is in front of
    # the pallet, where nothing is (and with the face 1.2 m the other way, (4.2, 0), the
    # back block row seen through the openings)
    pallet = np.array([[3.0, 0.0, yaw]])
    truth = GroundTruth(pallets=pallet, sensor_poses=np.zeros((4, 3)), visible=np.zeros((4, 1), bool))
    at = (1.8, 0.0) if other_face else (4.2 - 0.15, 0.0)
    frames = [frame(i, [], [C(1, *at)], ids=[]) for i in range(4)]
    seq = evaluate_tracking([log("back", frames, truth)], R).per_sequence[0]
    assert seq["other_face_confirmations"] == int(other_face)
    assert seq["false_confirmations"] == int(not other_face)
    assert seq["mot"]["fp"] == (0 if other_face else 4)
    track = evaluate_tracking([log("back", frames, truth)], R).tracks[0]
    assert track["other_face"] is other_face and track["true"] is (None if other_face else False)
