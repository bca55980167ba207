"""Full-circle (360 deg) scans: the seam between the last beam and the first is put where
nothing near stands, so a pallet straight behind the sensor is found like any other."""
from __future__ import annotations

import numpy as np
import pytest
from detector_scenes import face_pose, scan_of

from pallet_bench.plugins import load_detector
from pallet_bench.scan import Scan
from pallet_bench.segments import is_full_circle, roll_seam
from pallet_bench.sim.world import World


def ring_room(pallet_bearing_deg: float | None = None) -> World:
    w = World()
    corners = [(-6.0, -6.0), (6.0, -6.0), (6.0, 6.0), (-6.0, 6.0)]
    for a, b in zip(corners, corners[1:] + corners[:1]):
        w.add_wall(a, b)
    if pallet_bearing_deg is not None:
        w.add_pallet(face_pose(2.5, pallet_bearing_deg, 0.0))
    return w


def _sorted_points(scan: Scan) -> np.ndarray:
    p = np.round(scan.points(), 9)
    return p[np.lexsort(p.T[::-1])]


def test_only_full_circle_scans_are_rolled():
    s3000 = scan_of(ring_room(), fov_deg=190.0, resolution_deg=0.25)
    assert not is_full_circle(s3000)
    assert roll_seam(s3000) is s3000
    ring = scan_of(ring_room(), fov_deg=359.5, resolution_deg=0.5)     # 720 beams, 0.5 deg apart
    assert ring.beams == 720 and is_full_circle(ring)


def test_the_seam_goes_where_nothing_near_stands_and_the_points_stay():
    w = ring_room()
    for bearing in (0.0, 90.0, 180.0, -90.0):          # near boxes all round, 1 m away
        b = np.radians(bearing)
        w.add_box(np.cos(b), np.sin(b), 0.3, 0.3, 0.0)
    scan = scan_of(w, fov_deg=359.5, resolution_deg=0.5)
    rolled = roll_seam(scan)
    seam = np.degrees(rolled.angle_min)
    # each box spans +-9 deg; the seam keeps its 15 deg clear of them (in a corner's direction)
    gaps = [abs((seam - bearing + 180.0) % 360.0 - 180.0) for bearing in (0.0, 90.0, 180.0, -90.0)]
    assert min(gaps) > 24.0, f"seam at {seam:.1f} deg, {min(gaps):.1f} deg from a box"
    assert rolled.beams == scan.beams
    np.testing.assert_allclose(_sorted_points(rolled), _sorted_points(scan), atol=1e-9)


def test_a_repeated_first_direction_is_dropped_not_rolled_into_the_middle():
    # -180..+180 deg inclusive: 721 beams, the last one reads the first direction again
    scan = scan_of(ring_room(175.0), fov_deg=360.0, resolution_deg=0.5)
    assert scan.beams == 721
    rolled = roll_seam(scan)
    assert rolled.beams == 720
    first = Scan.create(scan.ranges[:720], scan.angle_min, scan.angle_increment)
    np.testing.assert_allclose(_sorted_points(rolled), _sorted_points(first), atol=1e-9)


@pytest.mark.parametrize("detector", ["lines", "icp"])
@pytest.mark.parametrize("fov", [359.5, 360.0])
@pytest.mark.parametrize("bearing", [170.0, 180.0, -175.0])
def test_a_pallet_across_the_unrolled_seam_is_found(detector, fov, bearing):
    if detector == "icp":
        pytest.importorskip("open3d", reason="the icp detector needs open3d (extra [icp])")
    scan = scan_of(ring_room(bearing), fov_deg=fov, resolution_deg=0.5)
    truth = face_pose(2.5, bearing, 0.0)
    _, det = load_detector(detector)
    found = [d for d in det.detect(scan) if d.score >= 0.5]
    assert len(found) == 1
    d = found[0]
    assert np.hypot(d.x - truth[0], d.y - truth[1]) < 0.03
    assert abs((d.yaw - truth[2] + np.pi) % (2 * np.pi) - np.pi) < np.radians(3)


def test_icp_source_window_across_the_seam_goes_on_at_the_other_end():
    pytest.importorskip("open3d", reason="the icp detector needs open3d (extra [icp])")
    from pallet_bench_icp.detector import _Beams
    # an even ring of returns 3 m away: the seam stays where it is (k = 0, at -180 deg)
    scan = Scan.create(np.full(720, 3.0), -np.pi, np.radians(0.5))
    _, det = load_detector("icp")
    beams = _Beams(scan, det.config.max_range)
    assert beams.full_circle and beams.angle_min == scan.angle_min
    pts = det._near_points(beams, np.array([[-3.0, 0.001]]))    # a face just left of straight behind
    bearing = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    assert (bearing > 150).any() and (bearing < -150).any()     # both sides of the seam
    assert np.abs(bearing).min() > 90                          # and nothing ahead
