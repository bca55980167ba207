"""Core types: the preprocessing rule, poses, pallet geometry, settings, the .npz format."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pallet_bench import pallet as P
from pallet_bench.detection import make_config, parse_settings
from pallet_bench.errors import ConfigError, DatasetError
from pallet_bench.scan import GroundTruth, Scan, ScanSequence, average_frames, clean_ranges, frames_hash
from pallet_bench.sources.npz import read_sequence, write_npz, write_sequence


def test_preprocessing_rule_marks_invalid_readings_as_no_return():
    r = clean_ranges([np.nan, np.inf, -np.inf, 0.01, 0.5, 10.0, 30.0], range_min=0.05, range_max=30.0)
    assert r.dtype == np.float32
    assert np.isnan(r[[0, 1, 2, 3, 6]]).all()
    assert r[4] == pytest.approx(0.5) and r[5] == pytest.approx(10.0)


def test_negative_angle_increment_is_reversed_to_counter_clockwise():
    ranges = np.array([1.0, 2.0, 3.0])
    s = Scan.create(ranges, angle_min=0.5, angle_increment=-0.25)
    assert s.angle_increment == pytest.approx(0.25)
    assert s.angle_min == pytest.approx(0.0)
    # the beam that pointed at 0.5 rad (first, 1 m) still points at 0.5 rad
    assert s.ranges[-1] == pytest.approx(1.0) and s.angles()[-1] == pytest.approx(0.5)
    np.testing.assert_allclose(s.xy(), Scan.create(ranges[::-1], 0.0, 0.25).xy())


def test_scan_geometry_for_any_scanner():
    s761 = Scan.create(np.ones(761), np.radians(-95), np.radians(0.25))
    assert s761.beams == 761 and np.degrees(s761.fov) == pytest.approx(190.0)
    s512 = Scan.create(np.ones(512), np.radians(-90), np.radians(0.3516))
    assert s512.points().shape == (512, 2)
    with pytest.raises(DatasetError):
        Scan.create(np.ones(3), 0.0, 0.0)


def test_points_are_in_the_sensor_frame_x_forward_y_left():
    s = Scan.create([2.0, 3.0], angle_min=0.0, angle_increment=np.pi / 2)
    np.testing.assert_allclose(s.points(), [[2.0, 0.0], [0.0, 3.0]], atol=1e-12)


def test_pose_algebra_round_trips():
    a = P.pose(1.0, 2.0, 0.7)
    b = P.pose(-0.5, 0.3, -2.9)
    np.testing.assert_allclose(P.relative(a, P.compose(a, b)), b, atol=1e-12)
    np.testing.assert_allclose(P.compose(a, P.inverse(a)), [0, 0, 0], atol=1e-12)
    assert P.wrap_angle(3 * np.pi) == pytest.approx(-np.pi)


def test_eur_face_geometry():
    assert P.FACE_800.width == pytest.approx(0.800)
    assert P.FACE_1200.width == pytest.approx(1.200)
    iv = P.FACE_800.block_intervals()
    np.testing.assert_allclose(iv[:, 1] - iv[:, 0], [0.100, 0.145, 0.100])
    np.testing.assert_allclose(iv[1:, 0] - iv[:-1, 1], [0.2275, 0.2275])
    rects = P.block_rectangles()
    assert rects.shape == (9, 4)
    assert rects[:, 2].max() == pytest.approx(1.2) and rects[:, 3].max() == pytest.approx(0.4)
    faces = P.other_faces(P.pose(2.0, 0.0, np.pi))  # straight ahead, facing the sensor
    np.testing.assert_allclose(faces[1], [3.2, 0.0, 0.0], atol=1e-12)


def test_ground_truth_in_sensor_frame():
    gt = GroundTruth(pallets=np.array([[3.0, 1.0, np.pi]]), sensor_poses=np.array([[1.0, 1.0, 0.0]]),
                     visible=np.array([[True]]))
    seen = gt.in_sensor_frame(0)
    np.testing.assert_allclose(seen[:, :2], [[2.0, 0.0]], atol=1e-12)
    assert abs(P.yaw_difference(seen[0, 2], np.pi)) < 1e-12
    gt.visible[0, 0] = False
    assert gt.in_sensor_frame(0).shape == (0, 3)
    assert GroundTruth.unknown().in_sensor_frame(0) is None
    assert GroundTruth.no_pallet().count == 0 and GroundTruth.count_only(1).count == 1


@dataclasses.dataclass
class _Cfg:
    threshold: float = 0.5
    faces: tuple[str, ...] = ("800",)
    use_yaw: bool = True
    max_points: int = 100
    weights: str | None = None


def test_settings_are_typed_and_checked():
    cfg = make_config(_Cfg, parse_settings(["threshold=0.7", "faces=800,1200", "use_yaw=false",
                                            "max_points=5", "weights=none"]))
    assert cfg == _Cfg(0.7, ("800", "1200"), False, 5, None)
    with pytest.raises(ConfigError, match="unknown setting 'nope'"):
        make_config(_Cfg, {"nope": "1"})
    with pytest.raises(ConfigError, match="expected float"):
        make_config(_Cfg, {"threshold": "high"})
    with pytest.raises(ConfigError, match="key=value"):
        parse_settings(["threshold"])


def test_settings_from_toml(tmp_path):
    f = tmp_path / "d.toml"
    f.write_text("[detector]\nthreshold = 0.9\nmax_points = 7\n")
    cfg = make_config(_Cfg, parse_settings(["max_points=8"], str(f)))
    assert cfg.threshold == 0.9 and cfg.max_points == 8
    (tmp_path / "bad.toml").write_text("= nope")
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_settings([], str(tmp_path / "bad.toml"))


def _sequence(T=5, N=11, with_truth=True):
    rng = np.random.default_rng(0)
    scans = [Scan.create(rng.uniform(0.5, 5, N), -0.5, 0.1, stamp=0.1 * t, odom=[0.1 * t, 0, 0])
             for t in range(T)]
    truth = GroundTruth(pallets=np.array([[2.0, 0.0, np.pi]]), sensor_poses=np.zeros((T, 3)),
                        visible=np.ones((T, 1), bool)) if with_truth else GroundTruth.count_only(1)
    return ScanSequence("seq", scans, truth)


def test_npz_round_trip_is_exact_and_deterministic(tmp_path):
    seq = _sequence()
    a = write_sequence(tmp_path / "a.npz", seq)
    b = write_sequence(tmp_path / "b.npz", seq)
    assert a.read_bytes() == b.read_bytes()
    back = read_sequence(a)
    assert back.name == "a" and len(back) == 5
    np.testing.assert_array_equal(back.scans[2].ranges, seq.scans[2].ranges)
    np.testing.assert_array_equal(back.truth.pallets, seq.truth.pallets)
    assert back.has_odometry and frames_hash([back]) == frames_hash([ScanSequence("a", seq.scans)])
    c = read_sequence(write_sequence(tmp_path / "c.npz", _sequence(with_truth=False)))
    assert c.truth.pallets is None and c.truth.pallet_count == 1


@pytest.mark.parametrize("mutate, message", [
    (lambda a: a.pop("stamps"), "missing array 'stamps'"),
    (lambda a: a.update(stamps=a["stamps"][::-1].copy()), "not strictly increasing"),
    (lambda a: a.update(ranges=np.full_like(a["ranges"], np.nan)), "no valid return"),
    (lambda a: a.update(ranges=np.zeros((0, 11), np.float32)), "no frames or no beams"),
    (lambda a: a.update(ranges=a["ranges"].astype(np.int32)), "dtype int32"),
    (lambda a: a.update(odom=np.zeros((2, 3))), "'odom' has shape"),
    (lambda a: a.update(gt_palets=a.pop("gt_pallets")), r"unknown array 'gt_palets' \(did you mean 'gt_pallets'\?\)"),
    (lambda a: a.update(angle_increment=np.float64(0)), "not a valid scan geometry"),
])
def test_npz_validation_names_file_array_and_problem(tmp_path, mutate, message):
    from pallet_bench.sources.npz import sequence_to_arrays

    arrays = sequence_to_arrays(_sequence())
    mutate(arrays)
    path = write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(DatasetError, match=message) as exc:
        read_sequence(path)
    assert "bad.npz" in str(exc.value)


def test_npz_arrays_of_the_users_own_are_ignored_with_a_warning(tmp_path, caplog):
    """Arrays that are not part of the format (a user's `frame_id`) and are no near miss of
    a format name are read past, with one warning naming them; the sequence is as without."""
    import logging

    from pallet_bench.sources.npz import sequence_to_arrays

    arrays = sequence_to_arrays(_sequence())
    plain = read_sequence(write_npz(tmp_path / "plain.npz", dict(arrays)))
    arrays.update(frame_id=np.arange(5), operator=np.array("me"))
    with caplog.at_level(logging.WARNING):
        extra = read_sequence(write_npz(tmp_path / "extra.npz", arrays))
    assert frames_hash([extra]) == frames_hash([ScanSequence(extra.name, plain.scans)])
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "frame_id, operator are not part of the format" in warned[0]


def test_truncated_npz_is_a_clear_error(tmp_path, cli):
    path = write_sequence(tmp_path / "t.npz", _sequence())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    code, out, err = cli("inspect", f"npz:{path}")
    assert code == 2 and err.count("\n") == 1 and "t.npz" in err and "Traceback" not in err


def test_average_frames_keeps_truth_aligned():
    seq = _sequence(T=9)
    avg = average_frames(seq, 4)
    assert len(avg) == 2 and avg.scans[0].stamp == pytest.approx(0.3)
    expected = np.mean([s.ranges for s in seq.scans[:4]], axis=0)
    np.testing.assert_allclose(avg.scans[0].ranges, expected, rtol=1e-6)
    assert avg.truth.sensor_poses.shape == (2, 3)


def test_inspect_npz_and_bad_specs(tmp_path, cli):
    write_sequence(tmp_path / "s1.npz", _sequence())
    code, out, _ = cli("inspect", f"npz:{tmp_path}")
    assert code == 0 and '"frames": 5' in out and '"labelled_pallets": 1' in out
    for spec in ("nope:x", "npz:", "npz"):
        code, _, err = cli("inspect", spec)
        assert code == 2 and err.count("\n") == 1


def test_a_home_folder_tilde_in_a_dataset_spec(tmp_path, cli, monkeypatch):
    """`--dataset npz:~/x.npz` reaches the program with the '~' (the shell expands it only
    at the start of a word); pdt: expanded it, npz:, rosbag:, s3000: and sim: files did not."""
    monkeypatch.setenv("HOME", str(tmp_path))
    write_sequence(tmp_path / "s1.npz", _sequence())
    (tmp_path / "suite.toml").write_text((Path(__file__).parents[1] / "pallet_bench/datasets/smoke.toml").read_text())
    for spec in ("npz:~/s1.npz", "npz:~", "sim:~/suite.toml"):
        code, out, err = cli("inspect", spec)
        assert code == 0, err
        assert f'"dataset": "{spec}"' in out    # the spec as given
