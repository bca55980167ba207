"""The classical detectors (`lines`, `icp`) on simulated scans with known poses, on scenes
without a pallet, and on awkward scans (partial views, negative increment, coarse and
fine scanners, a one-segment scan, all NaN). Bounds are the measured errors with margin
(docs/detectors.md): the scenes are seeded, so these tests cannot flake."""
from __future__ import annotations

import numpy as np
import pytest

from detector_scenes import clutter_scene, face_pose, front_row_only, pallet_scene, room, scan_of
from pallet_bench.detection import Detector
from pallet_bench.errors import ConfigError
from pallet_bench.pallet import yaw_difference
from pallet_bench.plugins import load_detector
from pallet_bench.scan import Scan

# distance (m), bearing (deg), yaw away from facing the sensor (deg)
POSES = [(0.8, 0, 50), (1.0, -20, -40), (1.5, 20, 0), (2.0, 0, -50), (2.5, -20, 25),
         (3.0, 20, -25), (3.5, 0, 0), (4.0, -20, 40), (4.5, 20, -10), (5.0, 0, 10)]


@pytest.fixture(params=["lines", "icp"])
def detector(request):
    spec, det = load_detector(request.param)
    return spec, det


def best_match(dets, pose, threshold):
    hits = [d for d in dets if d.score >= threshold and np.hypot(d.x - pose[0], d.y - pose[1]) < 0.3]
    return max(hits, key=lambda d: d.score) if hits else None


def test_protocol(detector):
    spec, det = detector
    assert isinstance(det, Detector)
    assert spec.kind == "classical" and 0 < spec.default_threshold < 1



@pytest.mark.parametrize("where", [(1.2, 20, 0), (1.5, 0, 0), (2.0, 10, 20), (2.5, -15, -30), (2.0, -20, -45)])
def test_a_row_with_nothing_behind_scores_below_half(detector, where):
    """Three blocks spaced like a pallet's face with nothing behind them (box rows, rack
    uprights: `sim:hard`'s mimics and many of PDT's Class2 look-alikes) score below the
    0.5 threshold, the same blocks with the pallet behind them >= 0.75, square on and
    turned; the costs of the pallet behind (`segments.behind_costs`) make it: with their
    weights at 0 the row alone scores higher."""
    spec, det = detector
    plain = load_detector(spec.name, {"w_inner_empty": "0", "w_no_inner": "0"})[1]
    pose = face_pose(*where)

    def score(d, scan):
        return max((x.score for x in d.detect(scan) if np.hypot(x.x - pose[0], x.y - pose[1]) < 0.3), default=0.0)

    for seed in (0, 1):
        row = scan_of(front_row_only(pose), seed=seed)
        assert score(det, scan_of(pallet_scene(pose), seed=seed)) >= 0.75, (where, seed)
        assert score(det, row) < 0.5, (where, seed)
        assert score(plain, row) > score(det, row) + 0.1, (where, seed)


@pytest.mark.parametrize("where", [(7.0, 0, 0), (7.5, 0, 0), (7.0, 15, 0), (7.5, 0, 20)])
def test_a_far_pallet_is_not_charged_for_rows_beyond_max_range(detector, where):
    """A pallet 7-7.5 m off has its back row near or beyond `max_range` (8 m), where the
    detector drops the returns: those places are unknown, not seen empty. Charging them
    (`no_inner`) lost these pallets, which the detector finds with the costs at 0."""
    from pallet_bench.sim.world import World

    spec, det = detector
    pose = face_pose(*where)
    for seed in (0, 1):
        world = World()
        world.add_wall((10.0, -6.0), (10.0, 6.0))
        world.add_pallet(pose)
        found = [d for d in det.detect(scan_of(world, seed=seed))
                 if d.score >= spec.default_threshold and np.hypot(d.x - pose[0], d.y - pose[1]) < 0.3]
        assert found, (spec.name, where, seed)

# measured on POSES: lines finds 10/10 within 0.7 cm and 1.1 deg; icp 10/10 within 3.2 cm and 1.6 deg
RECALL = {"lines": 0.9, "icp": 0.9}


def test_known_poses(detector):
    spec, det = detector
    found = 0
    for k, (dist, bearing, yaw_off) in enumerate(POSES):
        pose = face_pose(dist, bearing, yaw_off)
        dets = det.detect(scan_of(pallet_scene(pose), seed=k))
        assert all(0.0 <= d.score <= 1.0 for d in dets)
        hit = best_match(dets, pose, spec.default_threshold)
        if hit is None:
            continue
        found += 1
        assert np.hypot(hit.x - pose[0], hit.y - pose[1]) < 0.04, (dist, bearing, yaw_off)
        assert abs(np.degrees(yaw_difference(hit.yaw, pose[2]))) < 3.0, (dist, bearing, yaw_off)
    assert found >= RECALL[spec.name] * len(POSES)


def test_straight_ahead_yaw_is_pi(detector):
    spec, det = detector
    pose = face_pose(2.0, 0, 0)
    hit = best_match(det.detect(scan_of(pallet_scene(pose), noisy=False)), pose, spec.default_threshold)
    assert hit is not None and abs(abs(hit.yaw) - np.pi) < np.radians(2)


def test_no_pallet_scene(detector):
    spec, det = detector
    for seed in range(3):
        assert all(d.score < spec.default_threshold for d in det.detect(scan_of(clutter_scene(), seed=seed)))


def test_pallet_behind_obstacle_is_not_reported(detector):
    spec, det = detector
    pose = face_pose(2.5, 0, 0)
    w = pallet_scene(pose)
    w.add_box(1.5, 0.0, 0.3, 1.2, 0.0)          # a crate hiding the whole face
    assert all(best_match([d], pose, spec.default_threshold) is None
               for d in det.detect(scan_of(w, seed=1)))


def test_negative_increment_same_result(detector):
    _, det = detector
    pose = face_pose(2.0, 10, 20)
    a = det.detect(scan_of(pallet_scene(pose), seed=3))
    b = det.detect(scan_of(pallet_scene(pose), seed=3, negative=True))
    assert [(round(d.x, 6), round(d.y, 6), round(d.score, 6)) for d in a] == \
           [(round(d.x, 6), round(d.y, 6), round(d.score, 6)) for d in b]


@pytest.mark.parametrize("resolution_deg", [0.1, 0.5])
def test_fine_and_coarse_scanners(detector, resolution_deg):
    spec, det = detector
    pose = face_pose(1.5, 0, 15)
    hit = best_match(det.detect(scan_of(pallet_scene(pose), resolution_deg=resolution_deg, seed=2)),
                     pose, spec.default_threshold)
    assert hit is not None and np.hypot(hit.x - pose[0], hit.y - pose[1]) < 0.05


def test_partial_view_one_end_cut_off_by_the_fov():
    """The field of view ends inside the face: two blocks remain (lines only; icp needs the face)."""
    spec, det = load_detector("lines")
    pose = face_pose(1.5, 0, 0)
    # a 60 deg scanner looking 30 deg left: its right edge (at 0 deg) cuts the face in half
    scan = scan_of(pallet_scene(pose), fov_deg=190.0, seed=4)
    keep = scan.angles() >= np.radians(-2.0)
    cut = Scan.create(scan.ranges[keep], float(scan.angles()[keep][0]), scan.angle_increment, range_min=0.05)
    hit = best_match(det.detect(cut), pose, 0.0)
    assert hit is not None and np.hypot(hit.x - pose[0], hit.y - pose[1]) < 0.06
    assert abs(np.degrees(yaw_difference(hit.yaw, pose[2]))) < 4.0


def test_partial_view_block_hidden():
    """A post in front of one outer block: the face is still found, at its true place."""
    spec, det = load_detector("lines")
    pose = face_pose(2.0, 0, 0)
    w = pallet_scene(pose)
    w.add_cylinder(1.0, 0.175, 0.04)           # its shadow covers the block at y = +0.35
    hit = best_match(det.detect(scan_of(w, seed=5)), pose, 0.0)
    assert hit is not None and np.hypot(hit.x - pose[0], hit.y - pose[1]) < 0.04


def test_one_segment_scan(detector):
    """A scan that sees one wall and nothing else."""
    _, det = detector
    from pallet_bench.sim.world import World
    w = World()
    w.add_wall((2.0, -5.0), (2.0, 5.0))
    assert all(d.score < 0.5 for d in det.detect(scan_of(w)))


@pytest.mark.parametrize("ranges", [np.full(761, np.nan), np.full(761, np.inf), np.zeros(761), np.full(3, 1.0),
                                    np.array([1.0])])
def test_degenerate_scans(detector, ranges):
    _, det = detector
    scan = Scan.create(ranges, -np.radians(95), np.radians(0.25), range_min=0.05)
    assert det.detect(scan) == []


def test_over_range_readings_are_no_returns():
    spec, det = load_detector("lines")
    pose = face_pose(2.0, 0, 0)
    scan = scan_of(pallet_scene(pose), seed=6)
    r = scan.ranges.copy()
    r[::7] = 80.0                                   # beyond range_max of the scan
    noisy = Scan.create(r, scan.angle_min, scan.angle_increment, range_min=0.05, range_max=49.0)
    assert best_match(det.detect(noisy), pose, 0.0) is not None


def test_settings(detector):
    spec, _ = detector
    key = "max_range"
    det = spec.make({key: "4.5"})
    assert getattr(det.config, key) == 4.5
    with pytest.raises(ConfigError, match="unknown setting"):
        spec.make({"no_such_setting": "1"})


def test_lines_1200_face_option():
    spec, det = load_detector("lines", {"faces": "800,1200"})
    assert det.config.faces == ("800", "1200")
    with pytest.raises(ConfigError, match="faces"):
        load_detector("lines", {"faces": "900"})
    # a pallet seen from its 1200 side: reported only when asked for
    from pallet_bench.pallet import other_faces
    front = face_pose(2.0, 0, 90)            # turned so that a 1200 side faces the sensor
    sides = other_faces(front)[2:]
    side = sides[np.argmin(np.hypot(sides[:, 0], sides[:, 1]))]
    w = room()
    w.add_pallet(front)
    scan = scan_of(w, seed=7)
    assert best_match(det.detect(scan), side, spec.default_threshold) is not None
    _, only800 = load_detector("lines")
    assert best_match(only800.detect(scan), side, spec.default_threshold) is None


def test_no_state_across_calls(detector):
    """The same scan gives the same detections whatever came before it."""
    _, det = detector
    a = scan_of(pallet_scene(face_pose(2.0, 10, 20)), seed=8)
    b = scan_of(clutter_scene(), seed=9, resolution_deg=0.1)
    first = det.detect(a)
    det.detect(b)
    again = det.detect(a)
    # equal up to floating-point summation order (open3d's reductions are not bit-stable)
    assert len(again) == len(first)
    for d1, d2 in zip(first, again):
        assert np.allclose([d1.score, d1.x, d1.y, d1.yaw or 0.0], [d2.score, d2.x, d2.y, d2.yaw or 0.0],
                           rtol=0, atol=1e-9)
        assert (d1.yaw is None) == (d2.yaw is None)


def test_segment_utilities_split_an_l_shape():
    """The split step of split-and-merge cuts a block's face from its side."""
    from pallet_bench.segments import breakpoints, extract_segments, summarize_clusters

    face = np.stack([np.full(20, 2.0), np.linspace(-0.05, 0.05, 20)], axis=1)
    side = np.stack([np.linspace(2.0, 2.145, 15)[1:], np.full(14, 0.05)], axis=1)
    xy = np.vstack([[[np.nan, np.nan]], face, side, [[np.nan, np.nan]]])
    assert breakpoints(xy, 0.005) == [(1, 35)]
    segs = extract_segments(xy, 0.005, split_tol=0.01)
    assert [s.length for s in segs] == pytest.approx([0.1, 0.145], abs=1e-6)
    assert abs(segs[0].direction[0]) < 1e-6 and segs[0].rms < 1e-9
    cl = summarize_clusters(xy, breakpoints(xy, 0.005))
    assert cl.count.tolist() == [34] and np.allclose(cl.nearest[0], [2.0, 0.0], atol=0.003)


def test_lines_edge_on_box_row_is_not_a_pallet():
    """Three block-sized boxes spaced like a face's blocks, seen nearly edge-on (78 deg):
    PDT's "no pallet" scans are full of such rows; `max_view_deg` rules them out."""
    spec, det = load_detector("lines")
    w = room()
    for x, width in ((2.0, 0.10), (2.35, 0.145), (2.7, 0.10)):
        w.add_box(x, -0.5 - 0.15, width, 0.30, 0.0)      # front side on the line y = -0.5
    for seed in range(3):
        assert all(d.score < spec.default_threshold for d in det.detect(scan_of(w, seed=seed)))


def test_lines_block_joined_to_a_surface_behind_it():
    """Each front block runs into a board behind it at scan height (PDT's trajectory scans
    show this): the blocks are no longer separate clusters and the face is still found."""
    spec, det = load_detector("lines")
    pose = face_pose(2.0, 10, 40)
    w = pallet_scene(pose)
    n = np.array([np.cos(pose[2]), np.sin(pose[2])])        # out of the face
    u = np.array([-n[1], n[0]])
    for t in (-0.35, 0.0, 0.35):
        front = pose[:2] + t * u
        w.add_wall(front - 0.005 * n, front - 1.2 * n)      # from the block's face straight back
    hit = best_match(det.detect(scan_of(w, seed=11)), pose, spec.default_threshold)
    assert hit is not None and np.hypot(hit.x - pose[0], hit.y - pose[1]) < 0.05


def test_lines_logistic_fit_recovers_known_weights():
    """The score calibration (`python -m pallet_bench_lines.fit`) recovers the weights of
    data drawn from a known logistic model (seeded: 20000 samples, errors ~0.05)."""
    from pallet_bench_lines.fit import logistic_fit

    rng = np.random.default_rng(0)
    X = rng.uniform(0, 2, size=(20000, 3))
    w_true, b_true = np.array([2.0, 0.5, 0.0]), 1.5
    y = (rng.uniform(size=len(X)) < 1 / (1 + np.exp(X @ w_true - b_true))).astype(float)
    w, b, loss = logistic_fit(X, y, l2=1e-3)
    assert np.allclose(w, w_true, atol=0.2) and abs(b - b_true) < 0.2 and 0 < loss < 0.7


# -- icp specifics -----------------------------------------------------------------------------

def test_icp_pallet_against_a_wall_and_next_to_another():
    """The scenes that broke the old cluster-based candidates: a pallet whose back touches a
    wall, and two pallets side by side 10 cm apart (both must be found, at their place)."""
    from pallet_bench.pallet import PALLET_LENGTH, PALLET_WIDTH
    spec, det = load_detector("icp")
    left = face_pose(2.5, 8, 0)
    right = np.array([left[0], left[1] - PALLET_WIDTH - 0.10, left[2]])
    w = room()
    w.add_wall((left[0] + PALLET_LENGTH, -3.0), (left[0] + PALLET_LENGTH, 3.0))   # touching their backs
    w.add_pallet(left)
    w.add_pallet(right)
    dets = det.detect(scan_of(w, seed=11))
    for pose in (left, right):
        hit = best_match(dets, pose, spec.default_threshold)
        assert hit is not None, pose
        assert np.hypot(hit.x - pose[0], hit.y - pose[1]) < 0.04
        assert abs(np.degrees(yaw_difference(hit.yaw, pose[2]))) < 3.0


def test_icp_open3d_calls_per_frame_are_bounded(monkeypatch):
    """open3d builds its own KD-tree per call: the detector makes at most `icp_candidates`
    calls per scan, however cluttered (counted on the real open3d function)."""
    import open3d as o3d
    spec, det = load_detector("icp", {"icp_candidates": 2})
    reg = o3d.pipelines.registration
    real, calls = reg.registration_icp, []

    def counting(*args, **kw):
        calls.append(1)
        return real(*args, **kw)

    monkeypatch.setattr(reg, "registration_icp", counting)
    w = clutter_scene()
    w.add_pallet(face_pose(2.0, -30, 10))
    for seed in range(3):
        calls.clear()
        det.detect(scan_of(w, seed=seed))
        assert 1 <= len(calls) <= 2


def test_icp_pose_is_a_proper_rigid_motion():
    """The SE(2) pose is solved in the plane from open3d's correspondences: a proper
    rotation (never the mirror image planar 3D ICP can return) that maps the points exactly."""
    from pallet_bench_icp.detector import _inverse, _kabsch_2d, _se2_matrix
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (30, 2))
    for p in ([0.3, -1.0, 2.5], [2.0, 0.5, -3.0], [0.0, 0.0, 0.0]):
        T = _se2_matrix(np.array(p))
        b = a @ T[:2, :2].T + T[:2, 3]
        assert np.allclose(_kabsch_2d(a, b), p, atol=1e-9)
        assert np.allclose(_se2_matrix(_inverse(np.array(p))) @ T, np.eye(4), atol=1e-12)
    # mirrored points: the best proper motion, not a reflection (residual stays > 0)
    q = _kabsch_2d(a, a * [1, -1])
    T = _se2_matrix(q)
    assert np.linalg.det(T[:2, :2]) > 0 and np.abs(a @ T[:2, :2].T + T[:2, 3] - a * [1, -1]).max() > 0.1


def test_icp_settings_are_checked():
    with pytest.raises(ConfigError):
        load_detector("icp", {"icp_rows": "4"})
    with pytest.raises(ConfigError):
        load_detector("icp", {"icp_candidates": "0"})


def test_icp_centres_a_face_slid_along_its_line():
    """ICP pins the face line but only weakly its place along it: the centring step puts a
    face slid 4 cm along its line back onto the blocks' returns."""
    from pallet_bench.pallet import pallet_body_frame
    _, det = load_detector("icp")
    pose = face_pose(2.0, 10, 20)
    scan = scan_of(pallet_scene(pose), noisy=False)
    body = pallet_body_frame(pose)
    d = np.array([-np.sin(body[2]), np.cos(body[2])])
    slid = np.array([*(body[:2] + 0.04 * d), body[2]])
    back = det._centre_on_blocks(scan.points(), slid)
    assert np.hypot(*(back[:2] - body[:2])) < 0.01
