"""The `icp` detector's block-width evidence, its batched post-ICP steps and its fit tool,
on seeded simulated scans (tests/detector_scenes.py) and synthetic arrays. The generic
detector behaviour (poses, clutter, awkward scans) is in test_detectors.py."""
from __future__ import annotations

import numpy as np
import pytest

from detector_scenes import face_pose, front_row_only, pallet_scene, room, scan_of, side_on_pallet
from pallet_bench.pallet import FACE_800, block_rectangles, pallet_body_frame
from pallet_bench.plugins import load_detector
from pallet_bench.segments import block_runs, seen_through
from pallet_bench.sim.world import rectangle_segments

pytest.importorskip("open3d")

# distance (m), bearing (deg), yaw away from facing the sensor (deg): where the scanner
# resolves a block's width to about a centimetre (at 2.5 m beams are 1.1 cm apart, at 4 m 1.7 cm)
NEAR = [(1.2, 20, 0), (1.5, 0, 0), (2.0, 10, 20), (2.5, -15, -30)]


def lookalike(pose, width: float):
    """Nine blocks where a pallet's are, each `width` wide along the face instead of
    EUR's 100 / 145 / 100 mm (PDT's Class2 look-alikes: ~13 cm; PDT's pallet: ~9 cm)."""
    w = room()
    r = block_rectangles().copy()
    mid = 0.5 * (r[:, 1] + r[:, 3])
    r[:, 1], r[:, 3] = mid - width / 2, mid + width / 2
    w._add("lookalike", rectangle_segments(r, pallet_body_frame(pose)))
    return w


def eur(pose):
    w = room()
    w.add_pallet(pose)
    return w


def face_score(det, scan, pose) -> float:
    """The best score of a detection within 0.3 m of the face (0 if none)."""
    near = [d.score for d in det.detect(scan) if np.hypot(d.x - pose[0], d.y - pose[1]) < 0.3]
    return max(near, default=0.0)


@pytest.fixture(scope="module")
def detectors():
    return load_detector("icp")[1], load_detector("icp", {"w_wide": "0"})[1]


@pytest.mark.parametrize("where", NEAR)
def test_wide_blocks_score_below_the_models(detectors, where):
    """A face of three 13 cm blocks (end blocks wider than the model's 10 cm) scores below
    a EUR face at the same place, and the block-width evidence is what lowers it."""
    det, without = detectors
    pose = face_pose(*where)
    for seed in (0, 1):
        wide = scan_of(lookalike(pose, 0.13), seed=seed)
        model = scan_of(eur(pose), seed=seed)
        s_wide, s_model = face_score(det, wide, pose), face_score(det, model, pose)
        assert s_model >= 0.75, (where, seed, s_model)
        assert s_wide < s_model - 0.05, (where, seed, s_wide, s_model)
        assert face_score(without, wide, pose) > s_wide + 0.03, (where, seed)


@pytest.mark.parametrize("where", NEAR)
def test_narrow_and_model_blocks_are_not_charged(detectors, where):
    """PDT's pallet shows ~9 cm blocks, the simulator EUR's 10 / 14.5 / 10 cm: neither pays
    anything for its widths (the narrowest block decides, so EUR's wide middle is free)."""
    det, without = detectors
    pose = face_pose(*where)
    for world in (lookalike(pose, 0.09), eur(pose)):
        scan = scan_of(world, seed=3)
        assert face_score(det, scan, pose) == pytest.approx(face_score(without, scan, pose), abs=1e-9)


def test_block_widths_measure_the_blocks(detectors):
    """On noiseless faces (1 cm range quantisation) the widths are the blocks' less up to
    about one beam spacing plus the quantisation, square on or turned (a return on a
    block's side does not widen it), and the narrowest block falls on the right side of
    `wide_above` for 13 cm look-alikes, EUR's 10 cm and PDT-like 9 cm blocks."""
    from pallet_bench_icp.detector import _Beams
    det, _ = detectors
    for dist, yaw in ((1.0, 0), (1.5, 0), (2.0, 20), (1.5, 35)):
        pose = face_pose(dist, 0, yaw)
        body = pallet_body_frame(pose)
        c = body[None, :2]
        d = np.array([[-np.sin(body[2]), np.cos(body[2])]])
        for world, expect in ((eur(pose), [0.10, 0.145, 0.10]), (lookalike(pose, 0.13), [0.13] * 3),
                              (lookalike(pose, 0.09), [0.09] * 3)):
            beams = _Beams(scan_of(world, noisy=False), det.config.max_range)
            with np.errstate(all="ignore"):
                w = det.block_widths(beams, c, d)[0]
            assert ((w > np.array(expect) - 0.014) & (w < np.array(expect) + 0.005)).all(), (dist, yaw, w, expect)
            assert (w.min() > det.config.wide_above) == (expect[0] == 0.13), (dist, yaw, w)


def test_block_runs_spans_on_line_returns_per_block():
    iv = FACE_800.block_intervals()
    t = np.array([[-0.41, -0.35, -0.31, 0.0, 0.05, 0.30, 0.36, 0.25]])
    on = np.array([[True, True, True, True, False, True, False, False]])
    w = block_runs(t, on, iv, 0.06)
    assert w.shape == (1, 3)
    assert w[0, 0] == pytest.approx(0.10)           # -0.41 .. -0.31
    assert np.isnan(w[0, 1])                        # one on-line return only
    assert np.isnan(w[0, 2])                        # 0.30 alone (0.36 is off the line)


def test_grouped_kabsch_is_the_per_group_solution():
    from pallet_bench_icp.detector import (_inverse, _inverse_all, _kabsch_2d, _kabsch_2d_grouped, _se2_matrices,
                                           _se2_matrix)
    rng = np.random.default_rng(1)
    sizes = [7, 30, 12]
    a = rng.uniform(-1, 1, (sum(sizes), 2))
    b = a @ np.array([[0.6, -0.8], [0.8, 0.6]]).T + rng.normal(0, 0.01, a.shape) + [0.3, -0.2]
    group = np.repeat(np.arange(3), sizes)
    got = _kabsch_2d_grouped(a, b, group, 3)
    for k in range(3):
        assert np.allclose(got[k], _kabsch_2d(a[group == k], b[group == k]), atol=1e-12)
        assert np.allclose(_inverse_all(got)[k], _inverse(got[k]), atol=1e-12)
        assert np.array_equal(_se2_matrices(got)[k], _se2_matrix(got[k]))
    # the sums in point order, one bincount per column (how the poses were computed before
    # the four columns shared one): the same bits
    n = np.bincount(group).astype(float)[:, None]
    ca = np.stack([np.bincount(group, a[:, i]) for i in (0, 1)], axis=1) / n
    cb = np.stack([np.bincount(group, b[:, i]) for i in (0, 1)], axis=1) / n
    da, db = a - ca[group], b - cb[group]
    h = [np.bincount(group, da[:, i] * db[:, j]) for i, j in ((0, 0), (0, 1), (1, 0), (1, 1))]
    assert np.array_equal(got[:, 2], np.arctan2(h[1] - h[2], h[0] + h[3]))


def test_near_points_keep_every_return_a_footprint_can_reach(detectors):
    """`_icp` only looks at the returns of the beams towards the proposals: none that
    could lie in a footprint (within reach of a face centre) is left out."""
    from pallet_bench.pallet import PALLET_LENGTH, PALLET_WIDTH
    from pallet_bench_icp.detector import _Beams
    det, _ = detectors
    from detector_scenes import clutter_scene
    beams = _Beams(scan_of(clutter_scene(), seed=2), det.config.max_range)
    c = np.array([[2.0, 1.0], [3.0, -1.5]])
    near = det._near_points(beams, c)
    reach = np.hypot(PALLET_LENGTH, PALLET_WIDTH / 2 + det.config.footprint_margin)
    must = beams.pts[(np.hypot(*(beams.pts[None] - c[:, None]).transpose(2, 0, 1)) < reach).any(axis=0)]
    assert len(near) < len(beams.pts)
    assert {tuple(p) for p in must} <= {tuple(p) for p in near}
    # a proposal 1 m straight ahead: its window spans every beam, so every return is near
    # (in beam order, as the windows' union gives them)
    ahead = det._near_points(beams, np.array([[1.0, 0.0], [3.0, -1.5]]))
    assert np.array_equal(ahead, beams.xy[np.isfinite(beams.ranges)])


def test_fit_recovers_a_known_weight():
    """The fit tool's logistic, with every weight but `w_wide` held at its setting, finds the
    `w_wide` and offset that generated the labels."""
    from pallet_bench_icp.detector import ICPConfig
    from pallet_bench_icp.fit import PARTS, WEIGHTS, fit
    cfg = ICPConfig()
    rng = np.random.default_rng(0)
    n = 20000
    X = np.abs(rng.normal(0, 0.3, (n, len(PARTS))))
    X[:, PARTS.index("wide")] = rng.exponential(1.0, n)
    fixed = np.array([getattr(cfg, w) for w in WEIGHTS])
    fixed[WEIGHTS.index("w_wide")] = 0.6
    res = X @ fixed
    y = (rng.uniform(size=n) < 1 / (1 + np.exp((res - 1.3) / cfg.score_scale))).astype(float)
    out, loss = fit(X, y, np.ones(n), cfg, ["w_wide"], l2=1e-3)
    assert out["w_wide"] == pytest.approx(0.6, abs=0.06)
    assert out["score_offset"] == pytest.approx(1.3, abs=0.06)
    assert out["w_open"] == cfg.w_open and 0 < loss < 0.7


def test_fit_cli_rejects_an_unknown_weight(capsys):
    from pallet_bench_icp.fit import main
    assert main(["--dataset", "sim:smoke", "--free", "w_nope"]) == 2
    err = capsys.readouterr().err
    assert "w_nope" in err and len(err.strip().splitlines()) == 1


def test_fit_cli_checks_shares_before_any_work(capsys):
    from pallet_bench_icp.fit import main
    assert main(["--dataset", "sim:smoke", "--dataset", "sim:smoke", "--shares", "1,x"]) == 2
    assert "--shares" in capsys.readouterr().err


def test_fit_cli_cross_validates_by_sequence(capsys):
    """`--cv` on a simulated suite folds by sequence (3 in sim:smoke), the second copy of
    the suite giving every fold both kinds of faces; without it, the fold that leaves only
    pallets is named in a one-line error."""
    from pallet_bench_icp.fit import main
    args = ["--dataset", "sim:smoke", "--free", "w_inner_empty,w_no_inner", "--fit-scale", "--offset", "accuracy", "--cv"]
    assert main(args[:2] + ["--dataset", "sim:smoke"] + args[2:]) == 0
    out = capsys.readouterr().out
    assert "# sim:smoke cross-validated over 3 folds by file: AP " in out
    assert "score_scale = " in out and "w_no_inner = " in out
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --cv: without the fold ") and len(err.strip().splitlines()) == 1



def test_fit_figures_print_a_figure_the_data_cannot_support():
    """A first --dataset without a visible pallet (e.g. pdt:DIR#class2 pooled with class1)
    has AP None; the fit tool's summary line printed it with :.4f, a TypeError traceback."""
    from pallet_bench.evaluation.detection import FrameData, evaluate_detection
    from pallet_bench_icp.fit import _figures
    frame = FrameData("s", 0, np.array([0.7]), np.array([[2.0, 0.0, np.pi]]), np.zeros((0, 3)), None, False)
    ev = evaluate_detection([frame], 0.5)
    assert ev.detection["ap"] is None
    assert _figures(ev) == "AP n/a, frame accuracy 0.0000 (None/0 found, 1/1 flagged)"

def test_width_settings_are_checked():
    from pallet_bench.errors import ConfigError
    with pytest.raises(ConfigError, match="width_tol"):
        load_detector("icp", {"width_tol": "0"})
    with pytest.raises(ConfigError, match="converged"):
        load_detector("icp", {"converged": "-1"})


def test_ahead_cost_charges_inner_rows_not_front_faces(detectors):
    """An 800 row with another row of blocks 0.53 m in front of it (a pallet showing the
    sensor its 1200 side: PDT's Class2 look-alikes) is charged; a pallet's front face is not."""
    from pallet_bench_icp.detector import _Beams
    det = detectors[0]
    cfg = det.config
    yaw = -0.5      # turned so that the sensor sees the row in front of the middle one
    side = _Beams(side_on_pallet(yaw, 0), cfg.max_range)
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    middle_c, along = np.array([[2.0, 0.0]]), (rot @ [1.0, 0.0])[None, :]   # the pallet's middle 800 row
    assert det._ahead_cost(side, middle_c, along).tolist() == [1.0]
    front = (2.0, 0.0, np.pi)
    facing = _Beams(scan_of(eur(front), seed=0), cfg.max_range)
    assert det._ahead_cost(facing, np.array([[2.0, 0.0]]), np.array([[0.0, 1.0]])).tolist() == [0.0]



def test_block_distance_is_the_nearest_of_the_nine_blocks():
    """`block_distance` (rows x columns of the block grid) gives bit for bit the least of the
    distances to each of the nine blocks (inside a block: to its nearest edge), on random
    points and on the blocks' corners, edges and centres."""
    from pallet_bench_icp.detector import block_distance
    r = block_rectangles()
    rng = np.random.default_rng(4)
    q = np.concatenate([np.column_stack([rng.uniform(-0.3, 1.5, 20000), rng.uniform(-0.7, 0.7, 20000)]),
                        r[:, :2], r[:, 2:], r[:, [0, 3]], 0.5 * (r[:, :2] + r[:, 2:]),
                        np.column_stack([r[:, 0], 0.5 * (r[:, 1] + r[:, 3])])])
    x, y = q[:, :1], q[:, 1:]
    outside = np.hypot(np.maximum(np.maximum(r[:, 0] - x, x - r[:, 2]), 0.0),
                       np.maximum(np.maximum(r[:, 1] - y, y - r[:, 3]), 0.0))
    inside = np.minimum(np.minimum(x - r[:, 0], r[:, 2] - x), np.minimum(y - r[:, 1], r[:, 3] - y))
    brute = np.where(outside > 0, outside, np.maximum(inside, 0.0)).min(axis=1)
    assert np.array_equal(block_distance(q[:, 0], q[:, 1]), brute)
    assert block_distance(np.array([0.0725, -0.1]), np.zeros(2)).tolist() == pytest.approx([0.0725, 0.1])


def true_face(pose):
    body = pallet_body_frame(pose)
    return body[None, :2], np.array([[-np.sin(body[2]), np.cos(body[2])]])


@pytest.mark.parametrize("where", NEAR + [(1.5, 10, 35), (2.0, -20, -45)])
def test_inner_costs_see_the_pallet_behind_its_face(detectors, where):
    """A EUR pallet's inner and back rows show beside or through its face, square on or
    turned: its front face pays nothing. A row of three blocks with nothing behind has
    its inner-row places seen empty (all but those its own blocks hide: turned by 45 deg,
    two of the three) and no return at any of the six places."""
    from pallet_bench_icp.detector import _Beams
    det = detectors[0]
    pose = face_pose(*where)
    c, d = true_face(pose)
    for seed in (0, 1):
        with np.errstate(all="ignore"):
            pallet = det._row_costs(_Beams(scan_of(eur(pose), seed=seed), det.config.max_range), c, d)[1:]
            row = det._row_costs(_Beams(scan_of(front_row_only(pose), seed=seed), det.config.max_range), c, d)[1:]
        assert [v.tolist() for v in pallet] == [[0.0], [0.0]], (where, seed)
        assert row[0][0] >= (1 if abs(where[2]) > 40 else 2) and row[1].tolist() == [1.0], (where, seed, row)


def test_seen_through_tells_open_space_from_a_hidden_place(detectors):
    """A place behind a block (the beams towards it end in front of it) is not seen
    through; a place in open floor with the wall far behind is; one outside the field of
    view is not; on a full-circle scan the beams towards a place are taken across the seam.
    (`segments.seen_through` on `icp`'s beams, with its radius, as its `behind_costs` calls it.)"""
    from pallet_bench_icp.detector import _Beams
    det = detectors[0]

    def seen_by(beams, qx, qy):
        return seen_through(beams.ranges, beams.angle_min, beams.inc, beams.full_circle, qx, qy,
                            det.config.ahead_radius)

    w = room()
    w.add_box(1.5, 0.0, 0.2, 0.2, 0.0)
    beams = _Beams(scan_of(w, seed=0), det.config.max_range)
    with np.errstate(all="ignore"):
        seen = seen_by(beams, [2.0, 2.0, 5.5], [0.0, 1.0, -1.5])
    assert seen == [False, True, True]
    # behind a 190 deg scanner, on either side: no beam points there
    assert seen_by(beams, [-2.0, -2.0], [0.5, -0.5]) == [False, False]
    # a full turn with its seam behind the sensor: the beams towards (-2.5, 0) are the
    # first 7 and the last 6 of the scan (one beam per 0.25 deg): the last 6 and the first
    # ending at 1 m hide the place (7 of 13), the last 6 alone do not
    from types import SimpleNamespace
    for first, want in ((True, False), (False, True)):
        ranges = np.full(1440, 5.0)
        ranges[-6:] = 1.0
        ranges[0] = 1.0 if first else 5.0
        circle = SimpleNamespace(ranges=ranges, n=1440, angle_min=-np.pi, inc=np.radians(0.25), full_circle=True)
        assert seen_by(circle, [-2.5], [-1e-9]) == [want], first


def test_fit_scale_and_accuracy_offset():
    """With `fit_scale` the logistic recovers the score_scale and the free weights that
    generated the labels (held weights keep their ratios); `accuracy_offset` puts the
    offset between the frames' least residuals where the frame decision is best."""
    from pallet_bench_icp.detector import ICPConfig
    from pallet_bench_icp.fit import PARTS, WEIGHTS, Frame, accuracy_offset, fit, weights_of
    cfg = ICPConfig()
    rng = np.random.default_rng(1)
    n = 30000
    X = np.abs(rng.normal(0, 0.1, (n, len(PARTS))))
    X[:, PARTS.index("inner_empty")] = rng.uniform(0, 1, n)
    w = np.array([getattr(cfg, k) for k in WEIGHTS])
    w[WEIGHTS.index("w_inner_empty")] = 1.5
    y = (rng.uniform(size=n) < 1 / (1 + np.exp((X @ w - 1.6) / 0.3))).astype(float)
    out, _ = fit(X, y, np.ones(n), cfg, ["w_inner_empty"], l2=1e-3, fit_scale=True)
    assert out["score_scale"] == pytest.approx(0.3, rel=0.1)
    assert out["w_inner_empty"] == pytest.approx(1.5, rel=0.1)
    assert out["score_offset"] == pytest.approx(1.6, abs=0.1)

    def frame(least: float, has: bool) -> Frame:
        parts = np.zeros((1, len(PARTS)))
        parts[0, PARTS.index("inner_empty")] = least
        return Frame(("g",), parts, np.zeros((1, 2)), np.zeros((1, 2)), [None], None, None, has, "s", 0)

    # pallets at least residuals 1, 2, 3; empty frames at 2.5, 4, 5: one error at best,
    # for any offset in [2, 2.5) or [3, 4): the middle of the best candidates
    frames = [frame(v, True) for v in (1, 2, 3)] + [frame(v, False) for v in (2.5, 4, 5)]
    settings = {k: 0.0 for k in WEIGHTS} | {"w_inner_empty": 1.0}
    offset = accuracy_offset(frames, weights_of(settings))
    assert 2.0 <= offset < 2.5 or 3.0 <= offset < 4.0


def test_inner_view_drops_an_inner_row_behind_an_edge_on_row():
    """`inner_view` (the rule `lines` has): an inner 800 row of a pallet showing its 1200
    side, whose outer row in front of it is seen beyond max_view_deg, is not reported.
    With `w_ahead` off, so that the rule alone decides, the same scenes give faces."""
    _, gated = load_detector("icp", {"w_ahead": 0.0})
    _, blind = load_detector("icp", {"w_ahead": 0.0, "inner_view": "false"})
    for seed in range(3):
        scan = side_on_pallet(0.2, seed, 2.0, 1.3)
        assert max((d.score for d in gated.detect(scan)), default=0.0) < 1e-3, seed
        assert max((d.score for d in blind.detect(scan)), default=0.0) > 0.03, seed


@pytest.mark.parametrize("bearing", [-20.0, 20.0])
def test_inner_view_keeps_oblique_faces(bearing):
    """A pallet face seen at 60 deg (nothing ahead of it) is reported the same either way."""
    _, det = load_detector("icp")
    _, blind = load_detector("icp", {"inner_view": "false"})
    for seed in range(3):
        scan = scan_of(pallet_scene(face_pose(2.5, bearing, 60.0)), seed=seed)
        found, other = det.detect(scan), blind.detect(scan)
        # (open3d's ICP may differ in the last bits between calls: compare to 1e-9)
        assert found and len(found) == len(other)
        for a, b in zip(found, other):
            assert (a.score, a.x, a.y, a.yaw) == pytest.approx((b.score, b.x, b.y, b.yaw), abs=1e-9)


def test_icp_merges_the_inner_row_into_the_face_on_pdt(pdt_dir):
    """PDT #train scans where `icp`'s best detection was the pallet's inner row, 0.56-0.63 m
    behind the labelled face (before `merge_rows_behind` in its suppression): now the face,
    within 0.2 m of the label."""
    from pallet_bench.sources import open_dataset

    names = ("Class1/Scan42", "Class1/Scan61", "Class1/Scan145")
    seqs = [s for s in open_dataset(f"pdt:{pdt_dir}#class1").sequences() if s.name in names]
    assert len(seqs) == len(names)
    _, det = load_detector("icp")
    for seq in seqs:
        for t, scan in enumerate(seq.scans):
            label = seq.truth.in_sensor_frame(t)[0]
            best = max(det.detect(scan), key=lambda d: d.score)
            assert np.hypot(best.x - label[0], best.y - label[1]) < 0.2, (seq.name, t)


def test_behind_costs_do_not_depend_on_the_sign_of_the_face_direction():
    """`segments.probe_hits` turns each face's normal towards the sensor, so the places
    behind a face and both costs of `behind_costs` are the same for d and -d (lines' and
    icp's proposals happen to give one sign; frcnn's faces come from a yaw): a bare row is
    charged, the pallet is not, either way."""
    from pallet_bench.segments import behind_costs, behind_offsets, probe_hits, sort_by_x

    offsets = behind_offsets(FACE_800)
    for where in ((1.5, 0, 0), (2.0, 10, 20), (2.5, -15, -30)):
        pose = face_pose(*where)
        c, d = true_face(pose)
        for world, charged in ((pallet_scene(pose), False), (front_row_only(pose), True)):
            scan = scan_of(world, seed=0)
            costs = []
            for sign in (1.0, -1.0):
                hit, qx, qy = probe_hits(sort_by_x(scan.points()), c, sign * d, offsets, 0.06)
                empty, none = behind_costs(hit, qx, qy, scan.ranges.astype(np.float64), scan.angle_min,
                                           scan.angle_increment, False, 0.06)
                costs.append((float(empty[0]), float(none[0])))
            assert costs[0] == costs[1], (where, charged, costs)
            assert (costs[0] != (0.0, 0.0)) == charged, (where, charged, costs)
