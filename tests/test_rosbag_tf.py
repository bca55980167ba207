"""A bag's lasers are placed on the vehicle by its tf tree: `Scan.odom` is the laser's pose
in the odometry frame, so a static object stays put in that frame while the vehicle
drives and turns, for a laser off the base's centre, one facing backwards, one mounted
upside down, and a tf tree of several links."""
import logging

import numpy as np
import pytest
from bagmaker import write_bag

from pallet_bench.pallet import compose
from pallet_bench.sources import open_dataset

pytest.importorskip("rosbags")

TARGET = np.array([3.0, 1.0])         # a static object in the odometry frame
Q_ID = (0.0, 0.0, 0.0, 1.0)


def q_yaw(yaw):
    return (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))


def base_path(n=12):
    """Drives 0.6 m while turning 135 deg: a mount error shows as metres of drift."""
    return [np.array([0.05 * i, 0.02 * i, np.radians(-45 + 12.0 * i)]) for i in range(n)]


def scan_rows(laser_poses, mirrored=False, t0=100.0):
    """Three beams around the target's bearing in each laser frame (a mirrored laser
    counts its angles clockwise)."""
    rows = []
    for i, p in enumerate(laser_poses):
        d = TARGET - p[:2]
        bearing = np.arctan2(d[1], d[0]) - p[2]
        if mirrored:
            bearing = -bearing
        r = float(np.hypot(*d))
        rows.append((int((t0 + 0.1 * i) * 1e9), t0 + 0.1 * i, [r, r, r], float(bearing) - 0.001, 0.001))
    return rows


def odom_rows(poses, t0=100.0):
    return [(int((t0 + 0.1 * i) * 1e9), t0 + 0.1 * i, *p) for i, p in enumerate(poses)]


def target_in_odom_frame(scan):
    """The middle beam's return in the odometry frame through `Scan.odom`."""
    a = scan.angles()[1]
    return compose(scan.odom, [scan.ranges[1] * np.cos(a), scan.ranges[1] * np.sin(a), 0.0])[:2]


def test_laser_ahead_of_the_base_from_tf_static(tmp_path):
    mount = np.array([0.3, -0.1, 0.0])
    bases = base_path()
    lasers = [compose(b, mount) for b in bases]
    bag = write_bag(tmp_path / "ahead.bag", scans=scan_rows(lasers), odom=odom_rows(bases),
                    tf_static=[(10**9, 1.0, "base_link", "laser", (0.3, -0.1, 0.4), Q_ID)])
    src = open_dataset(f"rosbag:{bag}")
    (seq,) = list(src.sequences())
    for s, want in zip(seq.scans, lasers):
        assert s.odom == pytest.approx(want, abs=1e-9)
        assert target_in_odom_frame(s) == pytest.approx(TARGET, abs=1e-4)
    assert seq.meta["mount"] == {"base": "base_link", "frame": "laser", "x": 0.3, "y": -0.1, "yaw_deg": 0.0,
                                 "mirrored": False}
    assert src.extra_info()["rosbag"]["laser_mounts"]["/scan"]["x"] == 0.3
    # the base's pose alone would put the target up to ~0.4 m off (the old behaviour)
    off = [np.hypot(*(compose(b, [s.ranges[1] * np.cos(s.angles()[1]), s.ranges[1] * np.sin(s.angles()[1]), 0])[:2]
                      - TARGET)) for b, s in zip(bases, seq.scans)]
    assert max(off) > 0.25


def test_front_and_rear_laser_on_a_tf_chain_with_odom_combined(tmp_path):
    """odom_combined -> base_footprint moves (on /tf, no Odometry topic); base_footprint ->
    base_link -> the lasers are fixed, the rear laser facing backwards; tf1-style, the
    fixed links are repeated on /tf."""
    front, rear = np.array([0.45, 0.0, 0.0]), np.array([-0.45, 0.05, np.pi])
    bases = base_path()
    t = [100.0 + 0.1 * i for i in range(len(bases))]
    tf = [(int(ti * 1e9), ti, "odom_combined", "base_footprint", (b[0], b[1], 0.0), q_yaw(b[2]))
          for ti, b in zip(t, bases)]
    for ti in t:                          # tf1's static_transform_publisher repeats its values
        tf += [(int(ti * 1e9), ti, "base_footprint", "base_link", (0.02, 0.0, 0.1), Q_ID),
               (int(ti * 1e9), ti, "/base_link", "/front_laser", (0.43, 0.0, 0.2), Q_ID),
               (int(ti * 1e9), ti, "base_link", "rear_laser", (-0.47, 0.05, 0.2), q_yaw(np.pi))]
    f_rows = scan_rows([compose(b, front) for b in bases])
    r_rows = scan_rows([compose(b, rear) for b in bases])
    bag = write_bag(tmp_path / "fr.bag", scans=f_rows, tf=tf, topic="/front/scan", frame="front_laser")
    bag2 = write_bag(tmp_path / "rear.bag", scans=r_rows, tf=tf, topic="/rear/scan", frame="rear_laser")
    for b, mount in ((bag, front), (bag2, rear)):
        src = open_dataset(f"rosbag:{b}")
        (seq,) = list(src.sequences())
        assert src.odometry_from == "/tf odom_combined -> base_footprint"
        assert seq.meta["mount"]["base"] == "base_footprint"
        for s, base in zip(seq.scans, bases):
            assert s.odom == pytest.approx(compose(base, mount), abs=1e-9)
            assert target_in_odom_frame(s) == pytest.approx(TARGET, abs=1e-4)


def test_upside_down_laser_is_mirrored_back(tmp_path):
    mount = np.array([0.2, 0.0, np.radians(30)])
    bases = base_path(6)
    lasers = [compose(b, mount) for b in bases]
    roll_pi_then_yaw = (float(np.cos(mount[2] / 2)), float(np.sin(mount[2] / 2)), 0.0, 0.0)   # Rz(30) Rx(180)
    bag = write_bag(tmp_path / "flip.bag", scans=scan_rows(lasers, mirrored=True), odom=odom_rows(bases),
                    tf_static=[(10**9, 1.0, "base_link", "laser", (0.2, 0.0, 0.3), roll_pi_then_yaw)])
    (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert seq.meta["mount"]["mirrored"] is True
    assert seq.meta["mount"]["yaw_deg"] == pytest.approx(30.0, abs=1e-6)
    for s, want in zip(seq.scans, lasers):
        assert s.angle_increment > 0
        assert s.odom == pytest.approx(want, abs=1e-9)
        assert target_in_odom_frame(s) == pytest.approx(TARGET, abs=1e-4)


def test_odometry_without_a_mount_is_the_base_pose_with_a_warning(tmp_path, caplog):
    bases = base_path(4)
    bag = write_bag(tmp_path / "nomount.bag", scans=scan_rows(bases), odom=odom_rows(bases))
    with caplog.at_level(logging.WARNING):
        (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert seq.meta["mount"] is None
    assert np.stack([s.odom for s in seq.scans]) == pytest.approx(np.stack(bases), abs=1e-9)
    assert "no static tf from the odometry's base base_link to the laser frame 'laser'" in caplog.text


def test_a_moving_link_is_no_mount(tmp_path, caplog):
    """A laser on a pan unit: its link changes, so it is not a mount (and not odometry)."""
    bases = base_path(4)
    tf = [(int((100.0 + 0.1 * i) * 1e9), 100.0 + 0.1 * i, "base_link", "laser", (0.3, 0.0, 0.2), q_yaw(0.1 * i))
          for i in range(4)]
    bag = write_bag(tmp_path / "pan.bag", scans=scan_rows(bases), odom=odom_rows(bases), tf=tf)
    with caplog.at_level(logging.WARNING):
        (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert seq.meta["mount"] is None and seq.has_odometry
    assert "no static tf" in caplog.text


def test_tf_odometry_needs_a_moving_odom_link(tmp_path):
    """A bag whose only tf is the fixed mount has no odometry."""
    bag = write_bag(tmp_path / "still.bag", scans=scan_rows(base_path(3)),
                    tf_static=[(10**9, 1.0, "base_link", "laser", (0.3, 0.0, 0.2), Q_ID)])
    (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert not seq.has_odometry
    assert seq.meta["mount"]["x"] == 0.3        # still placed on its base


@pytest.mark.parametrize("definitions", [True, False])
def test_ros2_bag_folder_with_and_without_message_definitions(tmp_path, definitions):
    """rosbag2 wrote no message definitions before Iron: such a bag is read with ROS 2's
    types (its header has no `seq`, unlike ROS 1's), stamps, ranges and tf alike."""
    mount = np.array([0.3, 0.0, 0.0])
    bases = base_path(5)
    lasers = [compose(b, mount) for b in bases]
    bag = write_bag(tmp_path / "humble", scans=scan_rows(lasers), odom=odom_rows(bases), ros2=True,
                    definitions=definitions,
                    tf_static=[(10**9, 1.0, "base_link", "laser", (0.3, 0.0, 0.2), Q_ID)])
    (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert seq.name == "humble/scan" and len(seq) == 5
    assert seq.stamps == pytest.approx(100.0 + 0.1 * np.arange(5), abs=1e-6)
    for s, want in zip(seq.scans, lasers):
        assert s.beams == 3 and s.odom == pytest.approx(want, abs=1e-9)
        assert target_in_odom_frame(s) == pytest.approx(TARGET, abs=1e-4)


def test_odometry_that_starts_late_is_named_when_the_run_falls_back(tmp_path):
    """Scans before the odometry's first message (beyond 0.2 s) have none: the run tracks
    that bag in the sensor frame and says how many frames had odometry."""
    from pallet_bench.evaluation.runner import Job, run_job

    bases = base_path(30)
    bag = write_bag(tmp_path / "late.bag", scans=scan_rows(bases), odom=odom_rows(bases)[10:])
    events = []
    r = run_job(Job(detector="lines", dataset=f"rosbag:{bag}", egomotion="odometry"),
                on_event=lambda kind, data: events.append((kind, data)))
    assert r["config"]["sensor_frame_sequences"] == ["late/scan"]
    start = next(d for k, d in events if k == "start")
    assert "late/scan, odometry in 22 of 30 frames" in start["egomotion_reason"]


def test_laser_beside_the_odometry_base_on_a_common_parent(tmp_path):
    """The odometry follows base_link while the laser hangs from base_footprint (base_link's
    parent): the mount goes up to the frame both hang from and down again."""
    bases = base_path()
    lasers = [compose(b, [0.2, -0.1, np.radians(20)]) for b in bases]   # in base_link: 0.25 - 0.05 ahead
    bag = write_bag(tmp_path / "beside.bag", scans=scan_rows(lasers), odom=odom_rows(bases), odom_child="base_link",
                    tf_static=[(10**9, 1.0, "base_footprint", "base_link", (0.05, 0.0, 0.1), Q_ID),
                               (10**9, 1.0, "base_footprint", "laser", (0.25, -0.1, 0.3), q_yaw(np.radians(20)))])
    (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert seq.meta["mount"] == {"base": "base_link", "frame": "laser", "x": 0.2, "y": -0.1, "yaw_deg": 20.0,
                                 "mirrored": False}
    for s, want in zip(seq.scans, lasers):
        assert s.odom == pytest.approx(want, abs=1e-9)
        assert target_in_odom_frame(s) == pytest.approx(TARGET, abs=1e-4)


def test_a_non_finite_transform_is_skipped(tmp_path, caplog):
    """A NaN mount would make every scan's pose NaN: it counts as damaged, like no mount."""
    bases = base_path(4)
    bag = write_bag(tmp_path / "nan.bag", scans=scan_rows(bases), odom=odom_rows(bases),
                    tf_static=[(10**9, 1.0, "base_link", "laser", (float("nan"), 0.0, 0.2), Q_ID)])
    with caplog.at_level(logging.WARNING):
        (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert seq.meta["mount"] is None and "no static tf" in caplog.text
    assert np.isfinite(np.stack([s.odom for s in seq.scans])).all()


def test_a_vehicle_standing_still_has_tf_odometry(tmp_path):
    """odom -> base_link on /tf with one value all along is odometry (the vehicle stood
    still), as before the mounts: not 'no odometry', which sent `--egomotion odometry` to
    the sensor frame with a wrong reason."""
    pose = np.array([1.0, 2.0, 0.5])
    laser = compose(pose, [0.3, 0.0, 0.0])
    tf = [(int((100.0 + 0.1 * i) * 1e9), 100.0 + 0.1 * i, "odom", "base_link", (1.0, 2.0, 0.0), q_yaw(0.5))
          for i in range(6)]
    bag = write_bag(tmp_path / "still.bag", scans=scan_rows([laser] * 6), tf=tf,
                    tf_static=[(10**9, 1.0, "base_link", "laser", (0.3, 0.0, 0.2), Q_ID)])
    src = open_dataset(f"rosbag:{bag}")
    (seq,) = list(src.sequences())
    assert src.odometry_from == "/tf odom -> base_link" and seq.has_odometry
    for s in seq.scans:
        assert s.odom == pytest.approx(laser, abs=1e-9)
        assert target_in_odom_frame(s) == pytest.approx(TARGET, abs=1e-4)


def test_a_long_tf_stream_keeps_bounded_memory():
    """Per frame the tree keeps its first and last transform and whether it changed; the
    full series only under an odometry frame. 100k transforms of 20 moving joints must not
    grow it by more than a few MB (every sample as arrays was ~43 MB)."""
    import math
    import tracemalloc
    from types import SimpleNamespace as N

    from pallet_bench.sources.rostf import TfTree

    def tr(parent, child, x, yaw):
        q = N(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        return N(header=N(frame_id=parent), child_frame_id=child,
                 transform=N(translation=N(x=x, y=0.0, z=0.0), rotation=q))

    stream = [tr("base_link", f"joint{i % 20}", 0.1 * i, 0.01 * i) for i in range(100_000)]
    odom = [tr("odom", "base_link", 0.01 * i, 0.001 * i) for i in range(1000)]
    tree = TfTree()
    tracemalloc.start()
    for i, t in enumerate(stream):
        tree.add(t, 0.01 * i, False)
    for i, t in enumerate(odom):
        tree.add(t, 0.1 * i, False)
    grown = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    assert grown < 3_000_000
    assert not tree.is_static("joint3") and tree.odometry_edge(["laser"]) == ("odom", "base_link")
    s = tree.series("base_link")
    assert s.shape == (1000, 4) and s[-1] == pytest.approx([99.9, 9.99, 0.0, 0.999])


def test_a_frame_with_two_parents_keeps_the_fixed_one_and_warns(tmp_path, caplog):
    """A broken tree: the laser is under base_link on /tf_static and under base_footprint
    on /tf (written first). The fixed link wins and the other is named in a warning."""
    bases = base_path(4)
    mount = np.array([0.3, 0.0, 0.0])
    tf = [(int((100.0 + 0.1 * i) * 1e9), 100.0 + 0.1 * i, "base_footprint", "laser", (0.1, 0.0, 0.2), Q_ID)
          for i in range(4)]
    bag = write_bag(tmp_path / "two.bag", scans=scan_rows([compose(b, mount) for b in bases]),
                    odom=odom_rows(bases), tf=tf,
                    tf_static=[(10**9, 1.0, "base_link", "laser", (0.3, 0.0, 0.2), Q_ID)])
    with caplog.at_level(logging.WARNING):
        (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert seq.meta["mount"]["base"] == "base_link" and seq.meta["mount"]["x"] == 0.3
    assert "tf frame 'laser' has the parent 'base_link' and also 'base_footprint'" in caplog.text


def test_a_tf_prefix_on_one_side_only_still_finds_the_mount(tmp_path):
    """The Odometry says `base_link`, the tf tree `robot1/base_link` (a tf_prefix): the one
    frame with that last part is the base. With two robots' frames it stays unresolved."""
    bases = base_path(4)
    mount = np.array([0.3, 0.0, 0.0])
    rows = scan_rows([compose(b, mount) for b in bases])
    one = write_bag(tmp_path / "prefix.bag", scans=rows, odom=odom_rows(bases), frame="robot1/laser",
                    tf_static=[(10**9, 1.0, "robot1/base_link", "robot1/laser", (0.3, 0.0, 0.2), Q_ID)])
    (seq,) = list(open_dataset(f"rosbag:{one}").sequences())
    assert seq.meta["mount"]["base"] == "robot1/base_link" and seq.meta["mount"]["x"] == 0.3
    for s, b in zip(seq.scans, bases):
        assert s.odom == pytest.approx(compose(b, mount), abs=1e-9)
    two = write_bag(tmp_path / "two_robots.bag", scans=rows, odom=odom_rows(bases), frame="robot1/laser",
                    tf_static=[(10**9, 1.0, "robot1/base_link", "robot1/laser", (0.3, 0.0, 0.2), Q_ID),
                               (10**9, 1.0, "robot2/base_link", "robot2/laser", (0.5, 0.0, 0.2), Q_ID)])
    (seq,) = list(open_dataset(f"rosbag:{two}").sequences())
    assert seq.meta["mount"] is None
