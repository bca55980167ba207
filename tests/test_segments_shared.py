"""The shortcuts `pallet_bench.segments` offers callers that ask twice per scan (the
points' ranges, the nearest points, the x-sorted points, each ray's component along a
face) give exactly what the functions compute on their own."""
from __future__ import annotations

import numpy as np

from detector_scenes import face_pose, pallet_scene, scan_of
from pallet_bench.pallet import FACE_800
from pallet_bench.segments import (block_pair_proposals, breakpoint_array, breakpoints, face_beams, inner_row_cost,
                                   nearest_index, point_ranges, sort_by_x, summarize_clusters)
from pallet_bench_lines.detector import _Beams


def random_scan_xy(rng, n=300):
    """Beam-ordered points with gaps and tied ranges (PDT's ranges come in 1 cm steps)."""
    ranges = np.repeat(rng.uniform(0.5, 6.0, n // 10), 10) + rng.choice([0.0, 0.01], n)
    ranges[rng.random(n) < 0.1] = np.nan
    a = np.radians(-95.0) + np.radians(0.25) * np.arange(n)
    return np.stack([ranges * np.cos(a), ranges * np.sin(a)], axis=1)


def test_shared_ranges_and_nearest_points_are_the_functions_own():
    rng = np.random.default_rng(3)
    for _ in range(5):
        xy = random_scan_xy(rng)
        r = point_ranges(xy)
        assert np.array_equal(r, np.hypot(xy[:, 0], xy[:, 1]), equal_nan=True)
        inc = np.radians(0.25)
        se = breakpoint_array(xy, inc, 0.1, 3.0)
        assert np.array_equal(breakpoint_array(xy, inc, 0.1, 3.0, r=r), se)
        assert breakpoints(xy, inc, 0.1, 3.0, r=r) == [tuple(row) for row in se.tolist()]
        near = nearest_index(xy, se, r)
        assert np.array_equal(near, nearest_index(xy, se))
        assert np.array_equal(xy[near], summarize_clusters(xy, se).nearest)
        for k, (s, e) in enumerate(se.tolist()):      # the first beam at the cluster's least range
            assert near[k] == s + int(np.argmin(r[s:e]))


def test_no_returns_make_no_clusters():
    xy = np.full((50, 2), np.nan)
    assert breakpoint_array(xy, 0.01, 0.1, 3.0).shape == (0, 2)
    assert breakpoints(np.zeros((0, 2)), 0.01) == []


def test_presorted_points_and_along_components_are_the_same_numbers():
    scan = scan_of(pallet_scene(face_pose(2.5, 10.0, 5.0)), seed=1)
    beams = _Beams(scan, 8.0).cluster(0.10, 3.0)
    centres = FACE_800.block_intervals().mean(axis=1)
    c, d = block_pair_proposals(beams.nearest, centres, 0.08, 72.0)
    assert len(c) > 0
    pts = beams.xy[np.isfinite(beams.ranges)]
    px, py = sort_by_x(pts)
    assert np.all(np.diff(px) >= 0) and sorted(zip(px, py)) == sorted(map(tuple, pts))
    assert np.array_equal(inner_row_cost(pts, c, d, FACE_800, 0.06, (px, py)), inner_row_cost(pts, c, d, FACE_800, 0.06))
    with np.errstate(all="ignore"):
        fb = face_beams(beams, c, d, 0.46, 512)
    along = beams.cos[fb.idx] * d[:, :1] + beams.sin[fb.idx] * d[:, 1:]
    assert np.array_equal(fb.along, along)
    assert np.array_equal(fb.t, fb.along * fb.r_line - (d[:, :1] * c[:, :1] + d[:, 1:] * c[:, 1:]), equal_nan=True)


def test_rows_behind_a_face_merge_into_it_nearest_first():
    """`merge_rows_behind` (both classical detectors' suppression): a parallel face 0.35-1.25 m
    behind a face and in line with it is the same pallet's inner row: merged, the face in
    front keeping the better score; a face aside, turned, or in front is left alone."""
    from pallet_bench.segments import merge_rows_behind

    #          front      inner row   back row    0.3 m aside  turned 30 deg  another pallet
    x = [2.0, 2.5275, 3.055, 2.5275, 2.5275, 4.0]
    y = [0.0, 0.0, 0.0, 0.3, 0.05, 0.0]
    turn = np.radians(30)
    dx = [0.0, 0.0, 0.0, 0.0, -np.sin(turn), 0.0]
    dy = [1.0, 1.0, 1.0, 1.0, np.cos(turn), 1.0]
    nx, ny = [-1.0] * 6, [0.0] * 6                       # all face the sensor at the origin
    nx[4], ny[4] = -np.cos(turn), -np.sin(turn)
    score = [0.4, 0.9, 0.3, 0.8, 0.7, 0.6]
    alive = [True] * 6
    merge_rows_behind(score, x, y, dx, dy, nx, ny, alive, [0, 1, 3, 4, 2, 5])
    assert alive == [True, False, False, True, True, True]
    assert score == [0.9, 0.9, 0.3, 0.8, 0.7, 0.6]
    # the order matters in a chain: face 1 is 0.6 m behind face 0, face 2 0.9 m behind face 1
    # but 1.5 m behind face 0; visited nearest first, 0 takes 1 in and 2 stays its own; had
    # 1 gone first it would have taken 2, then 0 both. A face 0.2 m behind (3) is not a row.
    x, y = [2.0, 2.6, 3.5, 2.2], [0.0] * 4
    score, alive = [0.4, 0.9, 0.3, 0.5], [True] * 4
    merge_rows_behind(score, x, y, [0.0] * 4, [1.0] * 4, [-1.0] * 4, [0.0] * 4, alive, [0, 3, 1, 2])
    assert alive == [True, False, True, True] and score == [0.9, 0.9, 0.3, 0.5]
    score, alive = [0.4, 0.9, 0.3, 0.5], [True] * 4
    merge_rows_behind(score, x, y, [0.0] * 4, [1.0] * 4, [-1.0] * 4, [0.0] * 4, alive, [1, 0, 3, 2])
    assert alive == [True, False, False, True] and score == [0.9, 0.9, 0.3, 0.5]
