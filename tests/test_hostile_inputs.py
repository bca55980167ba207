"""A hostile user's inputs (wrong options, broken files, odd scans): each gives exit 2 and
one line on stderr, or is counted and skipped where the docs promise that; never a
traceback (exit 1, "internal error"), and nothing already written is lost."""
from __future__ import annotations

import os

import numpy as np
import pytest

from pallet_bench.sources.npz import write_npz


def one_error_line(err: str, command: str, expected: str) -> None:
    assert err.count("\n") == 1 and err.startswith(f"pallet-bench {command}: error: "), err
    assert expected in err, err


def static_npz(path, T=6, N=181, **extra):
    """A small valid sequence: a wall 3 m ahead."""
    arrays = {"ranges": np.full((T, N), 3.0, np.float32), "angle_min": np.float64(-np.pi / 2),
              "angle_increment": np.float64(np.pi / (N - 1)), "stamps": np.arange(T, dtype=np.float64) * 0.1}
    arrays.update(extra)
    return write_npz(path, arrays)


# -- detector settings from --set and --config -------------------------------------------

@pytest.mark.parametrize("toml, expected", [
    ("max_range = true\n", "setting max_range = True: expected float"),
    ("max_range = [1, 2]\n", "setting max_range = [1, 2]: expected float"),
    ("max_range = {a = 1}\n", "expected float"),
    ("max_range = nan\n", "setting max_range = nan: expected a number, not NaN"),
    ("samples = 2.5\n", "setting samples = 2.5: expected int"),
    ("samples = true\n", "setting samples = True: expected int"),
    ("faces = 5\n", "setting faces = 5: expected a list"),
    ('detector = "lines"\n', "'detector' must be a table of settings"),
    ("[detector]\nmax_range = 5.0\n[tracker]\nwindow = 3\n", "only the [detector] table is read, not tracker"),
])
def test_config_value_of_the_wrong_type(cli, tmp_path, toml, expected):
    (tmp_path / "c.toml").write_text(toml)
    static_npz(tmp_path / "s.npz")
    code, _, err = cli("run", "--detector", "lines", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet",
                       "--json", tmp_path / "o.json", "--config", tmp_path / "c.toml")
    assert code == 2
    one_error_line(err, "run", expected)
    assert not (tmp_path / "o.json").exists()


def test_config_typed_values_that_fit_still_work():
    from pallet_bench.detection import make_config, parse_settings
    from pallet_bench.tracking import TrackerConfig

    cfg = make_config(TrackerConfig, {"window": 8.0, "gate_chi2": 9, "pos_std": np.float64(0.2)})
    assert (cfg.window, cfg.gate_chi2, cfg.pos_std) == (8, 9.0, 0.2) and isinstance(cfg.window, int)
    assert parse_settings(["a=1"]) == {"a": "1"}


def test_config_file_is_a_folder(cli, tmp_path):
    static_npz(tmp_path / "s.npz")
    code, _, err = cli("run", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet", "--json", tmp_path / "o.json",
                       "--config", tmp_path)
    assert code == 2
    one_error_line(err, "run", "cannot read the configuration file: Is a directory")


@pytest.mark.parametrize("flag", ["--set", "--track"])
def test_nan_setting(cli, tmp_path, flag):
    static_npz(tmp_path / "s.npz")
    key = "max_range" if flag == "--set" else "gate_chi2"
    code, _, err = cli("run", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet", "--json", tmp_path / "o.json",
                       flag, f"{key}=nan")
    assert code == 2
    one_error_line(err, "run", f"{flag} {key}=nan: expected a number, not NaN")



@pytest.mark.parametrize("detector,setting,expected", [
    ("lines", "max_range=-5", "max_range, jump_min"),
    ("lines", "samples=0", "samples must be >= 8"),
    ("lines", "min_blocks=100", "min_blocks must be 1, 2 or 3"),
    ("lines", "max_view_deg=100", "max_view_deg <= 90"),
    ("icp", "min_support=-5", "min_support must be >= 1"),
    ("icp", "max_correspondence=-1", "max_correspondence"),
])
def test_detector_settings_out_of_range(cli, tmp_path, detector, setting, expected):
    # they ran and scored nothing (AP 0.000), or failed every frame, without a word
    if detector == "icp":
        pytest.importorskip("open3d")
    static_npz(tmp_path / "s.npz")
    code, _, err = cli("run", "--detector", detector, "--dataset", f"npz:{tmp_path}/s.npz", "--quiet",
                       "--json", tmp_path / "o.json", "--set", setting)
    assert code == 2
    assert expected in err and "Traceback" not in err

# -- output paths ------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [
    ["run", "--quiet", "--json", "-"],
    ["run", "--quiet", "--json", "{tmp}/o.json", "--detections", "-"],
    ["inspect", "--json", "-"],
    ["record", "--out", "-"],
])
def test_dash_is_not_a_file_name(cli, tmp_path, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)   # a file named '-' would land here
    static_npz(tmp_path / "s.npz")
    argv = [a.format(tmp=tmp_path) for a in argv]
    spec = f"npz:{tmp_path}/s.npz"
    argv = argv[:1] + ([spec] if argv[0] == "inspect" else ["--dataset", spec]) + argv[1:]
    code, _, err = cli(*argv)
    assert code == 2
    one_error_line(err, argv[0], "'-': output to stdout is not supported here; give a file name")
    assert not (tmp_path / "-").exists() and not (tmp_path / "o.json").exists()


def test_output_in_a_folder_that_takes_no_files(cli, tmp_path):
    """/proc takes no new files even for root, whom os.access always answers yes: the
    check is made before the run, not after it (where the results would be lost)."""
    static_npz(tmp_path / "s.npz")
    code, out, err = cli("run", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet", "--json", "/proc/o.json")
    assert code == 2
    one_error_line(err, "run", "/proc/o.json: not writable")
    assert "pallet-bench results" not in out   # nothing ran


def test_average_frames_longer_than_every_sequence(cli, tmp_path):
    static_npz(tmp_path / "s.npz", T=6)
    code, _, err = cli("run", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet", "--json", tmp_path / "o.json",
                       "--average-frames", "100")
    assert code == 2
    one_error_line(err, "run", "--average-frames 100 leaves no frame (the longest sequence has 6)")


# -- npz files ---------------------------------------------------------------------------

T, N = 6, 181


@pytest.mark.parametrize("extra, expected", [
    ({"gt_pallets": np.full((1, 3), np.nan)}, "array 'gt_pallets' has non-finite values"),
    ({"gt_pallets": np.zeros((1, 3)), "gt_sensor_pose": np.full((T, 3), np.nan)},
     "array 'gt_sensor_pose' has non-finite values"),
    ({"gt_pallet_count": np.int64(-3)}, "gt_pallet_count=-3: expected >= 0"),
    ({"range_max": np.float64(np.nan)}, "range_min=0.0, range_max=nan: expected 0 <= range_min < range_max"),
    ({"range_max": np.float64(-1.0)}, "range_min=0.0, range_max=-1.0: expected 0 <= range_min < range_max"),
    ({"range_min": np.float64(100.0)}, "array 'ranges' has no valid return in any frame (all NaN, inf or <= 0 or outside range_min=100.0"),
    ({"angle_increment": np.float64(1.0)}, "angle_increment=1.0 with 181 beams spans 10313 degrees, more than a full turn"),
    ({"stamps": np.zeros((T, 1))}, "array 'stamps' has shape (6, 1), expected (6,)"),
    ({"flags": np.zeros((T, N), np.float32)}, "array 'flags' has dtype float32, expected unsigned integer"),
    ({"gt_pallets": np.zeros((1, 3)), "gt_visible": np.ones((T, 1), np.int8)},
     "array 'gt_visible' has dtype int8, expected bool"),
])
def test_npz_values_nothing_can_use(cli, tmp_path, extra, expected):
    """Each of these ran before (NaN truth silently counted as missed pallets, a range_min
    above every return gave 0 evaluated frames)."""
    static_npz(tmp_path / "s.npz", T=T, N=N, **extra)
    code, _, err = cli("inspect", f"npz:{tmp_path}/s.npz")
    assert code == 2
    one_error_line(err, "inspect", f"s.npz: {expected}")


@pytest.mark.parametrize("cut", [0, 10, 100, 5000, -100, -22, -1])
def test_truncated_npz(cli, tmp_path, cut):
    good = static_npz(tmp_path / "good.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(good[:cut])
    code, _, err = cli("inspect", f"npz:{tmp_path}/cut.npz")
    assert code == 2
    one_error_line(err, "inspect", "cut.npz: not a readable .npz file")


def _damaged(good: bytes, how: str) -> bytes:
    """An .npz damaged where the zip/deflate/.npy layers each raise their own type."""
    import io
    import zipfile

    b = bytearray(good)
    info = zipfile.ZipFile(io.BytesIO(good)).getinfo("ranges.npy")
    lh = info.header_offset
    data = lh + 30 + int.from_bytes(b[lh + 26:lh + 28], "little") + int.from_bytes(b[lh + 28:lh + 30], "little")
    if how == "deflate":                     # BFINAL=1, BTYPE=11 (reserved): zlib.error
        b[data:data + 16] = b"\xff" * 16
    elif how == "zip version":               # the central directory asks for zip 25.5: NotImplementedError
        for at in [i for i in range(len(b)) if b[i:i + 4] == b"PK\x01\x02"]:
            b[at + 6] = 0xFF
    elif how == "npy header":                # an unbalanced .npy header: tokenize.TokenError
        at = bytes(b).index(b"), }", data)
        b[at:at + 4] = b")  ("
    return bytes(b)


@pytest.mark.parametrize("how", ["deflate", "zip version", "npy header", "npy renamed"])
def test_damaged_npz_layers(cli, tmp_path, how):
    """Each of these was an internal error (exit 1): a damaged np.savez_compressed member
    (zlib.error), a garbled zip version (NotImplementedError), a broken .npy header
    (TokenError), and a single .npy saved under an .npz name (np.load returns an array)."""
    arrays = {"ranges": np.full((6, 181), 3.0, np.float32), "angle_min": np.float64(-np.pi / 2),
              "angle_increment": np.float64(np.pi / 180), "stamps": np.arange(6, dtype=np.float64) * 0.1}
    if how == "npy renamed":
        np.save(tmp_path / "x.npy", arrays["ranges"])
        (tmp_path / "x.npy").rename(tmp_path / "bad.npz")
    else:
        (np.savez_compressed if how == "deflate" else np.savez)(tmp_path / "good.npz", **arrays)
        (tmp_path / "bad.npz").write_bytes(_damaged((tmp_path / "good.npz").read_bytes(), how))
    code, _, err = cli("inspect", f"npz:{tmp_path}/bad.npz")
    assert code == 2
    one_error_line(err, "inspect", "bad.npz: not a readable .npz file")


def test_negative_angle_increment_is_the_same_scan(cli, tmp_path):
    """A clockwise scan (negative increment) gives the points, and so the detections, of
    the same scan counter-clockwise."""
    from pallet_bench.sim.suites import load_suite

    seq = next(iter(load_suite("smoke").generate(0)))
    from pallet_bench.sources.npz import sequence_to_arrays

    a = sequence_to_arrays(seq)
    T = a["ranges"].shape[0]
    a = {k: v[:8] if v.ndim and v.shape[0] == T else v for k, v in a.items()}   # 8 frames are plenty
    write_npz(tmp_path / "ccw" / "s.npz", a)
    n = a["ranges"].shape[1]
    a["angle_min"] = np.float64(a["angle_min"] + a["angle_increment"] * (n - 1))
    a["angle_increment"] = -a["angle_increment"]
    for k in ("ranges", "intensities", "flags"):
        if k in a:
            a[k] = a[k][:, ::-1].copy()
    write_npz(tmp_path / "cw" / "s.npz", a)
    for d in ("ccw", "cw"):
        code, _, err = cli("run", "--dataset", f"npz:{tmp_path / d}/s.npz", "--quiet", "--json", tmp_path / f"{d}.json",
                           "--detections", tmp_path / f"{d}.jsonl")
        assert code == 0, err
    assert (tmp_path / "cw.jsonl").read_text() == (tmp_path / "ccw.jsonl").read_text()


# -- ROS bags ----------------------------------------------------------------------------

def scan_bag(path, ranges, angle_increment, range_min=0.0, range_max=10.0, frames=4):
    """A ROS 1 bag of `frames` identical LaserScans with these bounds (bagmaker fixes them)."""
    pytest.importorskip("rosbags")
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    r = np.asarray(ranges, np.float32)
    with Writer(path) as w:
        c = w.add_connection("/scan", T["sensor_msgs/msg/LaserScan"].__msgtype__, typestore=ts)
        for i in range(frames):
            header = T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=i + 1, nanosec=0),
                                              frame_id="laser")
            m = T["sensor_msgs/msg/LaserScan"](
                header=header, angle_min=-1.0, angle_max=-1.0 + angle_increment * (r.size - 1),
                angle_increment=angle_increment, time_increment=0.0, scan_time=0.1, range_min=range_min,
                range_max=range_max, ranges=r, intensities=np.zeros(0, np.float32))
            w.write(c, (i + 1) * 10**9, ts.serialize_ros1(m, m.__msgtype__))
    return path


@pytest.mark.parametrize("kwargs, expected", [
    ({"range_max": 0.0}, "/scan: no valid return in any of 4 scans (all NaN, inf or outside range_min=0, range_max=0)"),
    ({"ranges": np.full(181, np.nan)}, "/scan: no valid return in any of 4 scans"),
    ({"angle_increment": 1.0}, "/scan message 0: angle_increment=1.0 with 181 beams spans 10313 degrees"),
])
def test_bag_scans_nothing_can_use(cli, tmp_path, kwargs, expected):
    """These ran before as frames without a single point (a driver that leaves range_max 0)."""
    args = {"ranges": np.full(181, 3.0), "angle_increment": np.pi / 180} | kwargs
    scan_bag(tmp_path / "b.bag", **args)
    code, _, err = cli("inspect", f"rosbag:{tmp_path}/b.bag")
    assert code == 2
    one_error_line(err, "inspect", f"b.bag {expected}")


def test_multi_line_reason_is_one_line(cli, tmp_path):
    """A ROS 2 bag folder with broken metadata: the YAML parser's reason spans lines."""
    pytest.importorskip("rosbags")
    (tmp_path / "ros2").mkdir()
    (tmp_path / "ros2" / "metadata.yaml").write_text("garbage: [\n")
    code, _, err = cli("inspect", f"rosbag:{tmp_path}/ros2")
    assert code == 2
    one_error_line(err, "inspect", "ros2: not a readable ROS bag")


# -- S3000 captures ----------------------------------------------------------------------

def capture(path, frames=12, times=None):
    """A raw capture of `frames` 761-beam telegrams, and a times file of one record per
    telegram with these times (None: no times file)."""
    import struct

    from pallet_bench.scan import Scan
    from pallet_bench.sources.s3000.codec import encode_scan

    tels = [encode_scan(Scan.create(np.full(761, 3.0), np.deg2rad(-95), np.deg2rad(0.25)), scan_number=k,
                        telegram_number=k) for k in range(frames)]
    path.write_bytes(b"".join(tels))
    if times is not None:
        ends = np.cumsum([len(t) for t in tels])[:len(times)]
        path.with_name(path.name + ".times").write_bytes(
            b"".join(struct.pack("<Qd", int(e), float(t)) for e, t in zip(ends, times)))
    return path


@pytest.mark.parametrize("times, expected", [
    ([0.06 * k if k != 5 else np.nan for k in range(12)], "record 5: time nan is not finite"),
    ([0.06 * k if k < 9 else np.inf for k in range(12)], "record 9: time inf is not finite"),
    ([0.06 * (12 - k) for k in range(12)], "record 1: time 0.660000 s is earlier than the one before (0.720000 s)"),
    ([], "chunk offsets do not describe the 18576 bytes of c.bin"),
])
def test_capture_times_file_damaged(cli, tmp_path, times, expected):
    """NaN/inf times ran to the end and then failed writing the results (an internal error,
    the results lost); an empty times file said 'no valid S3000 telegram'."""
    capture(tmp_path / "c.bin", times=times)
    code, out, err = cli("run", "--dataset", f"s3000:{tmp_path}/c.bin", "--quiet", "--json", tmp_path / "o.json")
    assert code == 2
    one_error_line(err, "run", f"c.bin.times: {expected}")


def test_capture_good_times_still_replay(cli, tmp_path):
    capture(tmp_path / "c.bin", times=[0.06 * k for k in range(12)])
    code, out, err = cli("inspect", f"s3000:{tmp_path}/c.bin")
    assert code == 0, err
    assert '"frames": 12' in out


# -- frcnn weights -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def shipped_weights():
    pytest.importorskip("torch")
    weights = pytest.importorskip("pallet_bench_frcnn.weights")
    path = weights.shipped_path("fast")
    if not path.is_file():
        pytest.skip("the shipped frcnn weights are absent")
    return weights, path


def test_weights_random_bytes_folder_and_nan(shipped_weights, tmp_path):
    """Random bytes reached the unpickler's internals (IndexError: an internal error); a
    folder was 'no such weights file'; NaN tensors loaded and then detected nothing."""
    import torch

    weights, path = shipped_weights
    rng = np.random.default_rng(0)
    for i in range(8):
        (tmp_path / f"r{i}.pt").write_bytes(rng.integers(0, 256, 997 * (i + 1), np.uint8).tobytes())
        with pytest.raises(weights.WeightsError, match=f"r{i}.pt: not a readable weights file"):
            weights.load(tmp_path / f"r{i}.pt")
    with pytest.raises(weights.WeightsError, match="is a folder, expected a weights file"):
        weights.load(tmp_path)
    (tmp_path / "text.pt").write_text('{"a": 1}\n')
    with pytest.raises(weights.WeightsError, match=r"not a readable weights file \(not a torch.save file"):
        weights.load(tmp_path / "text.pt")
    data = torch.load(path, map_location="cpu", weights_only=True)
    name = next(iter(data["region"]))
    data["region"][name] = data["region"][name] * float("nan")
    torch.save(data, tmp_path / "nan.pt")
    with pytest.raises(weights.WeightsError, match=f"tensor region.{name} has non-finite values"):
        weights.load(tmp_path / "nan.pt")
    assert weights.load(path)["format"] == data["format"]   # the shipped file still loads


def test_npz_folder_skips_folders_named_npz(cli, tmp_path):
    static_npz(tmp_path / "d" / "s.npz")
    (tmp_path / "d" / "x.npz").mkdir()
    code, out, err = cli("inspect", f"npz:{tmp_path}/d")
    assert code == 0, err
    assert '"sequences": 1' in out


# -- options of compare / run ------------------------------------------------------------

def test_empty_plugin_name(cli, tmp_path):
    static_npz(tmp_path / "s.npz")
    code, _, err = cli("run", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet", "--json", tmp_path / "o.json",
                       "--plugin", "")
    assert code == 2   # was an internal error (ValueError: Empty module name)
    one_error_line(err, "run", "plugin module '' cannot be imported: Empty module name")


def test_detectors_list_without_a_name(cli, tmp_path):
    static_npz(tmp_path / "s.npz")
    code, _, err = cli("compare", "--detectors", ",", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet",
                       "--json", tmp_path / "o.json")
    assert code == 2   # said "none is registered"
    one_error_line(err, "compare", "--detectors ',': no detector name in it")


# -- Ctrl-C ------------------------------------------------------------------------------

def test_ctrl_c_keeps_the_finished_frames(tmp_path):
    """SIGINT to the process group (a terminal's Ctrl-C) in the middle of a run: exit 130,
    no traceback, and every finished frame is in the JSONL as one whole JSON line."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    static_npz(tmp_path / "s.npz", T=400)
    jsonl = tmp_path / "d.jsonl"
    (tmp_path / "slow_plugin.py").write_text(   # --plugin loads a module's own hooks
        "import pallet_bench\nfrom live_plugin import _Plugin\n"
        "register_detectors = pallet_bench.hookimpl(_Plugin.register_detectors)\n")
    path = [str(tmp_path), str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(path))
    p = subprocess.Popen([sys.executable, "-m", "pallet_bench.cli", "run", "--plugin", "slow_plugin", "--detector",
                          "nearest", "--set", "delay_s=0.02", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet",
                          "--json", tmp_path / "o.json", "--detections", jsonl],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 20
        while (time.monotonic() < deadline and p.poll() is None
               and (not jsonl.exists() or jsonl.read_text().count("\n") < 5)):
            time.sleep(0.05)
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err and err.endswith("pallet-bench run: interrupted\n"), err
    assert f"detections of the finished frames: {jsonl}" in err
    lines = jsonl.read_text().splitlines()
    assert 5 <= len(lines) < 400
    assert [json.loads(line)["frame"] for line in lines] == list(range(len(lines)))
    assert not (tmp_path / "o.json").exists()   # no results JSON from a cut run


# -- train / cv --------------------------------------------------------------------------

@pytest.mark.parametrize("command, flag, value", [("train", "--epochs", "0"), ("train", "--epochs", "-1"),
                                                   ("train", "--threads", "0"), ("cv", "--epochs", "0"),
                                                   ("cv", "--threads", "-2")])
def test_train_cv_counts_below_one(cli, tmp_path, command, flag, value):
    """--epochs 0 trained the default epochs, -1 trained no region network (both exit 0)."""
    static_npz(tmp_path / "s.npz")
    out = ["--out", tmp_path / "w.pt"] if command == "train" else []
    code, _, err = cli(command, "--detector", "frcnn", "--dataset", f"npz:{tmp_path}/s.npz", *out, flag, value)
    assert code == 2
    one_error_line(err, command, f"{flag} {value}: expected an integer >= 1")
    assert not (tmp_path / "w.pt").exists()


def test_cv_of_one_sequence():
    data = pytest.importorskip("pallet_bench_frcnn.data")
    from pallet_bench.errors import DatasetError

    with pytest.raises(DatasetError, match="needs at least 2 sequences .*; the dataset has 1"):
        data.fold_of_groups(["a", "a", "a"], 10, 0)
    assert sorted(data.fold_of_groups(["a", "b", "c"], 3, 0).values()) == [0, 1, 2]


def test_written_npz_follows_the_umask(tmp_path):
    """mkstemp made every simulated or recorded .npz 0600: unreadable to the other users of
    a shared dataset folder."""
    import os
    import stat

    old = os.umask(0o022)
    try:
        path = static_npz(tmp_path / "s.npz")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


# -- outputs that collide ----------------------------------------------------------------

@pytest.mark.parametrize("argv, expected", [
    (["run", "--dataset", "npz:{tmp}/s.npz", "--json", "{tmp}/o", "--detections", "{tmp}/o"],
     "--detections {tmp}/o: the same file as --json {tmp}/o"),
    (["run", "--dataset", "npz:{tmp}/s.npz", "--json", "{tmp}/o", "--report", "{tmp}/./o"],
     "--report {tmp}/./o: the same file as --json {tmp}/o"),
    (["compare", "--detectors", "lines", "--dataset", "npz:{tmp}/s.npz", "--json", "{tmp}/o", "--report", "{tmp}/o"],
     "--report {tmp}/o: the same file as --json {tmp}/o"),
    (["run", "--dataset", "npz:{tmp}/s.npz", "--json", "{tmp}/s.npz"], "--json {tmp}/s.npz: is the input {tmp}/s.npz"),
    (["run", "--dataset", "npz:{tmp}", "--json", "{tmp}/o", "--detections", "{tmp}/s.npz"],
     "--detections {tmp}/s.npz: is the input {tmp}/s.npz"),
    (["record", "--dataset", "npz:{tmp}/s.npz", "--out", "{tmp}/s.npz", "--frames", "2"],
     "--out {tmp}/s.npz: is the input {tmp}/s.npz; it would overwrite the data being read"),
    (["inspect", "npz:{tmp}/s.npz", "--json", "{tmp}/s.npz"], "--json {tmp}/s.npz: is the input"),
    (["live", "--dataset", "npz:{tmp}/s.npz", "--detector", "lines", "--json", "{tmp}/s.npz"],
     "--json {tmp}/s.npz: is the input"),
])
def test_outputs_that_collide(cli, tmp_path, argv, expected):
    """Each ran: one output silently replaced the other, or the input .npz was overwritten
    (record --frames 2 cut it to 2 frames; run --json put JSON in its place)."""
    before = static_npz(tmp_path / "s.npz").read_bytes()
    argv = [a.format(tmp=tmp_path) for a in argv]
    code, _, err = cli(*argv, *(["--quiet"] if argv[0] in ("run", "compare") else []))
    assert code == 2
    one_error_line(err, argv[0], expected.format(tmp=tmp_path))
    assert (tmp_path / "s.npz").read_bytes() == before and not (tmp_path / "o").exists()


def test_report_onto_its_results(cli, tmp_path):
    static_npz(tmp_path / "s.npz")
    assert cli("run", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet", "--json", tmp_path / "r.json")[0] == 0
    before = (tmp_path / "r.json").read_text()
    code, _, err = cli("report", tmp_path / "r.json", "--out", tmp_path / "r.json")
    assert code == 2
    one_error_line(err, "report", f"--out {tmp_path}/r.json: the same file as RESULTS.json {tmp_path}/r.json")
    assert (tmp_path / "r.json").read_text() == before


def test_frcnn_negative_threads():
    """threads=-1 reached torch.set_num_threads: an internal error."""
    pytest.importorskip("torch")
    from pallet_bench.detection import make_config
    from pallet_bench.errors import ConfigError

    config = pytest.importorskip("pallet_bench_frcnn.config")
    with pytest.raises(ConfigError, match=r"threads must be >= 0 \(0 = torch's own setting\), not -1"):
        make_config(config.FrcnnConfig, {"threads": "-1"})
    assert make_config(config.FrcnnConfig, {"threads": "2"}).threads == 2


# -- /dev/stdout and other non-files as outputs ------------------------------------------

def test_json_to_dev_stdout_redirected_to_a_file(tmp_path):
    """--json /dev/stdout: the JSON went through a second descriptor (or was renamed over
    /dev/stdout's target), so a redirected stdout lost the table or the JSON. Now both
    are there, in order; a temp-and-rename output (record) refuses a device."""
    import subprocess
    import sys

    static_npz(tmp_path / "s.npz")
    with open(tmp_path / "out.txt", "w") as fh:
        p = subprocess.run([sys.executable, "-m", "pallet_bench.cli", "run", "--dataset", f"npz:{tmp_path}/s.npz",
                            "--quiet", "--json", "/dev/stdout", "--detections", "/dev/stdout"],
                           stdout=fh, stderr=subprocess.PIPE, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    text = (tmp_path / "out.txt").read_text()
    assert text.count('"frame": ') == 6
    assert text.index("pallet-bench results") < text.index('"schema"') < text.index("results: /dev/stdout")


def test_atomic_output_onto_a_device(cli, tmp_path):
    static_npz(tmp_path / "s.npz")
    code, _, err = cli("record", "--dataset", f"npz:{tmp_path}/s.npz", "--out", "/dev/null")
    assert code == 2
    one_error_line(err, "record", "/dev/null: not a regular file (a device or pipe); give a file name")
    assert cli("run", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet", "--json", "/dev/null")[0] == 0


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs Linux's /dev/full")
def test_detections_onto_a_full_disk(cli, tmp_path):
    """Every write to /dev/full fails with ENOSPC, as a disk that fills during a run: the
    JSONL's write was an internal error (exit 1) while --json on the same device was one line."""
    static_npz(tmp_path / "s.npz")
    code, _, err = cli("run", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet", "--detections", "/dev/full",
                       "--json", tmp_path / "r.json")
    assert code == 2
    one_error_line(err, "run", "/dev/full: cannot write: No space left on device")


# -- PDT-like trees ----------------------------------------------------------------------

@pytest.mark.parametrize("variables, expected", [
    ({"ScanRanges": np.array(["abc"] * 3), "x": np.zeros(3), "y": np.zeros(3)},
     "variable 'ScanRanges' holds <U3 values, expected numbers"),
    ({k: np.full((6, 761), np.nan) for k in ("ScanRanges", "x", "y")},
     "variable 'ScanRanges' has no valid return (all NaN or <= 0.05 m)"),
])
def test_pdt_trajectory_file_damaged(cli, tmp_path, variables, expected):
    """Text in ScanRanges was an internal error (a float conversion); all-NaN ran as
    frames without a single point."""
    sio = pytest.importorskip("scipy.io")
    folder = tmp_path / "Pallet_Detection" / "AllData" / "TrajectoryDataset"
    folder.mkdir(parents=True)
    sio.savemat(folder / "PalletPositionPaths1.mat", variables)
    code, _, err = cli("inspect", f"pdt:{tmp_path}")
    assert code == 2
    one_error_line(err, "inspect", f"PalletPositionPaths1.mat: {expected}")


def test_capture_at_another_baud(cli, tmp_path):
    """s3000:FILE.bin@BAUD tried to open the capture as a serial port ('Inappropriate ioctl
    for device'); a capture made at 115200 could only replay with 500000's byte times."""
    import json

    path = capture(tmp_path / "c.bin", times=[10.0 + 0.14 * k for k in range(12)])
    length = len(path.read_bytes()) // 12
    for baud in (500000, 115200):
        code, _, err = cli("run", "--dataset", f"s3000:{path}@{baud}", "--quiet", "--json", tmp_path / f"{baud}.json",
                           "--detections", tmp_path / f"{baud}.jsonl")
        assert code == 0, err
        first = json.loads((tmp_path / f"{baud}.jsonl").read_text().splitlines()[0])
        # stamp = last byte - (length - 1) byte times - the nominal 60 ms period
        assert first["stamp"] == pytest.approx(10.0 - (length - 1) * 10 / baud - 0.06, abs=2e-6)
    code, _, err = cli("inspect", f"s3000:{path}@123")
    assert code == 2
    one_error_line(err, "inspect", "unsupported baud rate 123")


def test_live_realtime_does_not_wait_out_a_gap_in_the_stamps(cli, tmp_path):
    # stamps 1e300 s apart were an OverflowError in the pacing wait, a gap of 1e9 s a hang; a real pause of hours
    # in a recording would have been waited out
    static_npz(tmp_path / "s.npz", stamps=np.array([0.0, 0.1, 1e9, 1e9 + 0.1, 1e9 + 0.2, 1e9 + 0.3]))
    import time

    t0 = time.monotonic()
    code, _, err = cli("live", "--dataset", f"npz:{tmp_path}/s.npz", "--detector", "lines", "--realtime",
                       "--json", tmp_path / "o.json")
    assert code == 0, err
    assert time.monotonic() - t0 < 20
    assert "Traceback" not in err


def test_bag_message_with_damaged_bytes_is_skipped_and_counted(cli, tmp_path, caplog):
    # it failed the whole topic, discarding every scan read before it
    pytest.importorskip("rosbags")
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from pallet_bench.sources import open_dataset

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    r = np.full(181, 3.0, np.float32)
    with Writer(tmp_path / "d.bag") as w:
        c = w.add_connection("/scan", T["sensor_msgs/msg/LaserScan"].__msgtype__, typestore=ts)
        for i in range(5):
            if i == 2:
                w.write(c, (i + 1) * 10**9, b"\x07\x00\x00")
                continue
            header = T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=i + 1, nanosec=0),
                                              frame_id="laser")
            m = T["sensor_msgs/msg/LaserScan"](
                header=header, angle_min=-1.0, angle_max=-1.0 + 0.01 * 180, angle_increment=0.01, time_increment=0.0,
                scan_time=0.1, range_min=0.0, range_max=10.0, ranges=r, intensities=np.zeros(0, np.float32))
            w.write(c, (i + 1) * 10**9, ts.serialize_ros1(m, m.__msgtype__))
    src = open_dataset(f"rosbag:{tmp_path}/d.bag")
    (seq,) = list(src.sequences())
    assert len(seq.scans) == 4 and [s.stamp for s in seq.scans] == [1.0, 2.0, 4.0, 5.0]
    assert src.extra_info()["rosbag"]["corrupt_skipped"] == {"/scan": 1}
    assert "1 damaged message(s) skipped" in caplog.text
    code, out, err = cli("inspect", f"rosbag:{tmp_path}/d.bag")
    assert code == 0 and "Traceback" not in err


def test_plugin_module_that_adds_no_detector_is_named(cli, tmp_path):
    # `--plugin os` loaded without a word, and the run went on with the built-ins
    static_npz(tmp_path / "s.npz")
    code, _, err = cli("run", "--plugin", "os", "--dataset", f"npz:{tmp_path}/s.npz", "--quiet",
                       "--json", tmp_path / "o.json")
    assert code == 2
    one_error_line(err, "run", "--plugin os: TypeError: provides no register_detectors hook")


# -- stdout that goes away -------------------------------------------------------------------

def _cli_process(*argv, stdout):
    import subprocess
    import sys
    return subprocess.Popen([sys.executable, "-m", "pallet_bench.cli", *map(str, argv)], stdout=stdout,
                            stderr=subprocess.PIPE, text=True)


def test_a_closed_pipe_on_stdout_loses_no_file(tmp_path):
    """`pallet-bench run ... | head -1`: the reader goes away after the first line. The run
    still writes its results JSON and detections and exits 0 (it was exit 1 from the
    console's broken pipe, with nothing written)."""
    import json
    import subprocess

    static_npz(tmp_path / "s.npz", T=400)
    proc = _cli_process("run", "--dataset", f"npz:{tmp_path}/s.npz", "--json", tmp_path / "r.json",
                        "--detections", tmp_path / "d.jsonl", stdout=subprocess.PIPE)
    proc.stdout.readline()
    proc.stdout.close()                      # as `head -1` does
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err
    assert err == ""
    assert json.loads((tmp_path / "r.json").read_text())["frames"] == 400
    assert len((tmp_path / "d.jsonl").read_text().splitlines()) == 400


def test_stdout_on_a_full_disk_is_one_error_line(tmp_path):
    """`pallet-bench inspect ... > /dev/full`: one line on stderr and exit 2 (it was an
    internal error, exit 1); the command's own files are still written."""
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    static_npz(tmp_path / "s.npz")
    with open("/dev/full", "w") as full:
        proc = _cli_process("inspect", f"npz:{tmp_path}/s.npz", "--json", tmp_path / "i.json", stdout=full)
        err = proc.stderr.read()
        assert proc.wait(timeout=120) == 2
    one_error_line(err, "inspect", "cannot write to stdout ([Errno 28] No space left on device)")
    assert (tmp_path / "i.json").is_file()


@pytest.mark.parametrize("output", ["--json", "--detections"])
def test_an_output_given_as_stdout_on_a_full_disk_is_said_lost(tmp_path, output):
    """`pallet-bench run ... --json /dev/stdout > /dev/full`: the output the user asked
    for went to stdout and is lost; the error line says so (it said "the files it writes
    were written") and names it, exit 2."""
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    static_npz(tmp_path / "s.npz")
    other = "--detections" if output == "--json" else "--json"
    with open("/dev/full", "w") as full:
        proc = _cli_process("run", "--dataset", f"npz:{tmp_path}/s.npz", output, "/dev/stdout",
                            other, tmp_path / "other", stdout=full)
        err = proc.stderr.read()
        assert proc.wait(timeout=120) == 2
    one_error_line(err, "run", "cannot write to stdout ([Errno 28] No space left on device)")
    assert f"{output} /dev/stdout went there and is lost" in err and "the files it writes" not in err, err
    assert (tmp_path / "other").is_file()


def test_live_ends_when_the_reader_of_its_stdout_goes_away(tmp_path):
    """`pallet-bench live ... | head -1` on an endless scanner: the closed pipe ends the
    stream as Ctrl-C does (its --json summary written, exit 0), a few scans after the next
    confirmed pallet; it ran on to the stream's end, printing to nowhere (on a serial
    scanner, for ever)."""
    import json
    import subprocess

    proc = _cli_process("live", "--dataset", "sim:standard", "--detector", "lines", "--json", tmp_path / "l.json",
                        stdout=subprocess.PIPE)
    assert proc.stdout.readline().startswith("t=")
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err
    summary = json.loads((tmp_path / "l.json").read_text())
    assert summary["confirmed"] < 45 and summary["processed"] < 4394 // 2, summary
