"""The runner end to end on a tiny .npz dataset with tiny detectors defined here.

This module is also a pallet-bench plugin (its `register_detectors` hook), loaded with
``Job(plugins=("test_runner",))`` or ``pallet-bench run --plugin test_runner``; the CLI and
compare tests import it too."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest

import pallet_bench
from pallet_bench.detection import Detection, DetectorSpec
from pallet_bench.evaluation.results import INTERFACE_KEYS, SCHEMA, validate
from pallet_bench.evaluation.runner import Job, frame_truth, run_job
from pallet_bench.scan import GroundTruth, Scan, ScanSequence, frames_hash
from pallet_bench.sources.npz import read_sequence, write_sequence

PLUGIN = "test_runner"
BEAMS = 181
ANGLE_MIN, ANGLE_INC = -np.pi / 2, np.pi / 180
DT = 0.1


# -- the tiny detectors ------------------------------------------------------------------

@dataclass
class BlobConfig:
    max_range: float = 4.0        # returns nearer than this form the object
    score: float = 0.9
    fail_at: float = -1.0         # raise on the scan with this stamp (tests of failures)
    decoy: bool = False           # also report a low-score detection far from everything


class BlobDetector:
    """The centroid of every return nearer than max_range, facing the sensor."""

    def __init__(self, config: BlobConfig):
        self.config = config

    def detect(self, scan: Scan) -> list[Detection]:
        c = self.config
        if c.fail_at >= 0 and abs(scan.stamp - c.fail_at) < 1e-6:
            raise RuntimeError("simulated detector crash")
        p = scan.points()
        p = p[np.hypot(p[:, 0], p[:, 1]) < c.max_range]
        out = []
        if len(p):
            x, y = p.mean(axis=0)
            out.append(Detection(c.score, float(x), float(y), math.atan2(y, x) + math.pi))
        if c.decoy:
            out.append(Detection(0.3, 8.0, 8.0, None))
        return out


def _flaky(config: BlobConfig) -> BlobDetector:
    return BlobDetector(BlobConfig(config.max_range, config.score, fail_at=3 * DT, decoy=config.decoy))


def _decoyed(config: BlobConfig) -> BlobDetector:
    return BlobDetector(BlobConfig(config.max_range, 0.7, config.fail_at, decoy=True))


@pallet_bench.hookimpl
def register_detectors():
    return [DetectorSpec("blob", "classical", BlobConfig, BlobDetector, 0.5, "test: centroid of near returns"),
            DetectorSpec("flaky", "classical", BlobConfig, _flaky, 0.5, "test: blob raising on frame 3"),
            DetectorSpec("decoy", "classical", BlobConfig, _decoyed, 0.5, "test: blob plus a low-score decoy")]


# -- the tiny dataset --------------------------------------------------------------------

def face_ranges(x: float, half_width: float = 0.4) -> np.ndarray:
    """A flat face at distance x straight ahead, nothing else (NaN)."""
    a = ANGLE_MIN + ANGLE_INC * np.arange(BEAMS)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = x / np.cos(a)
    r[np.abs(r * np.sin(a)) > half_width] = np.nan
    return r.astype(np.float32)


def make_dataset(folder, frames: int = 12, odom: bool = False) -> str:
    """Two sequences: `a_pallet` (a pallet at 2 m, facing the sensor) and `b_clutter`
    (a known negative with an object at 3 m), with standing-still odometry if `odom`.
    Returns the npz: spec."""
    folder.mkdir(parents=True, exist_ok=True)
    o = np.zeros(3) if odom else None
    pos = ScanSequence("a_pallet", [Scan.create(face_ranges(2.0), ANGLE_MIN, ANGLE_INC, i * DT, odom=o)
                                    for i in range(frames)],
                       GroundTruth(pallets=np.array([[2.0, 0.0, np.pi]]), sensor_poses=np.zeros((frames, 3)),
                                   visible=np.ones((frames, 1), bool)))
    neg = ScanSequence("b_clutter", [Scan.create(face_ranges(3.0, 0.2), ANGLE_MIN, ANGLE_INC, 100 + i * DT, odom=o)
                                     for i in range(frames // 2)], GroundTruth.no_pallet())
    write_sequence(folder / "a_pallet.npz", pos)
    write_sequence(folder / "b_clutter.npz", neg)
    return f"npz:{folder}"


@pytest.fixture
def dataset(tmp_path):
    return make_dataset(tmp_path / "data")


def job(dataset, detector="blob", **kw) -> Job:
    return Job(detector=detector, dataset=dataset, plugins=(PLUGIN,), **kw)


# -- tests -------------------------------------------------------------------------------

def test_results_have_every_interface_key_and_the_jsonl_one_line_per_frame(dataset, tmp_path):
    out = tmp_path / "d.jsonl"
    r = run_job(job(dataset, detections_path=str(out)))
    validate(r)
    assert all(k in r for k in INTERFACE_KEYS) and r["schema"] == SCHEMA
    json.dumps(r, allow_nan=False)   # strict JSON: no NaN anywhere
    assert (r["sequences"], r["frames"]) == (2, 18)
    assert [s["name"] for s in r["per_sequence"]] == ["a_pallet", "b_clutter"]
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(lines) == r["frames"]
    assert [(x["sequence"], x["frame"]) for x in lines[:2]] == [("a_pallet", 0), ("a_pallet", 1)]
    assert set(lines[0]) == {"sequence", "frame", "stamp", "detections", "tracks"}
    assert set(lines[0]["detections"][0]) >= {"score", "x", "y", "yaw"}
    assert any(t["state"] == "confirmed" for x in lines for t in x["tracks"]) or r["tracking"]["confirmed_tracks"] == 0
    seqs = [read_sequence(p) for p in sorted((tmp_path / "data").glob("*.npz"))]
    assert r["frames_hash"] == frames_hash(seqs)


def test_metrics_of_a_known_run(dataset):
    r = run_job(job(dataset))
    d = r["detection"]
    # 12 pallet frames detected within the radius, 6 clutter frames each one false positive
    assert (d["tp"], d["fp"], d["fn"]) == (12, 6, 0)
    assert d["precision"] == pytest.approx(12 / 18) and d["recall"] == 1.0
    assert d["ap"] == pytest.approx(12 / 18)       # one score: a single point of the curve
    c = r["classification"]
    assert (c["frames_with_pallet"], c["frames_without"]) == (12, 6) and c["accuracy"] == pytest.approx(12 / 18)
    assert r["localisation"]["position_median_m"] < 0.05
    assert r["timing"]["detector_ms_median"] > 0 and r["timing"]["hz"] > 0
    assert r["config"]["egomotion"] == "none" and r["config"]["score_threshold"] == 0.5
    assert r["failures"] == 0 and r["weights"] is None
    assert r["versions"]["numpy"] == np.__version__


def test_a_detector_raising_on_frame_3_is_counted_and_the_run_completes(dataset):
    r = run_job(job(dataset, detector="flaky"))
    assert r["frames"] == 18 and r["failures"] == 1
    ex = r["failure_examples"][0]
    assert (ex["sequence"], ex["frame"]) == ("a_pallet", 3) and "simulated detector crash" in ex["error"]
    assert r["detection"]["fn"] == 1      # the failed frame's pallet is missed
    assert r["timing"]["frames_timed"] == 17
    assert [s["failures"] for s in r["per_sequence"]] == [1, 0]


@pytest.mark.parametrize("bad", [Detection(0.9, 2.0, 0.0, float("nan")), Detection(0.9, float("inf"), 0.0),
                                 (0.9, 2.0, 0.0), Detection(1.5, 2.0, 0.0), Detection(-0.1, 2.0, 0.0)])
def test_a_detection_breaking_the_contract_is_a_failed_frame(dataset, tmp_path, bad):
    """A NaN yaw went through to the end and the results JSON refused it (an internal
    error that lost the run); inf positions and tuples were already failed frames."""
    spec = DetectorSpec("bad", "classical", BlobConfig, lambda c: type("Bad", (), {
        "config": c, "detect": lambda self, scan: [bad]})(), 0.5)
    r = run_job(Job(detector="bad", dataset=dataset, detections_path=str(tmp_path / "d.jsonl")), spec=spec)
    assert r["failures"] == 18 and r["detection"]["fn"] == 12
    json.dumps(r, allow_nan=False)
    assert all(json.loads(line)["detections"] == [] for line in (tmp_path / "d.jsonl").read_text().splitlines())


def test_average_frames_and_threshold(dataset):
    r = run_job(job(dataset, average_frames=2, threshold=0.95))
    assert r["frames"] == 9 and r["config"]["average_frames"] == 2
    assert r["detection"]["tp"] == 0 and r["detection"]["precision"] is None   # nothing scores 0.95


def test_a_detector_spec_can_be_passed_directly(dataset):
    spec = DetectorSpec("mine", "classical", BlobConfig, BlobDetector, 0.5)
    r = run_job(Job(detector="mine", dataset=dataset), spec=spec)
    assert r["detector"] == "mine" and r["detection"]["tp"] == 12


def test_details_for_the_report(dataset):
    r = run_job(job(dataset, detector="decoy"))
    det = r["details"]
    assert len(det["pr_curve"]["precision"]) == len(det["pr_curve"]["thresholds"]) <= 200
    assert det["pr_curve"]["thresholds"] == sorted(det["pr_curve"]["thresholds"], reverse=True)
    assert len(det["matches"]) == det["matches_total"] == 12
    m = det["matches"][0]
    assert set(m) == {"sequence", "frame", "range_m", "face_yaw_deg", "position_error_m", "yaw_error_deg", "score"}
    assert m["range_m"] == pytest.approx(2.0) and abs(m["face_yaw_deg"]) < 1e-6
    assert len(det["timing_ms"]["detector"]) == len(det["timing_ms"]["tracker"]) == 18
    assert {t["sequence"] for t in det["timelines"]} == {"a_pallet", "b_clutter"}
    assert det["frames"] and all(len(f["ranges"]) == BEAMS for f in det["frames"])
    assert {f["why"] for f in det["frames"]} <= {"worst", "best", "false_confirmation", "missed"}
    for f in det["frames"]:
        assert f["ranges"][0] is None and isinstance(f["ranges"][BEAMS // 2], float)


def test_frame_truth_kinds():
    scans = [Scan.create(face_ranges(2.0), ANGLE_MIN, ANGLE_INC, 0.0)]
    hidden = ScanSequence("s", scans, GroundTruth(np.array([[2.0, 0, np.pi]]), None, np.zeros((1, 1), bool)))
    assert frame_truth(hidden, 0)[2] is False
    assert frame_truth(ScanSequence("s", scans, GroundTruth.no_pallet()), 0)[2] is False
    assert frame_truth(ScanSequence("s", scans, GroundTruth.count_only(1)), 0) == (None, None, None)
    assert frame_truth(ScanSequence("s", scans, GroundTruth.unknown()), 0) == (None, None, None)
    truth, ids, has = frame_truth(ScanSequence("s", scans, GroundTruth(np.array([[2.0, 0, np.pi]]))), 0)
    assert has is True and list(ids) == [0] and truth.shape == (1, 3)


class _Vandal(BlobDetector):
    def detect(self, scan):
        scan.ranges[:] = 1.0      # a detector must not change its input
        return []


def test_a_detector_that_modifies_its_scans_is_refused(dataset):
    spec = DetectorSpec("vandal", "classical", BlobConfig, _Vandal, 0.5)
    with pytest.raises(pallet_bench.PluginError, match="modified the scans"):
        run_job(Job(detector="vandal", dataset=dataset), spec=spec)


def test_results_are_plain_json():
    from pallet_bench.evaluation.runner import jsonable

    out = jsonable({"config": {"range_max": float("inf"), "t": (1, 2)},
                    "detection": {"ap": float("nan"), "tp": np.int64(3), "ok": np.bool_(True)}})
    assert out == {"config": {"range_max": "inf", "t": [1, 2]}, "detection": {"ap": None, "tp": 3, "ok": True}}
    json.dumps(out, allow_nan=False)


class _Interrupting(BlobDetector):
    def detect(self, scan):
        if scan.stamp > 4.5 * DT:
            raise KeyboardInterrupt   # Ctrl-C is not a detector failure: the run stops
        return super().detect(scan)


def test_the_jsonl_keeps_the_frames_done_before_an_interrupt(dataset, tmp_path):
    out = tmp_path / "d.jsonl"
    spec = DetectorSpec("int", "classical", BlobConfig, _Interrupting, 0.5)
    with pytest.raises(KeyboardInterrupt):
        run_job(Job(detector="int", dataset=dataset, detections_path=str(out)), spec=spec)
    assert [json.loads(x)["frame"] for x in out.read_text().splitlines()] == [0, 1, 2, 3, 4]


def test_odometry_asked_where_a_sequence_has_none_tracks_it_in_the_sensor_frame(dataset):
    """Real negatives from other scanners are run with --egomotion odometry: a bag without
    odometry must still give results (tracked in the sensor frame, and said so)."""
    events = []
    r = run_job(job(dataset, egomotion="odometry"), on_event=lambda kind, data: events.append((kind, data)))
    assert r["config"]["egomotion"] == "odometry"
    assert r["config"]["sensor_frame_sequences"] == ["a_pallet", "b_clutter"]
    start = next(d for k, d in events if k == "start")
    assert "2 of 2 sequence(s) lack odometry in some or all frames" in start["egomotion_reason"]
    assert r["tracking"]["confirmed_true"] == 1


def test_egomotion_defaults_to_odometry_when_every_sequence_has_it(tmp_path):
    events = []
    r = run_job(job(make_dataset(tmp_path / "o", odom=True)), on_event=lambda k, d: events.append((k, d)))
    assert r["config"]["egomotion"] == "odometry"
    start = next(d for k, d in events if k == "start")
    assert start["egomotion_reason"] == "every sequence has odometry" and start["frames"] == 18
    assert r["tracking"]["confirmed_tracks"] >= 1 and r["details"]["confirmed_tracks"][0]["true"] is True


def test_detectors_are_timed_on_one_thread():
    import sys

    from threadpoolctl import threadpool_info

    from pallet_bench.evaluation.runner import one_thread

    with one_thread():
        assert all(p["num_threads"] == 1 for p in threadpool_info())
        if "torch" in sys.modules:
            assert sys.modules["torch"].get_num_threads() == 1


def test_no_pallet_makes_unknown_truth_a_known_negative(tmp_path):
    """Real scans known to hold no pallet (e.g. an office bag, whose truth is unknown to the
    source): with no_pallet, every detection and confirmation there counts as false."""
    folder = tmp_path / "bag"
    folder.mkdir()
    scans = [Scan.create(face_ranges(2.0), ANGLE_MIN, ANGLE_INC, i * DT) for i in range(16)]
    write_sequence(folder / "office.npz", ScanSequence("office", scans, GroundTruth.unknown()))
    plain = run_job(job(f"npz:{folder}"))
    assert plain["tracking"]["false_confirmations"] is None and plain["detection"]["fp"] in (0, None)
    negative = run_job(job(f"npz:{folder}", no_pallet=True))
    assert negative["config"]["no_pallet"] is True
    assert negative["tracking"]["false_confirmations"] >= 1
    assert negative["detection"]["fp"] >= 16 and negative["classification"]["frames_without"] == 16
