"""The simulator's world, sensor model, visibility, ground truth and odometry."""
from __future__ import annotations

import numpy as np
import pytest

from pallet_bench.errors import ConfigError
from pallet_bench.pallet import FACE_800, relative
from pallet_bench.sim.raycast import cast, cast_dense
from pallet_bench.sim.render import MIN_BLOCK_BEAMS, render
from pallet_bench.sim.sensor import PRESETS, S3000, SensorModel, sensor_from_config
from pallet_bench.sim.trajectory import OdometryModel, sample, straight
from pallet_bench.sim.world import World

FACING = np.pi  # a face straight ahead of the sensor, facing it


def _render(world, poses, sensor=S3000, seed=0, odometry=None):
    poses = np.atleast_2d(np.asarray(poses, float))
    return render("t", world, poses, sensor, np.random.default_rng([seed, 1]), np.random.default_rng([seed, 2]),
                  odometry)


def _pallet_world(x=3.0, y=0.0, yaw=FACING, wall_at=None):
    w = World()
    w.add_pallet([x, y, yaw])
    if wall_at is not None:
        w.add_wall((wall_at, -2.0), (wall_at, 2.0))
    return w


def test_raycast_hits_segment_and_circle_exactly():
    segs = np.array([[2.0, -1.0, 2.0, 1.0]])
    circles = np.array([[0.0, 3.0, 0.5]])
    dist, hit, cosi = cast(np.zeros(2), 0.0, np.pi / 2, 3, segs, circles, 10.0)
    assert dist[0] == pytest.approx(2.0) and hit[0] == 0 and cosi[0] == pytest.approx(1.0)
    assert dist[1] == pytest.approx(2.5) and hit[1] == 1 and cosi[1] == pytest.approx(1.0)
    assert np.isinf(dist[2]) and hit[2] == -1


@pytest.mark.parametrize("fov, beams", [(190.0, 761), (270.0, 541), (360.0, 720), (30.0, 7)])
def test_fast_cast_equals_every_beam_against_every_segment(fov, beams):
    from pallet_bench.sim.scenarios import GroupSpec, build_scene

    g = GroupSpec(name="x", path="turn", pallets=(2, 2), boxes=(4, 4), racks=(1, 1), half_pallets=(1, 1),
                  box_rows=(1, 1), rack_legs=(1, 1), people=(2, 2))
    world, poses = build_scene(g, np.random.default_rng(7), 16.0)
    segs, _, circles = world.at(0.5)
    inc = np.radians(fov) / beams
    for pose in poses[::25]:
        a0 = pose[2] - np.radians(fov) / 2
        dist, hit, _ = cast(pose[:2], a0, inc, beams, segs, circles, 30.0)
        ref, ref_hit = cast_dense(pose[:2], a0 + inc * np.arange(beams), segs, circles, 30.0)
        assert np.array_equal(np.isfinite(dist), np.isfinite(ref))
        assert np.allclose(dist[np.isfinite(dist)], ref[np.isfinite(ref)], atol=1e-9)
        same = hit == ref_hit      # ties (a shared corner) may pick either segment
        assert same.mean() > 0.99


def test_pallet_in_front_is_visible_with_beams_counted():
    seq = _render(_pallet_world(), np.zeros(3))
    beams = seq.meta["face_beams"][0, 0]
    # 345 mm of block on the 800 face at 3 m and 0.25 deg: about 26 beams
    assert 20 <= beams <= 30
    # 100 / 145 / 100 mm blocks: ~7.6 / 11 / 7.6 beams
    assert list(seq.meta["block_beams"][0, 0]) in ([7, 11, 7], [8, 11, 7], [7, 11, 8], [7, 12, 7], [8, 11, 8])
    assert seq.truth.visible[0, 0]


def test_a_face_with_one_block_hidden_is_present_but_not_visible():
    world = _pallet_world()
    # a post 1 m in front of the sensor-left outer block (y 0.30-0.40 at x = 3) shadows it
    world.add_box(2.0, 0.35 * 2.0 / 3.0, 0.1, 0.1, 0.0)
    seq = _render(world, np.zeros(3))
    outer, middle, shadowed = seq.meta["block_beams"][0, 0]
    assert shadowed == 0 and middle >= 10 and outer >= 7   # two blocks and an opening still in the scan
    assert not seq.truth.visible[0, 0]
    # ...but partly visible: training takes it as a pallet, evaluation does not require it
    assert seq.truth.partly_visible[0, 0] and seq.truth.seen(0)[0]
    assert seq.truth.in_sensor_frame(0).shape == (0, 3) and seq.truth.in_sensor_frame(0, partly=True).shape == (1, 3)
    seq = _render(world, np.array([0.0, -0.6, 0.0]))       # stepped aside: the post no longer covers it
    assert seq.meta["block_beams"][0, 0].min() >= MIN_BLOCK_BEAMS and seq.truth.visible[0, 0]


def test_a_face_too_far_or_too_oblique_for_its_blocks_is_not_visible():
    near_oblique = _render(_pallet_world(x=3.0, yaw=FACING + np.radians(60)), np.zeros(3))
    assert near_oblique.meta["block_beams"][0, 0].min() >= MIN_BLOCK_BEAMS and near_oblique.truth.visible[0, 0]
    # at 6 m and 70 deg an outer block is 3.4 cm wide as seen: 1-2 beams at 0.25 deg
    far_oblique = _render(_pallet_world(x=6.0, yaw=FACING + np.radians(70)), np.zeros(3))
    assert 0 < far_oblique.meta["block_beams"][0, 0].min() < MIN_BLOCK_BEAMS
    assert not far_oblique.truth.visible[0, 0]


def test_pallet_behind_a_wall_is_not_visible():
    seq = _render(_pallet_world(wall_at=1.5), np.zeros(3))
    assert seq.meta["face_beams"][0, 0] == 0 and not seq.truth.visible[0, 0]


def test_pallet_outside_the_field_of_view_is_not_visible():
    seq = _render(_pallet_world(x=-3.0, yaw=0.0), np.zeros(3))  # behind the sensor, facing it
    assert not seq.truth.visible[0, 0]
    narrow = S3000.replace(fov_deg=60.0)
    seq = _render(_pallet_world(x=1.0, y=2.0, yaw=-np.pi / 2), np.zeros(3), narrow)
    assert not seq.truth.visible[0, 0]



def test_a_field_of_view_past_180_deg_sees_the_faces_its_beams_hit():
    """A 360 deg scanner starting at 0 deg (or 270 deg from -45 deg) covers bearings past
    +-180 deg: a face there gets its beams and is visible (the centre test once compared
    the bearing in [-180, 180] with [angle_min, angle_max] and missed it)."""
    for sensor in (S3000.replace(fov_deg=360.0, angle_min_deg=0.0), S3000.replace(fov_deg=270.0, angle_min_deg=-45.0)):
        w = World()
        w.add_pallet([-3.0, 0.0, 0.0])            # behind: bearing 180 deg
        b = np.radians(-150.0)                    # bearing -150 deg (210 deg), facing the sensor
        w.add_pallet([3.0 * np.cos(b), 3.0 * np.sin(b), b + np.pi])
        seq = _render(w, np.zeros(3), sensor)
        beams = seq.meta["block_beams"][0]
        assert (beams >= MIN_BLOCK_BEAMS).all(), beams
        assert seq.truth.visible[0].all() and seq.truth.partly_visible[0].all()

def test_pallet_seen_from_its_back_or_side_has_no_front_face_beams():
    seq = _render(_pallet_world(yaw=0.0), np.zeros(3))          # front face points away
    assert seq.meta["face_beams"][0, 0] == 0 and not seq.truth.visible[0, 0]
    seq = _render(_pallet_world(yaw=np.pi / 2), np.zeros(3))    # 1200 side towards the sensor
    assert not seq.truth.visible[0, 0]
    assert np.sum(np.isfinite(seq.scans[0].ranges)) > 0          # ...but the side is physically there


def test_scan_points_near_the_ground_truth_face_lie_on_the_800_face():
    world = World()
    world.add_pallet([2.0, 0.5, FACING + 0.4])
    poses = np.array([[0.0, 0.0, 0.0], [0.3, -0.1, 0.1]])
    seq = _render(world, poses)
    for t in range(len(seq)):
        face = seq.truth.in_sensor_frame(t)[0]            # gt via the sensor pose
        pts = seq.scans[t].points()
        rel = relative(np.broadcast_to(face, (len(pts), 3)), np.c_[pts, np.zeros(len(pts))])
        depth, along = -rel[:, 0], rel[:, 1]              # face frame: x out of the face
        near = (np.abs(along) < FACE_800.width / 2) & (np.abs(depth) < 0.1)
        assert near.sum() >= 10
        assert np.median(np.abs(depth[near])) < 0.015      # noise is ~1 cm
        assert np.mean(np.abs(depth[near]) < 0.04) > 0.8   # block sides give the few others
        # the points span the face's blocks: outer block edges are ~0.8 m apart
        assert np.ptp(along[near]) > 0.6


def test_quantisation_nan_and_max_range():
    world = World()
    world.add_wall((2.0, -5.0), (2.0, 5.0))
    seq = _render(world, np.zeros((5, 3)))
    r = np.concatenate([s.ranges for s in seq.scans])
    ok = np.isfinite(r)
    assert ok.sum() > 0
    assert np.allclose(r[ok] * 100, np.round(r[ok] * 100), atol=1e-3)   # 1 cm steps
    # nothing within range: NaN, never 0 or inf
    short = _render(world, np.zeros((2, 3)), S3000.replace(range_max=1.5))
    assert all(np.all(np.isnan(s.ranges)) for s in short.scans)
    empty = _render(World(), np.zeros((2, 3)))
    assert all(np.all(np.isnan(s.ranges)) for s in empty.scans)
    far = _render(world, np.zeros((3, 3)), S3000.replace(range_max=4.0))
    fr = np.concatenate([s.ranges for s in far.scans])
    assert np.nanmax(fr) <= 4.0 and np.isfinite(fr).any()


def test_dropout_fraction_is_near_the_configured_value():
    world = World()
    world.add_wall((-5.0, 3.0), (5.0, 3.0))
    world.add_wall((3.0, -5.0), (3.0, 3.0))
    world.add_wall((-3.0, -5.0), (-3.0, 3.0))
    sensor = S3000.replace(dropout_prob=0.1, fov_deg=160.0)
    seq = _render(world, np.zeros((20, 3)), sensor)
    r = np.stack([s.ranges for s in seq.scans])
    none = _render(world, np.zeros((20, 3)), sensor.replace(dropout_prob=0.0))
    hits = np.isfinite(np.stack([s.ranges for s in none.scans]))
    assert 0.08 < np.mean(np.isnan(r[hits])) < 0.12


def test_noise_matches_the_configured_std():
    world = World()
    world.add_wall((3.0, -20.0), (3.0, 20.0))
    sensor = S3000.replace(noise_std_m=0.02, step_prob=0.0, outlier_prob=0.0, quantisation_m=0.0, fov_deg=60.0,
                           mixed_pixel_prob=0.0)
    seq = _render(world, np.zeros((10, 3)), sensor)
    r = np.stack([s.ranges for s in seq.scans])
    truth = 3.0 / np.cos(seq.scans[0].angles())
    assert np.nanstd(r - truth) == pytest.approx(0.02, rel=0.1)


def _box_before_wall(sensor):
    world = World()
    world.add_box(2.0, 0.0, 0.2, 0.5, 0.0)          # front face at x = 1.9
    world.add_wall((5.0, -10.0), (5.0, 10.0))
    scan = _render(world, np.zeros((1, 3)), sensor).scans[0]
    return scan.ranges * np.cos(scan.angles())


def test_mixed_pixels_fall_between_foreground_and_background():
    sensor = S3000.replace(mixed_pixel_prob=1.0, mixed_pixel_depth_m=0.0, mixed_pixel_uniform=0.0, noise_std_m=0.0, step_prob=0.0,
                           outlier_prob=0.0, fov_deg=60.0)
    x = _box_before_wall(sensor)
    assert np.sum((x > 2.2) & (x < 4.9)) >= 2          # uniform between: both edges of the box
    assert np.sum((x > 2.2) & (x < 4.9)) <= 2          # one per edge, nowhere else
    x = _box_before_wall(sensor.replace(mixed_pixel_prob=0.0))
    assert np.sum((x > 1.95) & (x < 4.9)) == 0
    # the default (PDT-fitted) model trails the near surface by a few cm
    x = _box_before_wall(sensor.replace(mixed_pixel_depth_m=0.075))
    trail = x[(x > 1.92) & (x < 4.9)]
    assert trail.size == 2 and np.all(trail < 2.6)


def test_configurable_geometry_541_beams_270_deg():
    s300 = PRESETS["s300"]
    assert s300.beams == 541 and np.degrees(s300.angle_increment) == pytest.approx(0.5)
    world = World()
    world.add_wall((-4.0, 2.0), (4.0, 2.0))
    scan = _render(world, np.zeros((1, 3)), s300).scans[0]
    assert scan.beams == 541 and np.degrees(scan.fov) == pytest.approx(270.0)
    assert np.degrees(scan.angle_min) == pytest.approx(-135.0)
    bag = sensor_from_config("bag512")
    assert bag.beams == 512 and np.degrees(bag.angle_min) == pytest.approx(-90.0)
    assert np.degrees(bag.angles()[-1]) == pytest.approx(89.65, abs=0.02)
    custom = sensor_from_config({"preset": "s3000", "fov_deg": 180.0, "beams": 181, "rate_hz": 25.0})
    assert custom.beams == 181 and np.degrees(custom.angle_increment) == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="unknown setting"):
        sensor_from_config({"fov": 10})
    with pytest.raises(ConfigError, match="fov_deg"):
        SensorModel(fov_deg=-1)


def test_frames_are_stamped_at_the_sensor_rate():
    poses = sample(straight(np.zeros(3), 2.0), 0.5, 16.0, stop_ramp_m=0.0)
    seq = _render(World(), poses[:10])
    assert np.allclose(np.diff(seq.stamps), 1 / 16)


def test_odometry_drifts_but_stays_bounded():
    path = sample(straight(np.zeros(3), 10.0), 1.0, 16.0, stop_ramp_m=0.0)
    errors = []
    for seed in range(10):
        odom = OdometryModel().run(path, np.random.default_rng(seed))
        assert np.allclose(odom[0], 0.0)
        # compare the motion odometry reports with the true motion (both start at 0, 0, 0)
        true_rel = relative(path[0], path[-1])
        errors.append(np.hypot(*(odom[-1, :2] - true_rel[:2])))
    errors = np.array(errors)
    assert np.all(errors > 1e-4)            # drift exists
    assert np.all(errors < 1.0)             # < 10 % of the 10 m travelled
    assert np.mean(errors) < 0.5


def test_sequence_odometry_is_in_the_scans():
    poses = sample(straight(np.zeros(3), 3.0), 1.0, 16.0, stop_ramp_m=0.0)
    seq = _render(World(), poses, odometry=OdometryModel())
    assert seq.has_odometry
    odom = np.stack([s.odom for s in seq.scans])
    assert odom[-1, 0] == pytest.approx(3.0, abs=0.3) and not np.allclose(odom[:, 1], 0.0)


def test_partly_visible_survives_the_npz_format_and_frame_averaging(tmp_path):
    from pallet_bench.scan import average_frames
    from pallet_bench.sources.npz import read_sequence, write_sequence

    world = _pallet_world()
    world.add_box(2.0, 0.35 * 2.0 / 3.0, 0.1, 0.1, 0.0)             # one block hidden
    poses = np.array([[0.0, 0.0, 0.0], [0.0, -0.6, 0.0], [0.0, 0.0, 0.0], [0.0, -0.6, 0.0]])
    seq = _render(world, poses)
    assert list(seq.truth.visible[:, 0]) == [False, True, False, True]
    assert seq.truth.partly_visible[:, 0].all()
    back = read_sequence(write_sequence(tmp_path / "s.npz", seq))
    assert np.array_equal(back.truth.partly_visible, seq.truth.partly_visible)
    assert np.array_equal(back.truth.visible, seq.truth.visible)
    two = average_frames(seq, 2)
    assert list(two.truth.visible[:, 0]) == [True, True] and two.truth.partly_visible.shape == (2, 1)
