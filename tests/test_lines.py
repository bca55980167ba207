"""The `lines` detector's block-width evidence: a row of three block-like things spaced
like a face but with other blocks than a pallet's scores lower than a pallet
(`widths` feature, plugins/pallet_bench_lines/detector.py)."""
from __future__ import annotations

import numpy as np
import pytest

from detector_scenes import clutter_scene, face_pose, pallet_scene, room, scan_of, side_on_pallet
from pallet_bench.pallet import BLOCK_DEPTH, FACE_800, PALLET_LENGTH
from pallet_bench.plugins import load_detector
from pallet_bench.segments import front_view_deg
from pallet_bench_lines.detector import FEATURES, MIN_SCORE, _Beams, block_widths

WIDTHS = FEATURES.index("widths")
ROWS = (0.0, (PALLET_LENGTH - BLOCK_DEPTH) / 2, PALLET_LENGTH - BLOCK_DEPTH)   # block rows behind the face


def block_face(widths, x0=2.0, seed=0, noisy=True):
    """Nine boxes like a pallet facing the sensor (face line x = x0, centre y = 0), its
    three block columns 0.35 m apart with the given widths along the face."""
    w = room()
    for y, width in zip((-0.35, 0.0, 0.35), widths):
        for r in ROWS:
            w.add_box(x0 + r + BLOCK_DEPTH / 2, y, BLOCK_DEPTH, width, 0.0)
    return scan_of(w, seed=seed, noisy=noisy)


def best(det, scan):
    """(score, widths feature) of the best refined hypothesis within 5 cm of the face centre."""
    cfg = det.config
    with np.errstate(all="ignore"):
        beams = _Beams(scan, cfg.max_range).cluster(cfg.jump_min, cfg.jump_ratio)
        c, d, feats, ok = det._candidates(beams, FACE_800)
    near = ok & (np.hypot(c[:, 0] - 2.0, c[:, 1]) < 0.05)
    assert near.any(), "the face was not among the refined hypotheses"
    res = feats[near] @ det._weights
    k = int(np.argmin(res))
    return 1.0 / (1.0 + np.exp(res[k] - cfg.score_offset)), feats[near][k, WIDTHS]


def test_block_widths_runs_and_clean_edges():
    t = np.linspace(-0.45, 0.45, 91)[None, :]           # one beam per cm along the face
    iv = FACE_800.block_intervals()
    inside = ((t[0, :, None] >= iv[:, 0] - 1e-9) & (t[0, :, None] <= iv[:, 1] + 1e-9)).any(axis=1)
    on = inside[None, :].copy()
    behind = ~on
    width, clean = block_widths(t, on, behind, iv, 0.09)
    assert width[0] == pytest.approx(iv[:, 1] - iv[:, 0], abs=0.011)
    assert clean.all()
    # a surface joined on the line beside the first block widens it, up to `reach`
    wide = on.copy()
    wide[0, (t[0] > iv[0, 1]) & (t[0] < iv[0, 1] + 0.2)] = True
    w2, c2 = block_widths(t, wide, ~wide, iv, 0.05)
    assert w2[0, 0] == pytest.approx(0.15, abs=0.011) and not c2[0, 0]
    # an edge whose next beam stops in front (hidden) is not clean; an unseen block is NaN
    hidden = behind.copy()
    hidden[0, np.flatnonzero(inside)[-1] + 1] = False
    off = on.copy()
    off[0, (t[0] > iv[1, 0] - 0.01) & (t[0] < iv[1, 1] + 0.01)] = False
    w3, c3 = block_widths(t, off, hidden & ~off, iv, 0.09)
    assert np.isnan(w3[0, 1]) and not c3[0, 2] and c3[0, 0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wide_end_blocks_score_below_model_blocks(seed):
    """13 cm end blocks (the look-alikes of PDT's Class2 scans show 11-14 cm) against EUR's
    10 / 14.5 / 10 cm: same spacing, same rows behind, lower score and a width cost."""
    _, det = load_detector("lines")
    s_model, w_model = best(det, block_face((0.10, 0.145, 0.10), seed=seed))
    s_wide, w_wide = best(det, block_face((0.13, 0.145, 0.13), seed=seed))
    assert w_model < 0.5 and w_wide > 1.0      # measured: 0 and 1.8-4.7 cm over seeds 0-7
    assert s_wide < s_model


def test_alike_narrow_blocks_cost_nothing():
    """PDT's pallets show three alike 8-9 cm blocks at scan height: the second profile."""
    _, det = load_detector("lines")
    _, w_alike = best(det, block_face((0.085, 0.085, 0.085), noisy=False))
    _, w_mid = best(det, block_face((0.12, 0.12, 0.12), noisy=False))   # neither profile
    assert w_alike < 0.5 and w_mid > 2.0


def test_width_weight_zero_is_the_detector_without_it():
    _, det = load_detector("lines", {"w_widths": 0})
    scan = block_face((0.13, 0.145, 0.13), seed=3)
    s0 = max(d.score for d in det.detect(scan))
    _, full = load_detector("lines")
    assert max(d.score for d in full.detect(scan)) < s0


def test_blocks_ahead_counts_a_row_in_front():
    from pallet_bench.segments import blocks_ahead
    c, d = np.array([[2.0, 0.0]]), np.array([[0.0, 1.0]])   # a face across x = 2 m, facing the sensor
    centres = np.array([-0.35, 0.0, 0.35])
    row = np.array([[2.0 - 0.53, y] for y in centres])      # a row 0.53 m in front (towards the sensor)
    behind = row + [1.06, 0.0]                              # the same row behind the face: the pallet's body
    assert blocks_ahead(row, c, d, centres, 0.53, 0.06).tolist() == [3]
    assert blocks_ahead(behind, c, d, centres, 0.53, 0.06).tolist() == [0]
    assert blocks_ahead(row[:1] + [0.0, 0.05], c, d, centres, 0.53, 0.06).tolist() == [1]
    assert blocks_ahead(row[:1] + [0.0, 0.07], c, d, centres, 0.53, 0.06).tolist() == [0]
    assert blocks_ahead(row, c[:0], d[:0], centres, 0.53, 0.06).shape == (0,)


def test_inner_rows_of_a_side_on_pallet_are_not_faces():
    """The 800 rows behind a pallet's 1200 side (PDT's Class2 look-alikes) are rejected by
    the `ahead` feature and by `inner_view` (the row in front of them is seen beyond
    max_view_deg), each alone (the costs of the pallet behind the face off, which also
    see the last row's empty back): without both the same scenes give faces."""
    behind_off = {"w_inner_empty": 0.0, "w_no_inner": 0.0}
    _, det = load_detector("lines", {})
    _, ahead_only = load_detector("lines", {"inner_view": "false", **behind_off})
    _, view_only = load_detector("lines", {"w_ahead": 0.0, **behind_off})
    _, blind = load_detector("lines", {"w_ahead": 0.0, "inner_view": "false", **behind_off})
    scans = [side_on_pallet(yaw, seed) for yaw in (0.3, -0.5) for seed in (0, 1)]
    for guarded in (det, ahead_only, view_only):
        assert all(max((d.score for d in guarded.detect(s)), default=0.0) < 0.5 for s in scans)
    assert sum(max((d.score for d in blind.detect(s)), default=0.0) >= 0.5 for s in scans) >= 2



def test_front_view_deg():
    """The view angle of the face one row in front of a face, towards the sensor."""
    c, d = np.array([[2.0, 0.0], [2.0, 0.0]]), np.array([[0.0, 1.0], [0.0, -1.0]])   # head-on, either direction
    assert front_view_deg(c, d, 0.53) == pytest.approx([0.0, 0.0], abs=1e-6)
    # a face along the ray at 45 deg to its normal: moved 0.5 m towards the sensor along that normal
    u = np.array([[np.sqrt(0.5), np.sqrt(0.5)]])
    c = np.array([[2.0, 1.0]])
    n = np.array([-u[0, 1], u[0, 0]]) * (-1 if np.dot([-u[0, 1], u[0, 0]], c[0]) > 0 else 1)
    front = c[0] + 0.5 * n
    want = np.degrees(np.arccos(-front @ n / np.hypot(*front)))
    assert front_view_deg(c, u, 0.5)[0] == pytest.approx(want, abs=1e-9)


def test_inner_rows_behind_an_edge_on_row_are_not_reported():
    """`inner_view`: an inner 800 row of a pallet showing its 1200 side, whose outer row
    (the one in front of it) is seen beyond max_view_deg, is not reported; without the
    rule (and the costs of the pallet behind the face, which see the last row's empty
    back) the same scenes give faces."""
    _, det = load_detector("lines")
    _, blind = load_detector("lines", {"inner_view": "false", "w_inner_empty": 0.0, "w_no_inner": 0.0})
    scans = [side_on_pallet(yaw, seed, x0, y0) for x0, y0, yaw in ((1.6, 1.0, 0.2), (2.0, 1.3, 0.2), (1.6, 0.6, -0.3))
             for seed in range(3)]
    assert all(max((d.score for d in det.detect(s)), default=0.0) < 0.05 for s in scans)
    assert sum(max((d.score for d in blind.detect(s)), default=0.0) > 0.1 for s in scans) >= 6


@pytest.mark.parametrize("bearing", [-20.0, 20.0])
def test_inner_view_keeps_oblique_faces(bearing):
    """A pallet face seen at 60 deg (its own face in front, nothing ahead of it) is reported
    the same with and without `inner_view`."""
    _, det = load_detector("lines")
    _, blind = load_detector("lines", {"inner_view": "false"})
    for seed in range(3):
        scan = scan_of(pallet_scene(face_pose(2.5, bearing, 60.0)), seed=seed)
        found = det.detect(scan)
        assert found == blind.detect(scan) and max(d.score for d in found) >= 0.5



# -- the fast paths against plain references ---------------------------------------------

def _unpruned_detections(det, scan):
    """What `detect` reports, from every refined face measured in full (`prune=False`)."""
    cfg = det.config
    with np.errstate(all="ignore"):
        beams = _Beams(scan, cfg.max_range).cluster(cfg.jump_min, cfg.jump_ratio)
        c, d, feats, ok = det._candidates(beams, FACE_800)
        res = np.where(ok, feats @ det._weights, np.inf)
        score = 1.0 / (1.0 + np.exp((res - cfg.score_offset) / cfg.score_scale))
        keep = score >= MIN_SCORE
        return det._suppress(score[keep], c[keep], d[keep])


@pytest.mark.parametrize("scene", ["pallet", "oblique", "side_on", "clutter"])
def test_pruned_widths_and_ahead_change_no_detection(scene):
    """`detect` skips the width and look-ahead measurements of faces already below
    MIN_SCORE without them (they only add to the residual): the same detections as when
    every face is measured."""
    _, det = load_detector("lines")
    scans = {"pallet": lambda s: scan_of(pallet_scene(face_pose(2.5, 10.0, 5.0)), seed=s),
             "oblique": lambda s: scan_of(pallet_scene(face_pose(3.0, -25.0, 40.0)), seed=s),
             "side_on": lambda s: side_on_pallet(0.3, s),
             "clutter": lambda s: scan_of(clutter_scene(), seed=s)}[scene]
    for seed in range(3):
        scan = scans(seed)
        assert det.detect(scan) == _unpruned_detections(det, scan)


def test_block_pair_proposals_match_a_loop_over_pairs():
    """The vectorised pairing against the plain double loop it replaces (same pairs, same
    order, same numbers), on random anchors with some at exactly a block spacing."""
    from pallet_bench.segments import block_pair_proposals
    centres = FACE_800.block_intervals().mean(axis=1)
    rng = np.random.default_rng(4)
    for k in (0, 1, 2, 5, 40):
        anchors = rng.uniform(-2.0, 2.0, (k, 2)) + [3.0, 0.0]
        if k >= 5:
            anchors[1] = anchors[0] + [0.0, 0.35]            # two blocks 0.35 m apart
        cs, ds = [], []
        for a in range(len(centres)):
            for b in range(a + 1, len(centres)):
                for i in range(k):
                    for j in range(i + 1, k):
                        diff = anchors[j] - anchors[i]
                        dist = np.hypot(diff[0], diff[1])
                        if dist < centres[-1] - centres[0] + 0.08 and abs(dist - (centres[b] - centres[a])) < 0.08:
                            u = diff / dist
                            cs.append(0.5 * ((anchors[i] - centres[a] * u) + (anchors[j] - centres[b] * u)))
                            ds.append(u)
        c_ref, d_ref = np.array(cs).reshape(-1, 2), np.array(ds).reshape(-1, 2)
        view_ok = np.abs(c_ref[:, 0] * d_ref[:, 1] - c_ref[:, 1] * d_ref[:, 0]) / np.hypot(*c_ref.T) \
            >= np.cos(np.radians(72.0))
        c, d = block_pair_proposals(anchors, centres, 0.08, 72.0)
        assert np.array_equal(c, c_ref[view_ok]) and np.array_equal(d, d_ref[view_ok])
        if k >= 5:
            assert len(c) > 0


def test_summarize_clusters_matches_a_loop_over_clusters():
    """Counts, ends, centroids and the nearest point (the first beam at the minimum range)
    of every breakpoint cluster, against a per-cluster loop, on scans with gaps and ties."""
    from pallet_bench.segments import breakpoints, summarize_clusters
    rng = np.random.default_rng(5)
    for trial in range(5):
        n = 200
        ranges = np.repeat(rng.uniform(0.5, 6.0, 20), 10) + rng.choice([0.0, 0.01], n)   # ties within clusters
        ranges[rng.random(n) < 0.1] = np.nan
        a = np.radians(-95.0) + np.radians(0.25) * np.arange(n)
        xy = np.stack([ranges * np.cos(a), ranges * np.sin(a)], axis=1)
        spans = breakpoints(xy, np.radians(0.25), 0.1, 3.0)
        cl = summarize_clusters(xy, spans)
        assert [(int(s), int(e)) for s, e in zip(cl.start, cl.stop)] == spans and len(cl) == len(spans)
        for k, (s, e) in enumerate(spans):
            pts = xy[s:e]
            r = np.hypot(pts[:, 0], pts[:, 1])
            assert cl.count[k] == e - s
            assert np.array_equal(cl.first[k], pts[0]) and np.array_equal(cl.last[k], pts[-1])
            assert np.array_equal(cl.nearest[k], pts[int(np.argmin(r))])
            assert np.allclose(cl.centroid[k], pts.mean(axis=0), atol=1e-12)


@pytest.mark.parametrize("margin", [0.008, 0.0005, 0.0])
def test_region_lookup_is_searchsorted(margin):
    """`_features`' table lookup of the face regions gives np.searchsorted's codes for every
    t: on the edges and one ulp either side, far out, NaN and +-inf (a margin of 0 makes
    equal edges: then it is np.searchsorted itself)."""
    from pallet_bench.segments import face_regions
    from pallet_bench_lines.detector import _RegionLookup

    edges, codes = face_regions(FACE_800.block_intervals(), margin, 0.05)
    lookup = _RegionLookup(edges, 4 * codes)
    assert (lookup.table is None) == (margin == 0.0)
    rng = np.random.default_rng(0)
    t = np.concatenate([edges, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf),
                        rng.uniform(-0.6, 0.6, 20000), rng.normal(0, 30, 2000), [0.0, -0.0, 1e6, -1e6]])
    want = 4 * codes[edges.searchsorted(t)]
    with np.errstate(all="ignore"):
        assert np.array_equal(lookup(t.reshape(2, -1)).ravel(), want)      # (2D, as the beams come)
        odd = np.array([np.nan, np.inf, -np.inf])       # codes[0] == codes[-1]: no region either way
        assert np.array_equal(lookup(odd), 4 * codes[edges.searchsorted(odd)])


def _aside(det, scan, c, d, res):
    cfg = det.config
    with np.errstate(all="ignore"):
        beams = _Beams(scan, cfg.max_range).cluster(cfg.jump_min, cfg.jump_ratio)
        return det._block_aside(beams, FACE_800, np.array(c, float), np.array(d, float), np.array(res, float))


def test_a_face_one_block_aside_takes_its_twins_pose():
    """`_block_aside`: of two faces in line one block spacing apart, both plausible, the one
    with fewer returns a row of blocks behind its blocks (the shifted one: the inner row
    stands behind two of its three) takes the other's pose; its score stays."""
    face = face_pose(1.6, 10.0, 30.0)                # oblique: the inner rows show through the openings
    scan = scan_of(pallet_scene(face), noisy=False)
    along = np.array([-np.sin(face[2]), np.cos(face[2])])
    true, shifted = face[:2], face[:2] + 0.35 * along
    _, det = load_detector("lines")
    c2, d2 = _aside(det, scan, [shifted, true], [along, along], [0.5, 1.2])
    assert np.allclose(c2, [true, true]) and np.allclose(d2, [along, along])
    # the twin too poor (residual beyond aside_margin = 1 of the face's), or the check off: unchanged
    c2, _ = _aside(det, scan, [shifted, true], [along, along], [0.5, 1.6])
    assert np.allclose(c2, [shifted, true])
    c2, _ = _aside(load_detector("lines", {"aside_margin": 0.0})[1], scan, [shifted, true], [along, along], [0.5, 1.2])
    assert np.allclose(c2, [shifted, true])
    # two faces that are not one block apart are left alone
    c2, _ = _aside(det, scan, [face[:2] + 0.6 * along, true], [along, along], [0.5, 1.2])
    assert np.allclose(c2, [face[:2] + 0.6 * along, true])
    from pallet_bench.errors import ConfigError

    with pytest.raises(ConfigError, match="aside_margin must be >= 0"):
        load_detector("lines", {"aside_margin": -1.0})


def test_the_face_aside_check_holds_mirrored_and_for_either_direction_sign():
    """The same scene mirrored (pallet to the right, turned the other way, shifted face on
    the other end) with the twin's direction reversed: the normal that `blocks_ahead` turns
    towards the sensor, so the negated spacing probes behind the face whatever d's sign.
    A face 8 cm off the line is no twin, though (with `ahead_radius` 0.1) it has more support."""
    face = face_pose(1.6, -10.0, -30.0)
    scan = scan_of(pallet_scene(face), noisy=False)
    along = np.array([-np.sin(face[2]), np.cos(face[2])])
    true, shifted = face[:2], face[:2] - 0.35 * along
    _, det = load_detector("lines")
    c2, d2 = _aside(det, scan, [shifted, true], [along, -along], [0.5, 1.2])
    assert np.allclose(c2, [true, true]) and np.allclose(d2, [-along, -along])
    normal = np.array([along[1], -along[0]])
    wide = load_detector("lines", {"ahead_radius": 0.1})[1]
    for side in (1, -1):
        off_line = true + side * 0.08 * normal
        c2, _ = _aside(wide, scan, [shifted, off_line], [along, along], [0.5, 1.2])
        assert np.allclose(c2, [shifted, off_line]), side


def test_lines_keeps_the_face_it_put_a_block_aside_on_pdt(pdt_dir):
    """PDT #train scans where the best `lines` detection was the face one block (0.33-0.41 m)
    aside along its line: with the check (`aside_margin`, default 1) every one lies within
    0.1 m of the label, and without it (and without the costs of the pallet behind the
    face, which charge the shifted face for its seen-empty inner place) most do not."""
    from pallet_bench.sources import open_dataset

    frames = {"Class1/Scan17": 0, "Class1/Scan138": 0, "Class1/Scan162": 1, "Class1/Scan165": 2,
              "Class1/Scan169": 2}
    seqs = [s for s in open_dataset(f"pdt:{pdt_dir}#class1").sequences() if s.name in frames]
    assert len(seqs) == len(frames)
    on = load_detector("lines")[1]
    off = load_detector("lines", {"aside_margin": 0.0, "w_inner_empty": 0.0, "w_no_inner": 0.0})[1]

    def error(det, seq):
        label = seq.truth.in_sensor_frame(frames[seq.name])[0]
        best = max(det.detect(seq.scans[frames[seq.name]]), key=lambda d: d.score)
        return float(np.hypot(best.x - label[0], best.y - label[1]))

    assert all(error(on, s) < 0.1 for s in seqs)
    assert sum(error(off, s) > 0.3 for s in seqs) >= 4


@pytest.mark.parametrize("where", [(1.5, 0, 0), (2.0, 10, 20), (2.5, -15, -30)])
def test_lines_costs_behind_the_face_read_the_inner_row_first(where):
    """`lines`' own `inner_empty` and `no_inner` on its refined face: 0 and 0 for a EUR
    pallet and for a face with only its inner row behind it (the back row missing: the
    inner row is what `inner_empty` reads); a bare row of three blocks gets both."""
    from pallet_bench.pallet import block_rectangles, pallet_body_frame
    from pallet_bench.sim.world import rectangle_segments
    from detector_scenes import front_row_only
    from pallet_bench_lines.detector import INNER_EMPTY, NO_INNER

    _, det = load_detector("lines")
    cfg = det.config
    pose = face_pose(*where)
    two_rows = room()
    two_rows._add("rows", rectangle_segments(block_rectangles()[:6], pallet_body_frame(pose)))
    for world, want_empty, want_none in ((pallet_scene(pose), 0, 0), (two_rows, 0, 0), (front_row_only(pose), 1, 1)):
        with np.errstate(all="ignore"):
            beams = _Beams(scan_of(world, seed=0), cfg.max_range).cluster(cfg.jump_min, cfg.jump_ratio)
            c, d, feats, ok = det._candidates(beams, FACE_800)
        near = np.flatnonzero(np.hypot(c[:, 0] - pose[0], c[:, 1] - pose[1]) < 0.05)
        assert near.size, where
        f = feats[near[0]]
        assert (f[INNER_EMPTY] >= 1) == bool(want_empty) and f[NO_INNER] == want_none, (where, f)
