"""The live pipeline on finite sources and on the simulated S3000 pty: confirmations,
dropping when the detector is slow, Ctrl-C, the CLI."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from live_plugin import NearestConfig, NearestDetector, _Plugin

from pallet_bench import plugins
from pallet_bench.detection import Detection
from pallet_bench.scan import Scan, ScanSequence
from pallet_bench.sources import open_dataset
from pallet_bench.sources.npz import write_sequence

tracking = pytest.importorskip("pallet_bench.tracking")


@pytest.fixture
def nearest(monkeypatch):
    monkeypatch.setattr(plugins, "_REGISTRY", plugins.load_registry([_Plugin]))


def pallet_seq(n=40, name="ahead"):
    scans = []
    for i in range(n):
        r = np.full(181, 6.0)
        r[88:93] = 2.0                                  # something 2 m straight ahead
        scans.append(Scan.create(r, -np.pi / 2, np.pi / 180, 0.0625 * i))
    return ScanSequence(name, scans)


def make(delay=0.0, lines=None):
    from pallet_bench.live import LivePipeline
    from pallet_bench.tracking import Tracker, TrackerConfig

    out = [] if lines is None else lines
    return LivePipeline(NearestDetector(NearestConfig(delay)), lambda: Tracker(TrackerConfig()),
                        on_confirm=out.append), out


def test_finite_source_confirms_once_and_drops_nothing(tmp_path):
    write_sequence(tmp_path / "ahead.npz", pallet_seq())
    pipe, out = make()
    st = pipe.run(open_dataset(f"npz:{tmp_path / 'ahead.npz'}"))
    assert st.frames == st.processed == 40 and st.dropped == 0
    assert len(out) == 1
    c = out[0]
    assert c.sequence == "ahead" and c.x == pytest.approx(2.0, abs=0.05) and abs(c.y) < 0.1
    assert c.line().startswith(f"t={c.stamp:.3f} id={c.id} x={c.x:.3f} y={c.y:.3f} yaw_deg=")
    assert "yaw_deg=180.0" in c.line() or "yaw_deg=-180.0" in c.line()


def test_a_new_sequence_gets_a_new_tracker(tmp_path):
    write_sequence(tmp_path / "a.npz", pallet_seq(name="a"))
    write_sequence(tmp_path / "b.npz", pallet_seq(name="b"))
    pipe, out = make()
    pipe.run(open_dataset(f"npz:{tmp_path}"))
    assert [c.sequence for c in out] == ["a", "b"]


def test_slow_detector_drops_frames_in_realtime(tmp_path):
    write_sequence(tmp_path / "ahead.npz", pallet_seq(48))      # 3 s at 16 Hz
    pipe, _ = make(delay=0.15)
    st = pipe.run(open_dataset(f"npz:{tmp_path / 'ahead.npz'}"), realtime=True)
    assert st.frames == 48
    assert st.dropped > 10 and st.processed + st.dropped <= st.frames
    assert st.processed < 30


def test_pty_live_latency_and_counters(tmp_path):
    pytest.importorskip("serial")
    from pallet_bench.sources.s3000.simulator import PtySimulator

    link = tmp_path / "tty"
    pipe, out = make()
    with PtySimulator(link=link, rate_hz=16, seed=2):
        st = pipe.run(open_dataset(f"s3000:{link}"), max_frames=20)
    assert st.frames == 20 and st.processed + st.dropped == 20
    lat = st.summary()["latency_ms"]
    assert 0 < lat["median"] < 250         # typically a few ms (see docs/sensors.md); loose for busy CI
    assert len(out) == 1                   # the simulator's nearest post is confirmed once


def test_live_cli_on_npz(cli, nearest, tmp_path):
    write_sequence(tmp_path / "ahead.npz", pallet_seq())
    code, out, err = cli("live", "--dataset", f"npz:{tmp_path / 'ahead.npz'}", "--detector", "nearest",
                         "--json", tmp_path / "stats.json")
    assert code == 0
    assert out.count("\n") == 1 and out.startswith("t=") and " id=" in out
    assert "frames 40, processed 40, dropped 0, confirmed 1" in err.splitlines()[-1]
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["frames"] == 40 and stats["latency_ms"]["median"] is not None


def test_live_cli_bad_detector_setting(cli, nearest, tmp_path):
    write_sequence(tmp_path / "ahead.npz", pallet_seq())
    code, _, err = cli("live", "--dataset", f"npz:{tmp_path / 'ahead.npz'}", "--detector", "nearest",
                       "--set", "delay_s=slow")
    assert code == 2 and "delay_s=slow" in err


@pytest.mark.parametrize("flag", ["--json", "--trace"])
def test_live_cli_output_that_cannot_be_written_is_refused_before_the_run(cli, nearest, tmp_path, flag):
    """--json was checked only after the stream ended, so a long live session lost its
    summary and ended in an error after printing the run's lines."""
    write_sequence(tmp_path / "ahead.npz", pallet_seq())
    code, out, err = cli("live", "--dataset", f"npz:{tmp_path / 'ahead.npz'}", "--detector", "nearest",
                         flag, tmp_path)
    assert code == 2 and out == ""
    assert err == f"pallet-bench live: error: {tmp_path}: is a folder, expected a file name\n"


@pytest.mark.parametrize("bad", [None, [(0.9, 2.0, 0.0)], [Detection(0.9, 2.0, 0.0, float("nan"))]])
def test_a_detector_breaking_the_contract_is_a_counted_error_not_the_end(tmp_path, bad):
    """Live called the tracker with whatever detect() returned: None or a tuple ended the
    loop (an internal error), a NaN yaw went into the filter. Now each is a skipped scan."""
    from pallet_bench.live import LivePipeline
    from pallet_bench.tracking import Tracker, TrackerConfig

    class Bad(NearestDetector):
        def detect(self, scan):
            return bad if int(round(scan.stamp / 0.0625)) % 2 else super().detect(scan)

    write_sequence(tmp_path / "ahead.npz", pallet_seq())
    errors = []
    pipe = LivePipeline(Bad(NearestConfig()), lambda: Tracker(TrackerConfig()), on_confirm=lambda c: None,
                        on_error=lambda scan, exc: errors.append(type(exc).__name__))
    st = pipe.run(open_dataset(f"npz:{tmp_path / 'ahead.npz'}"))
    assert st.detector_errors == 20 and st.processed == 20 and set(errors) <= {"TypeError", "ValueError"}


@pytest.mark.slow
def test_ctrl_c_ends_live_cleanly(tmp_path):
    pytest.importorskip("serial")
    if "lines" not in plugins.registry().specs:
        pytest.skip("the lines detector is not registered")
    from pallet_bench.sources.s3000.simulator import PtySimulator

    link = tmp_path / "tty"
    with PtySimulator(link=link, rate_hz=16, seed=3):
        # PYTHONFAULTHANDLER: if it ever hangs, SIGABRT below prints where, in the failure
        env = dict(os.environ, PYTHONFAULTHANDLER="1")
        # SIGINT's default restored: a shell starts background jobs (a CI step run with `&`)
        # with it ignored, and the child inherits that
        p = subprocess.Popen([sys.executable, "-m", "pallet_bench.cli", "live", "--dataset", f"s3000:{link}",
                              "--detector", "lines"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        assert p.stderr.readline().startswith("live: ")       # set up and reading
        time.sleep(2.0)
        p.send_signal(signal.SIGINT)
        try:
            _, err = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGABRT)
            _, err = p.communicate(timeout=10)
            pytest.fail(f"live did not end within 30 s of Ctrl-C; its threads:\n{err}")
    assert p.returncode == 0, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("frames ") and "CRC errors" in last


def test_a_detector_error_skips_the_scan_and_is_counted(tmp_path):
    from pallet_bench.live import LivePipeline
    from pallet_bench.tracking import Tracker, TrackerConfig

    class Flaky(NearestDetector):
        def detect(self, scan):
            if int(round(scan.stamp / 0.0625)) % 4 == 0:
                raise ValueError("bad scan")
            return super().detect(scan)

    write_sequence(tmp_path / "ahead.npz", pallet_seq())
    errors = []
    pipe = LivePipeline(Flaky(NearestConfig()), lambda: Tracker(TrackerConfig()), on_confirm=lambda c: None,
                        on_error=lambda scan, exc: errors.append(str(exc)))
    st = pipe.run(open_dataset(f"npz:{tmp_path / 'ahead.npz'}"))
    assert st.detector_errors == 10 and st.processed == 30 and errors[0] == "bad scan"
