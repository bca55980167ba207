"""The tracker's fast paths give the very numbers of the plain formulas they replace
(bit for bit: the references below are the straightforward NumPy expressions)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from pallet_bench import Detection
from pallet_bench.tracking import Tracker, TrackerConfig, kalman
from pallet_bench.tracking.association import assign, nms, nms_rows, spread_apart
from pallet_bench.tracking.decision import PaperRule, SPRTRule


def _tracks(n, seed=0, yaw_every=1):
    rng = np.random.default_rng(seed)
    z = np.vstack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-np.pi, np.pi, n)])
    has_yaw = np.arange(n) % yaw_every == 0
    s = kalman.initial(z, has_yaw, 0.1, 0.1, 1.0, 0.5)
    s[3:6] = rng.normal(0, 0.5, (3, n))
    return kalman.predict(s, 0.25, 1.0, 1.0), has_yaw, rng


def _update_reference(s, z, has_yaw, r):
    """The row-by-row update the block form replaces."""
    wrap = kalman.wrap
    p00, p01 = s[6:9], s[9:12]
    nu = z - s[0:3]
    nu[2] = wrap(nu[2])
    sv = p00 + r
    k0, k1 = p00 / sv, p01 / sv
    k0[2] *= has_yaw
    k1[2] *= has_yaw
    s[0:3] += k0 * nu
    s[3:6] += k1 * nu
    s[2] = wrap(s[2])
    s[12:15] -= k1 * p01
    a = 1.0 - k0
    s[9:12] *= a
    s[6:9] *= a
    return s


def test_update_block_form_is_the_row_formulas_exactly():
    r = np.array([[0.01], [0.01], [0.01]])
    for n, yaw_every in ((20, 1), (7, 3)):
        s, _, rng = _tracks(n, yaw_every=yaw_every)
        z = s[0:3] + rng.normal(0, 0.3, (3, n))
        z[2] = kalman.wrap(z[2] + 3.0)   # innovations beyond pi: the wrap matters
        hy = rng.random(n) < 0.7
        ref = _update_reference(s.copy(), z, hy, r)
        np.testing.assert_array_equal(kalman.update(s.copy(), z, hy, r), ref)
        np.testing.assert_array_equal(kalman.update(s.copy(), z, hy, np.repeat(r, n, axis=1)), ref)
        all_ref = _update_reference(s.copy(), z, np.ones(n, bool), r)
        np.testing.assert_array_equal(kalman.update(s.copy(), z, None, r), all_ref)
        wide = np.zeros((15, 2 * n))
        wide[:, ::2] = s
        view = wide[:, ::2]   # not contiguous: updated through a copy, written back
        kalman.update(view, z, hy, r)
        np.testing.assert_array_equal(wide[:, ::2], ref)


def test_predict_with_spread_b_is_the_broadcast_sum_exactly():
    s, _, _ = _tracks(20)
    a, b = kalman.predict_map(0.25, 1.0, 1.0)
    ref = a @ s + b
    ref[2] = kalman.wrap(ref[2])
    np.testing.assert_array_equal(kalman.predict_affine(s, a, b), ref)
    np.testing.assert_array_equal(kalman.predict_affine(s, a, np.repeat(b, 20, axis=1)), ref)
    np.testing.assert_array_equal(kalman.predict(s, 0.25, 1.0, 1.0), ref)


def test_face_distances_are_the_broadcast_formulas_exactly():
    for yaw_every in (1, 3):
        s, has_yaw, rng = _tracks(12, seed=3, yaw_every=yaw_every)
        zx, zy = rng.uniform(-5, 5, 9), rng.uniform(-5, 5, 9)
        pos_var, slide_var = 0.01, 0.0625
        # the broadcasting expressions of the tracker before its per-call tuning
        dx, dy = zx[None, :] - s[0, :, None], zy[None, :] - s[1, :, None]
        across = dx * np.cos(s[2])[:, None] + dy * np.sin(s[2])[:, None]
        p = s[6] + pos_var
        v = np.where(has_yaw, slide_var, 0.0) if yaw_every > 1 else slide_var
        a2, e2 = across * across, dx * dx + dy * dy
        iq = 1.0 / (p + v)
        d2 = e2 * iq[:, None] + a2 * (1.0 / p - iq)[:, None]
        got = kalman.face_distances(s, has_yaw, zx, zy, pos_var, slide_var)
        for g, want in zip(got, (d2, e2, a2 * has_yaw[:, None])):
            np.testing.assert_array_equal(g, want)
        de, a2z = kalman.face_distances_z(s, has_yaw, np.vstack([zx, zy, zx]), np.array(pos_var),
                                          np.array(slide_var))
        np.testing.assert_array_equal(de[0], d2)
        np.testing.assert_array_equal(de[1], e2)
        np.testing.assert_array_equal(a2z, a2 * has_yaw[:, None])


def test_nms_rows_none_when_all_kept_and_nms_otherwise():
    far = np.array([[0.0, 1.0, 2.0], [0.0, 0.0, 0.0], [0.1, 0.2, 0.3]])
    assert nms_rows(far, np.array([0.5, 0.6, 0.7]), 0.35) is None
    assert nms(far[:2].T, np.array([0.5, 0.6, 0.7]), 0.35).tolist() == [0, 1, 2]
    near = np.array([[2.0, 2.2, 2.0], [0.0, 0.0, 0.6]])
    scores = np.array([0.5, 0.9, 0.8])
    assert nms_rows(near, scores, 0.35).tolist() == nms(near.T, scores, 0.35).tolist() == [1, 2]
    assert nms_rows(near[:, :1], scores[:1], 0.35) is None


def test_assign_shortcut_gives_the_solvers_pairs_on_uncontested_gates():
    rng = np.random.default_rng(5)
    for _ in range(50):
        n, m = rng.integers(1, 12, 2)
        cost = rng.uniform(0, 9, (n, m))
        allowed = np.zeros((n, m), bool)
        k = int(rng.integers(0, min(n, m) + 1))
        allowed[rng.permutation(n)[:k], rng.permutation(m)[:k]] = True   # at most one per row and column
        rows, cols = assign(cost, allowed)
        assert np.all(np.diff(rows) > 0)
        big = 1.0 + 2.0 * min(n, m) * (cost[allowed].max() if k else 0.0)
        r2, c2 = linear_sum_assignment(np.where(allowed, cost, big))
        ok = allowed[r2, c2]
        assert sorted(zip(rows.tolist(), cols.tolist())) == sorted(zip(r2[ok].tolist(), c2[ok].tolist()))


def test_paper_rule_all_read_path_fills_the_same_slots():
    rule = PaperRule(window=4, min_reads=3, accept=0.6, reject=0.35)
    rng = np.random.default_rng(2)
    rule.add(rng.random(3))
    rule.observe(np.array([0, 2]), rng.random(2), np.array([1]))   # the general path: track 1 missed
    ring, reads = rule.ring.copy(), rule.reads.copy()
    for _ in range(6):
        scores = rng.random(3)
        rule.observe(np.arange(3), scores, np.zeros(0, np.intp))     # every track read
        ring[np.arange(3), reads % 4] = scores
        reads += 1
        np.testing.assert_array_equal(rule.ring, ring)
        np.testing.assert_array_equal(rule.reads, reads)


def test_sprt_read_llr_is_the_formula_exactly():
    s = np.array([0.0, 0.01, 0.3, 0.574, 0.9, 0.99, 1.0])
    for b in (2.0, 3.0):
        rule = SPRTRule(0.01, 0.01, 0.9, 0.8, 0.02, 4.0, b)
        c = np.minimum(np.maximum(s, rule.clip), 1.0 - rule.clip)
        np.testing.assert_array_equal(rule.read_llr(s), rule.hit_bias + rule.a1 * np.log(c) - rule.b1 * np.log1p(-c))


def test_sensor_pose_as_array_list_or_column_tracks_the_same():
    rng = np.random.default_rng(4)
    frames = [[Detection(0.9, 3.0 + rng.normal(0, 0.02), 1.0, 0.2), Detection(0.8, 5.0, -2.0, None)]
              for _ in range(12)]
    poses = [(0.1 * k, 0.05 * k, 0.02 * k) for k in range(12)]
    out = []
    for form in (np.array, list, lambda p: np.array(p).reshape(3, 1), lambda p: np.array(p, np.float32)):
        tr = Tracker(TrackerConfig(decision="sprt"))
        snaps = [repr(tr.step(d, 0.25 * k, form(p)) and tr.snapshots()) for k, (d, p) in enumerate(zip(frames, poses))]
        out.append((snaps, [t.to_json() for t in tr.all_tracks()]))
    assert out[0] == out[1] == out[2]
    assert out[3][1][0]["reads"] == out[0][1][0]["reads"]   # float32 poses: rounded, tracked alike


def test_spread_apart_only_when_nms_keeps_every_point():
    rng = np.random.default_rng(11)
    r, apart = 0.35, 0
    for trial in range(300):
        m = int(rng.integers(1, 25))
        pts = np.vstack([rng.uniform(-3, 3, m), rng.uniform(-4, 4, m)])
        if trial % 3 == 0:   # y exactly a radius apart (the boundary), x anywhere
            pts[1] = np.arange(m) * r + rng.integers(-3, 3)
        if trial % 7 == 0:
            pts[int(rng.integers(2)), int(rng.integers(m))] = np.nan
        if spread_apart(pts[1], np.array(r)):
            apart += 1
            # every pair at least r apart in y: NMS keeps all (or, with a NaN point, keeps
            # all through its general path)
            keep = nms_rows(pts, rng.random(m), r)
            assert keep is None or sorted(keep.tolist()) == list(range(m))
    assert apart > 30   # the shortcut was taken often enough to mean something
    assert spread_apart(np.array([0.0, 0.35, 0.7]), 0.35)
    assert not spread_apart(np.array([0.0, 0.3499, 0.7]), 0.35)
    assert not spread_apart(np.array([0.0, 1.0]), 0.0)   # radius 0: NMS decides


def test_assign_flat_shortcut_falls_back_when_a_row_holds_two_pairs():
    cost = np.array([[1.0, 2.0, 9.0], [9.0, 9.0, 9.0], [9.0, 9.0, 0.5]])
    allowed = np.array([[True, True, False], [False, False, False], [False, False, True]])
    rows, cols = assign(cost, allowed)   # 3 allowed pairs for 3 rows, but row 0 has two
    assert rows.tolist() == [0, 2] and cols.tolist() == [0, 2]
    rows, cols = assign(cost, np.eye(3, dtype=bool)[[2, 0, 1]])
    assert rows.tolist() == [0, 1, 2] and cols.tolist() == [2, 0, 1]


def test_predict_into_views_and_update_with_views_are_the_plain_ones_exactly():
    s, _, rng = _tracks(20, seed=8)
    a, b = kalman.predict_map(0.25, 2.0, 2.0)
    sv = kalman.StateViews(np.empty_like(s))
    assert kalman.predict_affine(s, a, b, sv) is sv.s
    np.testing.assert_array_equal(sv.s, kalman.predict_affine(s, a, b))
    z = sv.s[0:3] + rng.normal(0, 0.3, (3, 20))
    r = np.repeat(np.array([[0.01], [0.01], [0.01]]), 20, axis=1)
    ref = kalman.update(sv.s.copy(), z, None, r)
    k = kalman.gain(sv.s, sv.s[6:9] + r)
    plain = kalman.update_with_gain(sv.s.copy(), z, k)
    np.testing.assert_array_equal(plain, ref)
    kalman.update_with_gain(sv.s, z, k, None, sv)
    np.testing.assert_array_equal(sv.s, ref)


def test_face_buffers_reused_give_fresh_results():
    fb = kalman.FaceBuffers(12, 9)
    for seed in (3, 4):
        s, has_yaw, rng = _tracks(12, seed=seed)
        z = np.vstack([rng.uniform(-5, 5, 9), rng.uniform(-5, 5, 9)])
        w = kalman.face_weights(s[6] + 0.01, has_yaw, np.array(0.0625))
        fresh = kalman.face_distances_rows(s[0:2], s[2], w, z)
        kalman.face_distances_rows(s[0:2], s[2], w, z, fb)
        for row in (kalman.A2_ROW, kalman.E2_ROW, kalman.D2_ROW):
            np.testing.assert_array_equal(fb.buf[row], fresh.buf[row])


def _steady_stream(frames, n=8, seed=6, yaw=True):
    rng = np.random.default_rng(seed)
    truth = np.column_stack([rng.uniform(1, 12, n), np.arange(n) * 1.5, rng.uniform(-np.pi, np.pi, n)])
    return [[Detection(float(rng.uniform(0.7, 0.95)), float(x + rng.normal(0, 0.02)), float(y + rng.normal(0, 0.02)),
                       float(a + rng.normal(0, 0.03)) if yaw else None) for x, y, a in truth] for _ in range(frames)]


def test_remembered_covariance_terms_give_the_computed_ones_exactly(monkeypatch):
    """A steady stream: the covariance settles on a bit-exact fixed point or two-step
    cycle, after which the tracker reuses the gate weights, gain and updated covariance;
    every step equals a tracker that computes them each time (its memory emptied)."""
    calls = []
    real_gain = kalman.gain
    monkeypatch.setattr(kalman, "gain", lambda *a: calls.append(1) or real_gain(*a))
    for pose in (None, np.array([0.5, -0.2, 0.1])):
        for decision in ("paper", "sprt"):
            calls.clear()
            fast, plain = Tracker(TrackerConfig(decision=decision)), Tracker(TrackerConfig(decision=decision))
            frames = _steady_stream(120)
            for k, dets in enumerate(frames):
                plain._cov_memo.clear()
                a, b = fast.step(dets, 0.25 * k, pose), plain.step(dets, 0.25 * k, pose)
                assert [t.id for t in a] == [t.id for t in b]
                assert fast._s.tobytes() == plain._s.tobytes()
                assert repr(fast.snapshots()) == repr(plain.snapshots())
            fast_calls = len(calls) - (len(frames) - 1)   # plain computes the gain every step
            assert fast_calls < len(frames) // 2, fast_calls


def test_measurements_convert_like_np_array():
    from fractions import Fraction

    dets = [Detection(0.9, 1, 2.0, None), Detection(np.float32(0.7), np.float64(3.5), Fraction(1, 3), np.float32(0.2)),
            Detection(True, 5.0, -1.0, 0.5)]
    ref = np.array([[d.x for d in dets], [d.y for d in dets], [d.yaw for d in dets], [d.score for d in dets]], float)
    tr = Tracker(TrackerConfig(nms_overlap=1.0))
    z, has_yaw, score, all_yaw = tr._measurements(dets)
    assert has_yaw.tolist() == [False, True, True] and not all_yaw
    ref[2, 0] = 0.0
    np.testing.assert_array_equal(z, ref[:3])
    np.testing.assert_array_equal(score, ref[3])


def test_history_of_a_track_born_in_a_predicted_frame():
    """Births add columns after the predict wrote its buffer: the step's log entry must
    hold every live track (the buffer the predict wrote has only the old ones)."""
    tr = Tracker(TrackerConfig())
    tr.step([Detection(0.9, 2.0, 0.0, 0.1)], 0.0)
    tr.step([Detection(0.9, 2.0, 0.0, 0.1)], 0.25)
    tracks = tr.step([Detection(0.9, 2.0, 0.0, 0.1), Detection(0.8, 5.0, 3.0, None)], 0.5)
    born = tracks[-1]
    assert born.history == [(0.5, 5.0, 3.0, None)]
    assert [h[0] for h in tracks[0].history] == [0.0, 0.25, 0.5]


def test_doubles_convert_and_fail_like_fromiter():
    """struct packs what has a float value; everything else goes through np.fromiter:
    the same values bit for bit, the same errors."""
    from decimal import Decimal
    from fractions import Fraction

    from pallet_bench.tracking.tracker import _doubles

    class Floaty:
        def __float__(self):
            return 0.1

    class Indexy:
        def __index__(self):
            return 7

    values = [0.3, -0.0, float("nan"), float("inf"), 2 ** 53 + 1, 2 ** 64 + 1, -10 ** 300, True, np.True_,
              np.float32(0.1), np.float16(0.1), np.longdouble("0.1"), np.int8(-3), np.uint64(2 ** 64 - 1),
              np.array(np.float32(0.3)), Fraction(1, 3), Decimal("0.1"), Decimal("NaN"), Floaty(), Indexy(),
              None, "1.5", b"2.5"]
    for v in values:
        for row in ([v], [1.0, v, 2.0]):
            got, want = _doubles(row), np.fromiter(row, float, len(row))
            assert got.tobytes() == want.tobytes(), v
            assert got.flags.writeable   # _measurements zeroes NaN yaws in place
    for bad in (np.array([1.5]), [1.0], 1 + 0j, 10 ** 400, object()):
        with pytest.raises(Exception) as got:
            _doubles([1.0, bad])
        with pytest.raises(Exception) as want:
            np.fromiter([1.0, bad], float, 2)
        assert got.type is want.type, bad


def test_measurements_with_nan_yaw_floats():
    """A NaN yaw given as a float (no None: the struct path) is a detection without yaw."""
    tr = Tracker(TrackerConfig())
    z, has_yaw, score, all_yaw = tr._measurements([Detection(0.9, 1.0, 2.0, float("nan")), Detection(0.8, 3.0, 4.0, 0.5)])
    assert has_yaw.tolist() == [False, True] and not all_yaw
    np.testing.assert_array_equal(z, [[1.0, 3.0], [2.0, 4.0], [0.0, 0.5]])


def test_spread_apart_is_the_sorted_gap_formula():
    """The Python loop against the NumPy formula it replaced: the same answer without NaN,
    False (NMS decides) with one."""
    def numpy_formula(v, radius):
        u = np.sort(v)
        return not np.count_nonzero(u[1:] - u[:-1] < radius)

    rng = np.random.default_rng(12)
    for trial in range(2000):
        m = int(rng.integers(2, 25))
        v = rng.uniform(-4, 4, m)
        if trial % 3 == 0:
            v = rng.permutation(np.arange(m) * 0.35 + rng.integers(-3, 3))   # gaps of exactly the radius
        if trial % 5 == 0:
            v = np.round(v, 1)   # ties and gaps near the radius
        if trial % 7 == 0:
            v[int(rng.integers(m))] = np.nan
        if np.isnan(v).any():
            assert not spread_apart(v, 0.35)
        else:
            assert spread_apart(v, 0.35) == numpy_formula(v, 0.35), v.tolist()
    # no point, or one: nothing to suppress, as the formula says (the loop read u[0] of [])
    for v in (np.zeros(0), np.array([1.0])):
        assert spread_apart(v, 0.35) is True and numpy_formula(v, 0.35)


def test_assign_one_to_one_check_is_the_min_max_set_test():
    """The shortcut's set-and-subset test against the min / max / set test it replaced, on
    flat index sets with one index per row, two in a row, or one outside."""
    from pallet_bench.tracking.association import _grid

    rng = np.random.default_rng(13)
    for _ in range(3000):
        n, m = (int(v) for v in rng.integers(1, 9, 2))
        flat = np.sort(rng.choice(n * m, size=min(n, n * m), replace=False)) if rng.random() < 0.5 else \
            np.arange(n) * m + rng.integers(0, m, n)
        offsets, rows, _, columns = _grid(n, m)
        cols = flat - offsets
        cl = cols.tolist()
        old = min(cl) >= 0 and max(cl) < m and len(set(cl)) == n
        taken = set(cl)
        assert (len(taken) == n and taken <= columns) == old
        allowed = np.zeros(n * m, bool)
        allowed[flat] = True
        r, c = assign(np.ones((n, m)), allowed.reshape(n, m))
        if old:
            assert r.tolist() == list(range(n)) and c.tolist() == cl
            assert (c is r) == (cl == list(range(n)))   # the in-order case: cols is rows
    assert not rows.flags.writeable and not offsets.flags.writeable


def test_detections_in_track_order_skip_the_reordering_exactly(monkeypatch):
    """`assign` returns cols as rows itself when track k took detection k; the step then
    uses z and the scores as they are: the same as taking them in that order."""
    import pallet_bench.tracking.tracker as tracker_module

    real_assign = tracker_module.assign
    for pose in (None, np.array([0.5, -0.2, 0.1])):
        for decision in ("paper", "sprt"):
            frames = _steady_stream(60)
            in_order = []
            monkeypatch.setattr(tracker_module, "assign",
                                lambda *a: (lambda rc: in_order.append(rc[1] is rc[0]) or rc)(real_assign(*a)))
            fast = Tracker(TrackerConfig(decision=decision))
            fast_runs = [(repr(fast.step(d, 0.25 * k, pose)), fast._s.tobytes()) for k, d in enumerate(frames)]
            assert sum(in_order) == len(frames) - 1   # every frame after the first, in order
            # the same stream with the columns always copied: never `cols is rows`
            monkeypatch.setattr(tracker_module, "assign", lambda *a: tuple(np.array(v) for v in real_assign(*a)))
            plain = Tracker(TrackerConfig(decision=decision))
            plain_runs = [(repr(plain.step(d, 0.25 * k, pose)), plain._s.tobytes()) for k, d in enumerate(frames)]
            monkeypatch.setattr(tracker_module, "assign", real_assign)
            assert fast_runs == plain_runs
            assert repr(fast.snapshots()) == repr(plain.snapshots())


def test_sprt_clip_ufunc_is_maximum_then_minimum():
    from pallet_bench.tracking.decision import _clip

    rng = np.random.default_rng(14)
    lo, hi = np.array(0.02), np.array(0.98)
    x = np.concatenate([rng.uniform(-0.5, 1.5, 5000), [np.nan, np.inf, -np.inf, 0.0, -0.0, 0.02, 0.98,
                                                      np.nextafter(0.02, 0), np.nextafter(0.98, 1)]])
    assert _clip(x, lo, hi).tobytes() == np.minimum(np.maximum(x, lo), hi).tobytes()
    rule = SPRTRule(0.01, 0.01, 0.9, 0.8, 0.02, 4.0, 2.0)
    c = np.minimum(np.maximum(x, rule.clip), 1.0 - rule.clip)
    ref = rule.hit_bias + rule.a1 * np.log(c) - rule.b1 * np.log1p(-c)
    assert rule.read_llr(x).tobytes() == ref.tobytes()


@pytest.mark.parametrize("inclusive", [True, False])
def test_paper_verdict_among_is_the_masked_verdict(inclusive):
    """verdict(among) == verdict() where among, PENDING elsewhere; None (no confidence
    computed) only when nobody in `among` has N_minRead reads, i.e. all of them PENDING."""
    rng = np.random.default_rng(3)
    nones = 0
    for _ in range(300):
        n = int(rng.integers(1, 8))
        rule = PaperRule(6, 10, 0.6, 0.35, inclusive)
        rule.add(rng.uniform(0, 1, n))
        for _ in range(int(rng.integers(0, 14))):
            rows = np.flatnonzero(rng.random(n) < 0.7)
            rule.observe(rows, rng.uniform(0, 1, rows.size), np.setdiff1d(np.arange(n), rows))
        among = rng.random(n) < 0.6
        full = np.where(among, rule.verdict(), 0).astype(np.int8)
        got = rule.verdict(among.copy())
        if got is None:
            nones += 1
            assert not full.any()
            assert not (among & (rule.reads >= 10 if inclusive else rule.reads > 10)).any()
        else:
            assert got.dtype == np.int8 and got.tolist() == full.tolist()
    assert 0 < nones < 300


def test_sprt_verdict_among_is_the_masked_verdict():
    rng = np.random.default_rng(4)
    rule = SPRTRule(0.01, 0.01, 0.9, 0.8, 0.02, 4.0, 2.0)
    rule.add(rng.uniform(0, 1, 40))
    for _ in range(8):
        rows = np.flatnonzero(rng.random(40) < 0.7)
        rule.observe(rows, rng.uniform(0, 1, rows.size), np.setdiff1d(np.arange(40), rows))
    among = rng.random(40) < 0.5
    full = rule.verdict()
    assert set(full.tolist()) == {-1, 0, 1}
    got = rule.verdict(among)
    assert got.dtype == np.int8 and got.tolist() == np.where(among, full, 0).tolist()


def test_face_gate_ring_flag_is_a_python_bool():
    """The step skips `_inside_confirmed` on `in_ring is False` (a NumPy bool never is)."""
    tr = Tracker(TrackerConfig())
    tr.step([Detection(0.9, 2.0, 0.5, 3.1)], 0.0)
    tr.step([Detection(0.9, 2.0, 0.5, 3.1)], 0.25)
    s = tr._s
    for z, ring in ((np.array([[2.0], [0.5], [3.1]]), False), (np.array([[2.6], [0.5], [3.1]]), True)):
        in_ring = tr._face_gate_terms(s, z)[4]
        assert type(in_ring) is bool and in_ring is ring


# -- the small-frame path (`Tracker._step_small`, Python floats) against the vector path --

def _world_stream(seed, frames=260, fixed=True):
    """Frames (detections in the sensor frame, stamp, sensor pose or None) of a vehicle
    driving and turning past static pallets seen for a while each (births, misses,
    timeouts), one pallet carried at 0.5 m/s, two crossing each other, low-scored
    clutter (rejections), a face's block row 0.53 m behind it (the footprint rule),
    near-duplicates (NMS), detections without yaw (None and NaN), a repeated stamp
    (dt 0), a gap (every track expires), and now and then more detections than the
    small path takes."""
    rng = np.random.default_rng(seed)
    k_static = int(rng.integers(1, 4))
    static = np.column_stack([rng.uniform(2, 12, k_static), rng.uniform(-4, 4, k_static),
                              rng.uniform(-np.pi, np.pi, k_static)])
    spans = [(a, a + int(rng.integers(20, 120))) for a in rng.integers(0, frames, k_static).tolist()]
    out, stamp = [], 0.0
    for k in range(frames):
        stamp += 0.0 if k % 97 == 50 else (0.9 if k == frames // 2 else 1 / 16)
        pose = np.array([0.03 * k, 0.01 * k, 0.004 * k])
        world = [tuple(p) for p, (a, b) in zip(static, spans) if a <= k <= b and rng.random() < 0.85]
        if 40 <= k < 120:   # carried: 0.5 m/s along x
            world.append((3.0 + 0.5 * (k - 40) / 16, 1.0, 0.3))
        if 140 <= k < 200:   # two pallets crossing (y from -2 to 2 and back)
            u = (k - 140) / 60
            world += [(6.0, -2.0 + 4.0 * u, 1.2), (6.3, 2.0 - 4.0 * u, -1.9)]
        dets = []
        co, si = np.cos(pose[2]), np.sin(pose[2])
        for x, y, yaw in world:
            dx, dy = x - pose[0], y - pose[1]
            lx, ly = co * dx + si * dy + rng.normal(0, 0.03), -si * dx + co * dy + rng.normal(0, 0.03)
            lyaw = float(kalman.wrap(yaw - pose[2] + rng.normal(0, 0.05)))
            r = rng.random()
            yv = None if r < 0.08 else (float("nan") if r < 0.12 else lyaw)
            dets.append(Detection(float(rng.uniform(0.55, 0.99)), float(lx), float(ly), yv))
            if rng.random() < 0.1:   # the block row behind the face
                nx, ny = np.cos(lyaw), np.sin(lyaw)
                dets.append(Detection(float(rng.uniform(0.5, 0.9)), float(lx - 0.53 * nx), float(ly - 0.53 * ny), lyaw))
            if rng.random() < 0.05:  # a near-duplicate
                dets.append(Detection(float(rng.uniform(0.3, 0.9)), float(lx + 0.1), float(ly), lyaw))
        for _ in range(int(rng.poisson(0.1))):   # clutter
            dets.append(Detection(float(rng.uniform(0.01, 0.45)), float(rng.uniform(1, 10)),
                                  float(rng.uniform(-5, 5)), float(rng.uniform(-3, 3))))
        rng.shuffle(dets)
        out.append((dets, stamp, pose if fixed else None))
    return out


def _trace(tracker, frames):
    """Everything a user can read from a tracker over the stream, exactly (reprs of floats)."""
    seen = []
    for dets, stamp, pose in frames:
        alive = tracker.step(dets, stamp, pose)
        seen.append(repr((tracker.snapshots(), [t.id for t in tracker.newly_confirmed],
                          [(t.id, t.state, t.x, t.y, t.yaw, t.confidence, t.reads, t.last_read_stamp) for t in alive])))
        seen.append(tracker._s.tobytes())
    seen.append(repr([(t.to_json(), t.confirmed_stamp, t.last_stamp, t.confidence, t.history, tuple(t.pose_fixed))
                      for t in tracker.all_tracks()]))
    return seen


_SMALL_CONFIGS = [{}, {"confirmed_first": True}, {"slide_std": 0.0}, {"gate_across": 0.4},
                  {"same_pallet_depth": 0.0}, {"min_score": 0.3, "min_reads_inclusive": False},
                  {"window": 9, "min_reads": 4}, {"nms_overlap": 1.0, "history_frames": 20}]


@pytest.mark.parametrize("decision", ["paper", "sprt"])
@pytest.mark.parametrize("fixed", [True, False])
def test_small_path_tracks_exactly_as_the_vector_path(decision, fixed, monkeypatch):
    """The same streams through the vector path (small_max 0), the default (small frames
    in floats) and the small path wherever it can: identical snapshots, confirmations,
    track values, filter arrays, histories and final tracks, bit for bit."""
    import pallet_bench.tracking.tracker as tracker_module

    paths = {"small": 0, "vector": 0}   # frames of the default tracker (small_max 4) by path
    real_small, real_vector = tracker_module.Tracker._step_small, tracker_module.Tracker._measurements

    def small(self, *a):
        out = real_small(self, *a)
        paths["small"] += self.small_max == 4 and out is not None
        return out

    def vector(self, *a):
        paths["vector"] += self.small_max == 4
        return real_vector(self, *a)

    monkeypatch.setattr(tracker_module.Tracker, "_step_small", small)
    monkeypatch.setattr(tracker_module.Tracker, "_measurements", vector)
    for seed, extra in enumerate(_SMALL_CONFIGS):
        frames = _world_stream(seed, fixed=fixed)
        cfg = TrackerConfig(decision=decision, **extra)
        traces = []
        for small_max in (0, 4, 64):
            tr = Tracker(cfg)
            tr.small_max = small_max
            traces.append(_trace(tr, frames))
        assert traces[1] == traces[0], (seed, extra)
        assert traces[2] == traces[0], (seed, extra)
    # the default tracker switched between the paths along the streams
    assert paths["small"] > 1200 and paths["vector"] > 20, paths


def test_small_path_falls_back_on_values_numpy_converts():
    """NaN positions or scores, and values struct cannot pack, go to the vector path,
    which then gives what it always gave (the same tracks as without the small path)."""
    frames = [[Detection(0.9, 2.0, 0.5, 0.1)], [Detection(0.9, float("nan"), 0.5, 0.1)],
              [Detection(float("nan"), 2.0, 0.5, 0.1), Detection(0.9, 2.0, 0.5, None)],
              [Detection(0.9, np.float32(2.0), 0.5, 0.1)], [Detection(0.9, "2.0", 0.5, 0.1)], []]
    traces = []
    for small_max in (0, 4):
        tr = Tracker(TrackerConfig())
        tr.small_max = small_max
        traces.append(_trace(tr, [(d, 0.25 * k, None) for k, d in enumerate(frames)]))
    assert traces[0] == traces[1]
    tr = Tracker(TrackerConfig())
    assert tr._small_measurements(frames[1]) is None and tr._small_measurements(frames[4]) is None


def test_nms_values_is_nms_rows():
    from pallet_bench.tracking.association import nms_values

    rng = np.random.default_rng(21)
    for trial in range(3000):
        m = int(rng.integers(1, 9))
        xy = rng.uniform(-1, 1, (2, m)) * (0.3 if trial % 2 else 2.0)
        scores = np.round(rng.uniform(0, 1, m), 1 if trial % 3 == 0 else 6)   # ties sometimes
        got = nms_values(xy[0].tolist(), xy[1].tolist(), scores.tolist(), 0.35)
        want = nms_rows(xy, scores, 0.35)
        assert (got is None) == (want is None) and (got is None or got == want.tolist()), trial


def test_small_path_float_functions_are_numpys():
    """What the small path assumes of this machine's NumPy: float64 cos and sin are the
    math module's, remainder is Python's %, the clip is maximum then minimum, a row of
    fewer than 8 values sums left to right; and the lists the rules give are their
    arrays' values."""
    rng = np.random.default_rng(22)
    a = np.concatenate([rng.uniform(-10, 10, 20000), [0.0, -0.0, np.pi, -np.pi, 2 * np.pi, 1e-300, -1e-300]])
    assert np.cos(a).tolist() == [math.cos(v) for v in a.tolist()]
    assert np.sin(a).tolist() == [math.sin(v) for v in a.tolist()]
    w = a.copy()
    kalman.wrap_in_place(w)
    assert repr(w.tolist()) == repr([(v + math.pi) % (2 * math.pi) - math.pi for v in a.tolist()])
    for window in range(1, 8):
        ring = rng.uniform(0, 1, (50, window))
        sums = []
        for row in ring.tolist():
            total = 0.0
            for v in row:
                total += v
            sums.append(total)
        assert ring.sum(axis=-1).tolist() == sums
    rule = SPRTRule(0.01, 0.01, 0.9, 0.8, 0.02, 4.0, 3.0)
    s = np.concatenate([rng.uniform(-0.2, 1.2, 3000), [0.02, 0.98, 0.0, 1.0]])
    assert rule.read_llr_values(s.tolist()) == rule.read_llr(s).tolist()
    assert [rule.read_llr_values([v])[0] for v in s[:50].tolist()] == rule.read_llr(s[:50]).tolist()
    rule.add(s[:40])
    rule.llr[:3] = [np.nan, 800.0, -800.0]
    assert repr([rule.confidence_of(i) for i in range(40)]) == repr([float(rule.confidence(i)) for i in range(40)])
    paper = PaperRule(6, 10, 0.6, 0.35)
    paper.add(s[:10])
    paper.observe(np.arange(0, 10, 2), s[10:15], np.arange(1, 10, 2))
    assert [paper.confidence_of(i) for i in range(10)] == [float(paper.confidence(i)) for i in range(10)]


def test_small_path_takes_an_infinite_yaw_as_the_vector_path_does():
    """A detection yaw of +-inf (a plug-in's; the runner checks only x, y and score) makes a
    sensor-frame track whose yaw stays inf until a predict wraps it: a second step at the
    same stamp (dt 0) gated it with math.cos(inf), a ValueError, where NumPy's cos gives NaN."""
    inf = float("inf")
    for yaw in (inf, -inf):
        frames = [([Detection(0.9, 2.0, 0.5, yaw)], 0.0, None), ([Detection(0.9, 2.0, 0.5, 0.1)], 0.0, None),
                  ([Detection(0.9, 2.1, 0.5, 0.1)], 0.1, None)]
        traces = []
        with np.errstate(invalid="ignore"):
            for small_max in (0, 4):
                tr = Tracker(TrackerConfig())
                tr.small_max = small_max
                traces.append(_trace(tr, frames))
        assert traces[1] == traces[0]
