"""The shared tracker: Kalman filter, association, decision rules, frames."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pallet_bench import ConfigError, DatasetError, Detection
from pallet_bench.detection import make_config
from pallet_bench.pallet import compose, relative, wrap_angle
from pallet_bench.tracking import Track, Tracker, TrackerConfig
from pallet_bench.tracking import kalman
from pallet_bench.tracking.association import assign, disc_iou, nms, nms_radius


def det(x, y, yaw=None, score=0.9):
    return Detection(score, float(x), float(y), None if yaw is None else float(yaw))


def cfg(**kw) -> TrackerConfig:
    return TrackerConfig(**kw)


# -- Kalman filter ---------------------------------------------------------------------
def test_batched_filter_matches_filterpy_step_by_step():
    from filterpy.kalman import KalmanFilter

    c = TrackerConfig()
    rng = np.random.default_rng(1)
    z0 = np.array([[2.0, -1.0], [0.5, 3.0], [0.3, np.nan]])       # (3, k): track 2 starts without yaw
    has_yaw = np.isfinite(z0[2])
    s = kalman.initial(np.nan_to_num(z0), has_yaw, c.pos_std, c.yaw_std, c.init_velocity_std, c.init_yaw_rate_std)
    r = np.array([[c.pos_std ** 2], [c.pos_std ** 2], [c.yaw_std ** 2]])
    kfs = []
    for j in range(2):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = kalman.covariance(s[:, j]) @ np.zeros(6) + s[:6, j]
        kf.P = kalman.covariance(s[:, j])
        kf.R = np.diag(r[:, 0])
        kfs.append(kf)
    t = 0.0
    for step in range(25):
        dt = [0.25, 0.0625, 0.3][step % 3]
        t += dt
        s = kalman.predict(s, dt, c.accel_std, c.yaw_accel_std)
        z = np.array([[2.0 + 0.1 * t, -1.0 - 0.2 * t], [0.5 + 0.05 * t, 3.0], [0.3, 0.2]]) + rng.normal(0, 0.03, (3, 2))
        hy = np.array([True, step % 2 == 0])                         # track 2: every other detection has yaw
        s = kalman.update(s, z, hy, r)
        for j, kf in enumerate(kfs):
            kf.predict(F=kalman.transition(dt), Q=kalman.process_noise(dt, c.accel_std, c.yaw_accel_std))
            h = np.zeros((3, 6))
            h[0, 0] = h[1, 1] = 1.0
            if hy[j]:
                h[2, 2] = 1.0
            kf.update(z[:, j], H=h)
            np.testing.assert_allclose(s[:6, j], kf.x.ravel(), atol=1e-9)
            np.testing.assert_allclose(kalman.covariance(s[:, j]), kf.P, atol=1e-12)


def test_constant_velocity_is_learned_and_predicted():
    tr = Tracker()
    for k in range(20):  # a pallet moving at (0.4, -0.2) m/s in the tracking frame
        t = 0.25 * k
        tr.step([det(3 + 0.4 * t, 1 - 0.2 * t, np.pi)], t)
    col = tr._s[:, 0]
    np.testing.assert_allclose(col[3:5], [0.4, -0.2], atol=0.02)
    tr.step([], 5.0 + 0.25)  # predicted through a missed frame
    (trk,) = tr.tracks
    assert abs(trk.x - (3 + 0.4 * 5.25)) < 0.02 and abs(trk.y - (1 - 0.2 * 5.25)) < 0.02


def test_yaw_wraps_around_pi():
    tr = Tracker()
    for k in range(20):  # the face normal flickers across +-pi
        yaw = np.pi - 0.02 if k % 2 else -np.pi + 0.02
        tr.step([det(2.0, 0.0, yaw)], 0.25 * k)
    (trk,) = tr.tracks
    assert abs(wrap_angle(trk.yaw - np.pi)) < 0.03
    assert all(abs(wrap_angle(h[3] - np.pi)) < 0.1 for h in trk.history)


def test_detections_without_yaw_update_position_only():
    tr = Tracker()
    for k in range(5):
        tr.step([det(2.0 + 0.01 * k, 0.5)], 0.25 * k)
    (trk,) = tr.tracks
    assert trk.yaw is None and trk.history[-1][3] is None
    assert abs(trk.x - 2.04) < 0.02
    tr.step([det(2.05, 0.5, 1.0)], 1.25)  # the first yaw fixes the yaw
    assert abs(trk.yaw - 1.0) < 0.05
    tr.step([det(2.06, 0.5)], 1.5)         # and a later yaw-less detection keeps it
    assert abs(trk.yaw - 1.0) < 0.05


# -- association -----------------------------------------------------------------------
def test_nms_footprint_overlap():
    r = nms_radius(0.3, 0.8)
    assert abs(disc_iou(r, 0.8) - 0.3) < 1e-6 and 0.34 < r < 0.36
    xy = np.array([[2.0, 0.0], [2.2, 0.0], [2.0, 0.6]])
    keep = nms(xy, np.array([0.5, 0.9, 0.8]), r)
    assert sorted(keep.tolist()) == [1, 2]   # 0 is within 0.2 m of the better 1
    tr = Tracker()
    out = tr.step([det(2.0, 0.0, score=0.5), det(2.2, 0.0, score=0.9), det(2.0, 0.6)], 0.0)
    assert len(out) == 2


def test_assign_respects_gate_and_prefers_more_pairs():
    cost = np.array([[1.0, 2.0], [1.5, 50.0]])
    allowed = np.array([[True, True], [True, False]])
    rows, cols = assign(cost, allowed)
    assert sorted(zip(rows.tolist(), cols.tolist())) == [(0, 1), (1, 0)]
    rows, cols = assign(cost, np.zeros((2, 2), bool))
    assert rows.size == 0


def test_crossing_tracks_keep_their_ids():
    # points, not pallets: 0.4 m apart their EUR footprints would overlap, which the
    # same-pallet rule (tested below) reads as one pallet; it is off here
    tr = Tracker(TrackerConfig(same_pallet_depth=0.0))
    ids_a, ids_b = set(), set()
    for k in range(24):  # two pallets pass each other 0.4 m apart at 1.2 m/s relative speed
        t = 0.25 * k
        a = (3.0, -2.0 + 0.6 * t)
        b = (3.4, 2.0 - 0.6 * t)
        dets = [det(*a, np.pi), det(*b, np.pi)]
        if k == 14:
            dets = dets[:1]  # and b is missed once, right after the crossing
        out = tr.step(dets, t)
        for trk in out:
            if trk.last_read_stamp == t:
                (ids_a if abs(trk.x - 3.0) < 0.15 else ids_b).add(trk.id)
    assert ids_a == {1} and ids_b == {2}
    assert len(tr.all_tracks()) == 2


def test_gate_follows_sensor_moving_half_a_metre_per_frame():
    # PDT paths: the sensor moves 0.1-0.55 m between frames at 4 Hz, no ego-motion
    steps = [0.1, 0.2, 0.25, 0.55, 0.3, 0.2, 0.45, 0.15, 0.2, 0.35, 0.2, 0.25]
    tr = Tracker()
    x = 6.0
    for k, s in enumerate(steps):
        out = tr.step([det(x, 0.3, np.pi, 0.8)], 0.25 * k)
        x -= s
    assert len(tr.all_tracks()) == 1 and out[0].state == "confirmed"


def test_gate_rejects_far_detections():
    tr = Tracker()
    tr.step([det(2.0, 0.0)], 0.0)
    out = tr.step([det(3.5, 0.0)], 0.25)  # 1.5 m > gate_distance
    assert sorted(t.id for t in out) == [1, 2]


# -- decision rules --------------------------------------------------------------------
def run_stream(tr, scores, dt=0.25, x=2.0):
    """One detection per frame with the given scores (None = missed frame)."""
    states = []
    for k, sc in enumerate(scores):
        tr.step([] if sc is None else [det(x, 0.0, np.pi, sc)], dt * k)
        states.append(tr.all_tracks()[0].state)
    return states


@pytest.mark.parametrize("inclusive, confirm_read", [(True, 10), (False, 11)])
def test_paper_rule_accepts_at_min_reads(inclusive, confirm_read):
    tr = Tracker(cfg(decision="paper", min_reads_inclusive=inclusive))
    states = run_stream(tr, [0.8] * 14)
    assert states.index("confirmed") == confirm_read - 1
    (trk,) = tr.all_tracks()
    assert trk.confirmed_stamp == pytest.approx(0.25 * (confirm_read - 1))


def test_paper_trajectory_of_ten_frames_confirms_only_with_inclusive_reading():
    # 40 scans averaged 4 by 4 -> 10 frames: only ">=" can confirm
    assert run_stream(Tracker(cfg(decision="paper")), [0.9] * 10)[-1] == "confirmed"
    assert run_stream(Tracker(cfg(decision="paper", min_reads_inclusive=False)), [0.9] * 10)[-1] == "candidate"


def test_paper_rule_rejects_low_scores_and_waits_in_between():
    tr = Tracker(cfg(decision="paper"))
    assert run_stream(tr, [0.2] * 12)[9] == "rejected"
    assert len(tr.tracks) == 1 and tr.tracks[0].id == 2  # reads 11, 12 start a new candidate
    tr = Tracker(cfg(decision="paper"))
    assert set(run_stream(tr, [0.5] * 20)) == {"candidate"}
    # the window is the last W = 6 reads: low early reads are forgotten
    tr = Tracker(cfg(decision="paper"))
    states = run_stream(tr, [0.5] * 8 + [0.9] * 6)
    conf_at = states.index("confirmed")
    window = ([0.5] * 8 + [0.9] * 6)[conf_at - 5:conf_at + 1]
    assert np.mean(window) >= 0.6 and conf_at >= 9


def test_paper_rule_window_mean_is_the_confidence():
    tr = Tracker(cfg(decision="paper"))
    scores = [0.9, 0.1, 0.9, 0.1, 0.9, 0.1, 0.9, 0.4]
    run_stream(tr, scores)
    assert tr.tracks[0].confidence == pytest.approx(np.mean(scores[-6:]))


def test_timeout_expires_candidates_and_confirmed_tracks():
    tr = Tracker(cfg(decision="paper"))  # timeout 0.6 s at 4 Hz: two missed frames (0.5 s) survive, three do not
    states = run_stream(tr, [0.8, 0.8, None, None, 0.8, None, None, None, 0.8])
    assert states[:7] == ["candidate"] * 7 and states[7] == "expired"
    (first, second) = tr.all_tracks()
    assert first.last_stamp == pytest.approx(1.5) and first.history[-1][0] == pytest.approx(1.5)
    assert len(first.history) == 7 and first.reads == 3
    assert second.created_stamp == pytest.approx(2.0)
    tr = Tracker(cfg(decision="paper"))
    states = run_stream(tr, [0.8] * 12 + [None] * 3)
    assert states[11] == "confirmed" and states[-1] == "expired"
    assert tr.all_tracks()[0].confirmed_stamp is not None


def test_sprt_accepts_rejects_and_counts_misses():
    c = cfg(decision="sprt", sprt_pd_clutter=0.5, sprt_pallet_shape=2, sprt_clutter_shape=2)  # the classic pair
    upper = np.log((1 - c.sprt_beta) / c.sprt_alpha)
    per_read = np.log(c.sprt_pd_pallet / c.sprt_pd_clutter) + np.log(0.9 / 0.1)
    tr = Tracker(c)
    states = run_stream(tr, [0.9] * 6)
    assert states.index("confirmed") == int(np.ceil(upper / per_read)) - 1
    assert tr.tracks[0].confidence > 0.99
    assert run_stream(Tracker(c), [0.1] * 6)[-1] == "rejected"
    # a middling score (0.55: +0.79 per read) seen every other frame (-1.61 per miss)
    # drifts down to the rejection threshold; the timeout never fires (one miss at a time)
    c5 = c
    tr = Tracker(c5)
    states = run_stream(tr, [0.55, None] * 8)
    assert "confirmed" not in states and states[-1] == "rejected"
    assert run_stream(Tracker(c5), [0.55] * 8)[-1] == "confirmed"  # the same reads, no misses
    # the stricter pair (static clutter detected nearly as often as a pallet: pd_clutter
    # 0.8, alpha 0.001; see docs/tracking.md) asks more of the score: 0.55 read 8 times
    # in a row is still a candidate, while 0.9 confirms at the third read
    strict = cfg(decision="sprt", sprt_pd_clutter=0.8, sprt_alpha=0.001)
    assert run_stream(Tracker(strict), [0.55] * 8)[-1] == "candidate"
    assert run_stream(Tracker(strict), [0.9] * 3)[-1] == "confirmed"


def test_newly_confirmed_and_all_tracks():
    tr = Tracker(cfg(decision="paper"))
    seen = []
    for k in range(12):
        tr.step([det(2.0, 0.0, np.pi, 0.8), det(5.0, 1.0, np.pi, 0.2)], 0.25 * k)
        seen += [t.id for t in tr.newly_confirmed]
    assert seen == [1]
    states = {t.id: t.state for t in tr.all_tracks()}
    assert states[1] == "confirmed" and states[2] == "rejected" and len({t.id for t in tr.all_tracks()}) == 3
    assert len(tr.all_tracks()[0].history) == 12
    assert tr.snapshots() == [t.snapshot() for t in tr.tracks]


# -- frames: ego-motion ----------------------------------------------------------------
def vehicle_path(n=40, dt=0.25, turn=0.3):
    """Drive at 0.8 m/s while turning at `turn` rad/s for 6 s, then straight."""
    poses = [np.zeros(3)]
    for k in range(1, n):
        w = turn if k < 25 else 0.0
        th = poses[-1][2]
        poses.append(poses[-1] + [0.8 * dt * np.cos(th), 0.8 * dt * np.sin(th), w * dt])
    return np.array(poses)


def test_static_pallet_stays_put_in_fixed_frame_and_lags_without_egomotion():
    rng = np.random.default_rng(3)
    pallet = np.array([6.0, 2.5, -2.5])
    path = vehicle_path(turn=0.45)
    noise = rng.normal(0, [0.01, 0.01, 0.02], (len(path), 3))
    meas = relative(path, np.broadcast_to(pallet, path.shape)) + noise
    with_ego, without = Tracker(), Tracker()
    err_ego, err_none = [], []
    for k, (p, z) in enumerate(zip(path, meas)):
        d = [] if k % 3 == 2 else [det(*z, 0.9)]     # every third frame missed: predicted only
        (a,) = with_ego.step(d, 0.25 * k, sensor_pose=p)
        (b,) = without.step(d, 0.25 * k)
        truth = relative(p, pallet)
        if k >= 3:
            assert np.hypot(*(a.pose_fixed[:2] - pallet[:2])) < 0.05
            if not d:
                err_ego.append(np.hypot(a.x - truth[0], a.y - truth[1]))
                err_none.append(np.hypot(b.x - truth[0], b.y - truth[1]))
    assert abs(wrap_angle(a.pose_fixed[2] - pallet[2])) < 0.05
    assert len(with_ego.all_tracks()) == 1 and len(without.all_tracks()) == 1
    # without ego-motion the tracking frame is the sensor frame: the pallet moves metres
    # in it, and the constant-velocity prediction lags behind the turning vehicle
    hist = np.array([h[1:3] for h in without.all_tracks()[0].history])
    assert np.ptp(hist[:, 0]) > 3.0
    assert np.mean(err_none) > 2 * np.mean(err_ego)


def test_pallet_moved_while_in_view_is_followed():
    sensor = np.array([1.0, -0.5, 0.3])
    tr = Tracker()
    errs = []
    for k in range(48):
        t = 0.25 * k
        # static for 3 s, then carried 1 m along y at 0.5 m/s, then static again
        y = 0.0 if t < 3 else min(1.0, 0.5 * (t - 3))
        world = np.array([5.0, y, np.pi])
        z = relative(sensor, world)
        (trk,) = tr.step([det(*z, 0.9)], t, sensor_pose=sensor)
        errs.append(np.hypot(*(trk.pose_fixed[:2] - world[:2])))
    assert len(tr.all_tracks()) == 1 and trk.state == "confirmed"
    assert max(errs) < 0.15 and errs[-1] < 0.02



def test_new_fixed_frame_track_at_rest_is_not_thrown_off_by_one_stray_read():
    # sim:standard seed 2: a young track took one slid, low-score read, gained a velocity
    # of metres per second from it (a new track's velocity was as uncertain as the
    # sensor's speed) and coasted off its pallet; in the fixed frame a pallet starts at rest
    def coast(config):
        tr = Tracker(config)
        pose = np.zeros(3)
        for k in range(3):
            tr.step([det(3.0, 0.0, np.pi, 0.9)], 0.0625 * k, sensor_pose=pose)
        tr.step([det(3.0, 0.3, np.pi, 0.1)], 0.1875, sensor_pose=pose)   # one stray read along the face
        for k in range(4, 12):
            tr.step([], 0.0625 * k, sensor_pose=pose)
        return tr.all_tracks()[0].pose_fixed[1]

    assert abs(coast(TrackerConfig())) < 0.15
    # the sensor frame keeps the vehicle's speed as a new track's velocity uncertainty
    assert TrackerConfig().sensor_frame_init_velocity_std == 1.0
    assert abs(coast(TrackerConfig(init_velocity_std=1.0))) > 0.5

# -- contract details --------------------------------------------------------------------
def test_config_validation_and_cli_coercion():
    with pytest.raises(ConfigError, match="decision"):
        TrackerConfig(decision="vote")
    with pytest.raises(ConfigError, match="reject < accept"):
        TrackerConfig(accept=0.3, reject=0.4)
    c = make_config(TrackerConfig, {"min_reads": "5", "min_reads_inclusive": "false", "decision": "sprt"})
    assert c.min_reads == 5 and c.min_reads_inclusive is False and c.decision == "sprt"
    d = TrackerConfig()
    assert (d.window, d.timeout, d.accept, d.reject, d.min_reads, d.nms_overlap) == (6, 0.6, 0.6, 0.35, 10, 0.3)
    assert set(d.to_dict()) == {f.name for f in dataclasses.fields(TrackerConfig)}


def test_stamps_must_not_go_back_and_frames_must_not_mix():
    tr = Tracker()
    tr.step([det(1, 0)], 1.0)
    with pytest.raises(DatasetError, match="before the previous"):
        tr.step([], 0.5)
    tr = Tracker()
    tr.step([det(1, 0)], 0.0)
    with pytest.raises(ConfigError, match="sensor_pose"):
        tr.step([det(1, 0)], 0.25, sensor_pose=np.zeros(3))


def test_track_fields_and_ids():
    tr = Tracker()
    tr.step([det(1, 0, 0.5), det(3, 0)], 0.0, sensor_pose=np.array([1.0, 2.0, np.pi / 2]))
    a, b = tr.tracks
    assert isinstance(a, Track) and (a.id, b.id) == (1, 2) and a.state == "candidate"
    np.testing.assert_allclose(a.pose_fixed, compose(np.array([1.0, 2.0, np.pi / 2]), np.array([1.0, 0.0, 0.5])),
                               atol=1e-9)
    assert (a.x, a.y) == pytest.approx((1.0, 0.0)) and a.yaw == pytest.approx(0.5) and b.yaw is None
    assert a.created_stamp == 0.0 and a.confirmed_stamp is None and a.last_stamp == 0.0
    tr.reset()
    assert tr.tracks == [] and tr.step([det(3, 3)], 0.0)[0].id == 1
    assert (a.x, a.y) == pytest.approx((1.0, 0.0)) and a.state == "candidate" and len(a.history) == 1


def test_history_can_be_bounded_for_endless_runs():
    tr = Tracker(cfg(history_frames=5))
    for k in range(40):
        tr.step([det(2.0, 0.0, np.pi, 0.8)], 0.25 * k)
    (trk,) = tr.tracks
    assert 5 <= len(trk.history) <= 10 and trk.history[-1][0] == pytest.approx(0.25 * 39)
    assert len(tr._log) <= 10 and tr._log.offset >= 30
    full = Tracker()
    for k in range(40):
        full.step([det(2.0, 0.0, np.pi, 0.8)], 0.25 * k)
    assert len(full.tracks[0].history) == 40
    assert full.tracks[0].history[-len(trk.history):] == trk.history


def test_bounded_memory_for_endless_streams():
    """With history_frames and dead_tracks_kept set (as `live` does), a long stream of
    short-lived clutter tracks does not grow the tracker's memory without bound."""
    from pallet_bench import Detection
    from pallet_bench.tracking import Tracker, TrackerConfig

    tr = Tracker(TrackerConfig(history_frames=20, dead_tracks_kept=10))
    rng = np.random.default_rng(3)
    for k in range(600):
        # a new low-score blip in a new place every frame: each becomes a track that dies
        x, y = rng.uniform(1, 8), rng.uniform(-4, 4)
        tr.step([Detection(0.2, x, y, None)], stamp=k / 16)
    dead = [t for t in tr.all_tracks() if not t.alive]
    assert 10 <= len(dead) <= 20
    assert len(tr._log) <= 40


def _face_stream(tracker, frames, extra, stamp0=0.0, dt=0.0625):
    """A static pallet face at (3, 0) facing the sensor (yaw pi) read every frame, plus
    `extra(i)` further detections in frame i; returns the tracker's tracks after it."""
    for i in range(frames):
        dets = [Detection(0.9, 3.0 + 0.01 * ((i % 3) - 1), 0.0, math.pi)] + extra(i)
        tracker.step(dets, stamp0 + i * dt)
    return tracker.all_tracks()


def test_block_rows_behind_a_confirmed_face_are_the_same_pallet():
    # the detector also fires on the pallet's middle and back block rows (0.53 and 1.06 m
    # behind the face, same yaw): with the footprint rule they neither start tracks nor
    # pull the face's track; without it each row becomes a confirmed duplicate
    rows = lambda i: [Detection(0.85, 3.53, 0.02, math.pi), Detection(0.8, 4.06, -0.02, math.pi)] if i >= 12 else []
    tracks = _face_stream(Tracker(TrackerConfig()), 40, rows)
    confirmed = [t for t in tracks if t.confirmed_stamp is not None]
    assert len(confirmed) == 1 and len(tracks) == 1
    assert abs(confirmed[0].pose_fixed[0] - 3.0) < 0.05
    off = _face_stream(Tracker(TrackerConfig(same_pallet_depth=0.0)), 40, rows)
    assert len([t for t in off if t.confirmed_stamp is not None]) == 3


def test_footprint_rule_keeps_neighbours_and_pallets_in_front():
    # a pallet beside the face (a storage row, 1 m to the side) and one in front of it are
    # other pallets: both still confirmed
    others = lambda i: [Detection(0.9, 3.0, 1.0, math.pi), Detection(0.9, 2.0, 0.0, math.pi)] if i >= 12 else []
    tracks = _face_stream(Tracker(TrackerConfig()), 40, others)
    assert len([t for t in tracks if t.confirmed_stamp is not None]) == 3


def test_footprint_rule_needs_a_confirmed_track_with_yaw():
    # before the face is confirmed (or without yaw) nothing is dropped: two candidates
    tr = Tracker(TrackerConfig())
    for i in range(5):
        tr.step([Detection(0.9, 3.0, 0.0, None), Detection(0.9, 3.6, 0.0, None)], i * 0.0625)
    assert len(tr.tracks) == 2
    with pytest.raises(ConfigError):
        TrackerConfig(same_pallet_depth=-1.0)


def test_confirmed_first_keeps_a_confirmed_pallet_from_being_starved():
    # a confirmed static pallet (sensor frame, 4 Hz); a weak detection 0.4 m beside it
    # starts a candidate, whose covariance is large; the pallet's next detections jitter
    # 0.15 m towards it. The plain assignment (least Mahalanobis distance) gives one of
    # them to the uncertain candidate; confirmed_first keeps every read on the pallet
    def stream(cfg):
        tr = Tracker(cfg)
        for k in range(16):
            dets = [det(2.0, -0.15 if k >= 12 else 0.0, np.pi, 0.9)]
            if k == 11:
                dets.append(det(2.0, -0.4, np.pi, 0.3))
            tr.step(dets, 0.25 * k)
        return [(t.id, t.state, t.reads) for t in tr.all_tracks()]
    iso = dict(slide_std=0.0, gate_across=0.0)  # the isotropic gate (the face-frame gate is tested apart)
    assert stream(TrackerConfig(confirmed_first=True, **iso)) == [(1, "confirmed", 16), (2, "expired", 1)]
    assert stream(TrackerConfig(**iso)) == [(1, "confirmed", 15), (2, "candidate", 2)]


# -- issue 5: face-frame gate, remembered footprints, the default decision --------------
def test_face_distances_are_the_mahalanobis_distance_with_slide_along_the_face():
    rng = np.random.default_rng(7)
    z = np.array([[2.0, 3.0, -1.0], [0.5, -1.0, 2.0], [0.4, np.pi - 0.1, 0.0]])
    has_yaw = np.array([True, True, False])
    s = kalman.initial(z, has_yaw, 0.1, 0.1, 1.0, 0.5)
    s = kalman.predict(s, 0.3, 1.0, 1.0)
    zx, zy = rng.uniform(-2, 4, 5), rng.uniform(-2, 3, 5)
    np.testing.assert_array_equal(s[6], s[7])  # the x and y blocks stay equal: what face_distances uses
    d2, e2, across2 = kalman.face_distances(s, has_yaw, zx, zy, 0.01, 0.25 ** 2)
    for i in range(3):
        t = np.array([-np.sin(s[2, i]), np.cos(s[2, i])])
        cov = np.diag([s[6, i] + 0.01, s[7, i] + 0.01]) + (0.25 ** 2 if has_yaw[i] else 0.0) * np.outer(t, t)
        for j in range(5):
            nu = np.array([zx[j] - s[0, i], zy[j] - s[1, i]])
            assert d2[i, j] == pytest.approx(nu @ np.linalg.solve(cov, nu), rel=1e-9)
            assert e2[i, j] == pytest.approx(nu @ nu)
            across = nu @ [np.cos(s[2, i]), np.sin(s[2, i])] if has_yaw[i] else 0.0
            assert across2[i, j] == pytest.approx(across ** 2, abs=1e-12)
    plain, _ = kalman.distances(s, zx, zy, 0.01)
    np.testing.assert_allclose(kalman.face_distances(s, has_yaw, zx, zy, 0.01, 0.0)[0], plain)


def _slide_stream(config, jump):
    """A face at (2, 0) facing the sensor (yaw pi: the face line runs along y), read at
    4 Hz; in frame 6 the detection is displaced by `jump` (dx, dy), then back."""
    tr = Tracker(config)
    for k in range(10):
        dx, dy = jump if k == 6 else (0.0, 0.0)
        tr.step([det(2.0 + dx, 0.0 + dy, np.pi, 0.9)], 0.25 * k)
    return tr.all_tracks()


def test_a_face_slid_by_a_block_along_its_line_stays_one_track():
    # the lines detector on PDT: the face centre jumps a block (0.56-0.68 m) along the face
    assert len(_slide_stream(TrackerConfig(), (0.0, 0.6))) == 1
    # the isotropic gate (the previous default) breaks the track there
    assert len(_slide_stream(TrackerConfig(slide_std=0.0, gate_across=0.0), (0.0, 0.6))) == 2
    # off the face line by as much is not the face: a second track
    assert len(_slide_stream(TrackerConfig(), (-0.6, 0.0))) == 2
    # gate_across alone: 0.35 m in front of the face passes the Mahalanobis gate of a
    # settled track only without it
    assert len(_slide_stream(TrackerConfig(gate_across=0.3), (-0.35, 0.0))) == 2
    assert len(_slide_stream(TrackerConfig(gate_across=0.0, gate_chi2=20.0), (-0.35, 0.0))) == 1
    with pytest.raises(ConfigError):
        TrackerConfig(slide_std=-0.1)


def test_remembered_footprint_drops_block_rows_after_the_face_track_expired():
    # fixed frame: the face is read for 2 s and confirmed, then no longer seen (the
    # vehicle beside it), while its middle block row (0.53 m behind) still is: without
    # memory the row becomes a confirmed pallet of its own
    def stream(config, pose=np.zeros(3)):
        tr = Tracker(config)
        for i in range(80):
            t = i * 0.0625
            dets = [Detection(0.95, 3.0, 0.0, math.pi)] if i < 32 else [Detection(0.9, 3.53, 0.0, math.pi)]
            tr.step(dets, t, sensor_pose=pose)
        return [t for t in tr.all_tracks() if t.confirmed_stamp is not None]
    assert len(stream(TrackerConfig())) == 1
    assert len(stream(TrackerConfig(same_pallet_memory=0.0))) == 2
    assert len(stream(TrackerConfig(same_pallet_memory=1.0))) == 2   # remembered 1 s only
    # in the sensor frame a pallet does not stay where it was seen: nothing is remembered
    assert len(stream(TrackerConfig(), pose=None)) == 2
    with pytest.raises(ConfigError):
        TrackerConfig(same_pallet_memory=-1.0)


def test_default_decision_is_the_papers_rule_with_the_papers_values():
    c = TrackerConfig()
    assert c.decision == "paper"
    assert (c.window, c.min_reads, c.accept, c.reject, c.timeout, c.nms_overlap) == (6, 10, 0.6, 0.35, 0.6, 0.3)
    assert c.min_reads_inclusive is True


def test_sprt_score_model_beta_shapes():
    from pallet_bench.tracking.decision import SPRTRule

    a, b, pd1, pd0 = 4.0, 2.0, 0.9, 0.8
    rule = SPRTRule(0.01, 0.01, pd1, pd0, 0.02, a, b)
    s = np.array([0.1, 0.5, 0.8, 0.95])
    expected = np.log(pd1 * a * s ** (a - 1)) - np.log(pd0 * b * (1 - s) ** (b - 1))
    np.testing.assert_allclose(rule.read_llr(s), expected)
    classic = SPRTRule(0.01, 0.01, pd1, pd0, 0.02)
    np.testing.assert_allclose(classic.read_llr(s), np.log(pd1 / pd0) + np.log(s / (1 - s)))
    # SPRT's defaults: a persistent middling score (block rows: 0.55) is clutter, never a
    # pallet, while a face read at 0.95 (+3.65 per read) is confirmed at its second read
    sprt = TrackerConfig(decision="sprt")
    states = run_stream(Tracker(sprt), [0.55] * 30)   # -0.18 per read
    assert "confirmed" not in states and states[-1] == "rejected"
    assert run_stream(Tracker(sprt), [0.95] * 4).index("confirmed") == 1
    # with the classic pair (2s / 2(1 - s), pd_clutter 0.5) the same 0.55 reads confirm
    classic_cfg = TrackerConfig(decision="sprt", sprt_pd_clutter=0.5, sprt_pallet_shape=2.0)
    assert "confirmed" in run_stream(Tracker(classic_cfg), [0.55] * 12)
    with pytest.raises(ConfigError):
        TrackerConfig(sprt_pallet_shape=0.5)


def test_speed_bench_runs_on_a_synthetic_and_a_replayed_stream(capsys):
    """`python -m pallet_bench.tracking.bench` and its `--replay` mode (the step's cost
    on real detections, alone and between detector calls) run and report positive times;
    a bad dataset is one error line."""
    from pallet_bench.tracking import bench

    syn = bench.run(tracks=3, frames=50)
    assert syn["tracks_alive_mean"] == 3 and syn["ms_per_frame_median"] > 0
    rep = bench.replay("sim:smoke", "lines", sequences=2)
    assert rep["sequences"] == 2 and rep["frames"] > 0 and rep["tracks_alive_mean"] > 0
    assert rep["ms_per_step_median_replayed"] > 0 and rep["ms_per_step_median_between_detections"] > 0
    assert bench.main(["--replay", "sim:nosuch"]) == 2
    assert "unknown suite" in capsys.readouterr().err
