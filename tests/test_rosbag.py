"""`rosbag:PATH[#TOPIC]` on the real leg_tracker bag and on small bags written here."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from bagmaker import write_bag  # noqa: E402

from pallet_bench.errors import DatasetError  # noqa: E402
from pallet_bench.sources import open_dataset, summarize  # noqa: E402


def test_real_bag(rosbag_path):
    src = open_dataset(f"rosbag:{rosbag_path}")
    (seq,) = list(src.sequences())
    assert seq.name == "demo_stationary_simple_environment/scan"
    assert len(seq) == 1265
    s = seq.scans[0]
    assert s.beams == 512
    assert s.angle_min == pytest.approx(-np.pi / 2, abs=1e-6)
    assert s.angle_increment == pytest.approx(0.006135923, rel=1e-6)
    assert s.range_max == pytest.approx(5.6, abs=1e-6)
    st = seq.stamps
    assert np.all(np.diff(st) > 0)
    assert 1 / np.median(np.diff(st)) == pytest.approx(10.0, abs=0.2)
    assert seq.truth.pallets is None and seq.truth.pallet_count is None      # unknown
    assert 0.5 < np.mean([np.isnan(x.ranges).mean() for x in seq.scans]) < 0.8   # README: ~66 % no return
    assert src.extra_info()["rosbag"]["topics"] == ["/scan"]


def test_real_bag_topic_selection(rosbag_path):
    assert [s.name for s in open_dataset(f"rosbag:{rosbag_path}#scan").sequences()] == \
        ["demo_stationary_simple_environment/scan"]
    with pytest.raises(DatasetError, match="no LaserScan topic '/front'"):
        open_dataset(f"rosbag:{rosbag_path}#/front")


def test_truncated_bag(rosbag_path, tmp_path):
    bad = tmp_path / "cut.bag"
    bad.write_bytes(rosbag_path.read_bytes()[:500_000])
    with pytest.raises(DatasetError, match="cut.bag: not a readable ROS bag"):
        list(open_dataset(f"rosbag:{bad}").sequences())


def _scan_rows(n, t0=100.0, beams=50):
    return [(int((t0 + 0.1 * i) * 1e9), t0 + 0.1 * i, np.full(beams, 2.0 + 0.01 * i), -1.0, 0.04) for i in range(n)]


def test_odometry_interpolated_with_yaw_from_quaternion(tmp_path):
    scans = _scan_rows(10)
    odom = [(int((99.0 + 0.5 * k) * 1e9), 99.0 + 0.5 * k, 1.0 * k, 0.0, 0.2 * k) for k in range(6)]
    bag = write_bag(tmp_path / "odo.bag", scans=scans, odom=odom)
    (seq,) = list(open_dataset(f"rosbag:{bag}").sequences())
    assert seq.has_odometry
    # scan at t = 100.0 + 0.1 i; odom x = 2 (t - 99), yaw = 0.4 (t - 99)
    for i, s in enumerate(seq.scans):
        t = 100.0 + 0.1 * i
        assert s.odom == pytest.approx([2 * (t - 99), 0.0, 0.4 * (t - 99)], abs=1e-6)


def test_zero_header_stamp_uses_bag_time_and_duplicates_are_dropped(tmp_path):
    rows = _scan_rows(6)
    rows[2] = (rows[2][0], 0.0, *rows[2][2:])           # header stamp 0 -> bag time
    rows.insert(4, rows[3])                              # a duplicate stamp
    bag = write_bag(tmp_path / "dup.bag", scans=rows)
    src = open_dataset(f"rosbag:{bag}")
    (seq,) = list(src.sequences())
    assert len(seq) == 6
    assert seq.stamps[2] == pytest.approx(100.2, abs=1e-6)
    assert np.all(np.diff(seq.stamps) > 0)
    assert src.extra_info()["rosbag"]["duplicates_dropped"] == {"/scan": 1}


def test_two_laser_topics_are_two_sequences(tmp_path):
    bag = write_bag(tmp_path / "two.bag", scans=_scan_rows(4), topic="/front/scan", extra_topic="/rear/scan")
    info = summarize(open_dataset(f"rosbag:{bag}"))
    assert info["sequences"] == 2 and info["frames"] == 8
    names = [s.name for s in open_dataset(f"rosbag:{bag}").sequences()]
    assert names == ["two/front/scan", "two/rear/scan"]
    assert [s.name for s in open_dataset(f"rosbag:{bag}#rear/scan").sequences()] == ["two/rear/scan"]
    for empty in ("#", "#/"):      # a '#' with no topic is a mistake, not "every topic"
        with pytest.raises(DatasetError, match="no topic after '#'"):
            open_dataset(f"rosbag:{bag}{empty}")


def test_a_bag_path_with_a_hash(tmp_path):
    """'runs#3/two.bag' was split at its first '#' ('runs' does not exist); a ROS name holds
    no '#', so the topic follows the last one."""
    (tmp_path / "runs#3").mkdir()
    bag = write_bag(tmp_path / "runs#3" / "two.bag", scans=_scan_rows(4), topic="/front/scan", extra_topic="/rear/scan")
    assert len(list(open_dataset(f"rosbag:{bag}").sequences())) == 2
    assert [s.name for s in open_dataset(f"rosbag:{bag}#/rear/scan").sequences()] == ["two/rear/scan"]


def test_bag_without_laserscan(tmp_path):
    bag = write_bag(tmp_path / "talk.bag", strings=[(10**9, "hello")])
    with pytest.raises(DatasetError, match=r"talk.bag: no sensor_msgs/LaserScan topic; topics: /chatter"):
        open_dataset(f"rosbag:{bag}")


def test_missing_bag(tmp_path):
    with pytest.raises(DatasetError, match="nothing.bag: no such bag file"):
        open_dataset(f"rosbag:{tmp_path}/nothing.bag")


def test_negative_increment_scan_is_reversed(tmp_path):
    rows = [(10**9 * (i + 1), float(i + 1), np.arange(5, dtype=float) + 1, 1.0, -0.1) for i in range(3)]
    (seq,) = list(open_dataset(f"rosbag:{write_bag(tmp_path / 'neg.bag', scans=rows)}").sequences())
    s = seq.scans[0]
    assert s.angle_increment == pytest.approx(0.1) and s.angle_min == pytest.approx(0.6)
    assert list(s.ranges) == [5, 4, 3, 2, 1]
