"""`pallet-bench record`: any source to .npz, several sequences, raw bytes, SIGTERM."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pallet_bench.scan import GroundTruth, Scan, ScanSequence
from pallet_bench.sources.npz import read_sequence, write_sequence


def small_seq(name="seq", n=8, beams=31):
    scans = [Scan.create(np.linspace(1, 3, beams) + 0.01 * i, -0.5, 1 / 30, 0.1 * i) for i in range(n)]
    truth = GroundTruth(pallets=np.array([[2.0, 0.0, np.pi]]), sensor_poses=np.zeros((n, 3)),
                        visible=np.ones((n, 1), bool))
    return ScanSequence(name, scans, truth)


def test_record_npz_keeps_frames_and_truth(cli, tmp_path):
    write_sequence(tmp_path / "a.npz", small_seq())
    code, _, err = cli("record", "--dataset", f"npz:{tmp_path / 'a.npz'}", "--out", tmp_path / "out.npz",
                       "--frames", 5)
    assert code == 0 and "recorded 5 frames" in err
    seq = read_sequence(tmp_path / "out.npz")
    assert len(seq) == 5 and seq.truth.sensor_poses.shape == (5, 3) and seq.truth.pallets.shape == (1, 3)


def test_record_is_deterministic(cli, tmp_path):
    write_sequence(tmp_path / "a.npz", small_seq())
    for k in (1, 2):
        assert cli("record", "--dataset", f"npz:{tmp_path / 'a.npz'}", "--out", tmp_path / f"o{k}.npz")[0] == 0
    assert (tmp_path / "o1.npz").read_bytes() == (tmp_path / "o2.npz").read_bytes()


def test_several_sequences_get_one_file_each(cli, tmp_path):
    d = tmp_path / "in"
    write_sequence(d / "first.npz", small_seq("first"))
    write_sequence(d / "second.npz", small_seq("second", n=3))
    code, _, err = cli("record", "--dataset", f"npz:{d}", "--out", tmp_path / "rec.npz")
    assert code == 0
    assert len(read_sequence(tmp_path / "rec-first.npz")) == 8
    assert len(read_sequence(tmp_path / "rec-second.npz")) == 3
    assert not (tmp_path / "rec.npz").exists()


def test_record_bag(cli, rosbag_path, tmp_path):
    code, _, _ = cli("record", "--dataset", f"rosbag:{rosbag_path}", "--out", tmp_path / "bag.npz", "--frames", 50)
    assert code == 0
    seq = read_sequence(tmp_path / "bag.npz")
    assert len(seq) == 50 and seq.scans[0].beams == 512


def test_out_must_be_an_npz_name(cli, tmp_path):
    """`--out x.txt` wrote an .npz archive under a name `npz:` never reads."""
    write_sequence(tmp_path / "a.npz", small_seq())
    code, _, err = cli("record", "--dataset", f"npz:{tmp_path / 'a.npz'}", "--out", tmp_path / "o.txt")
    assert code == 2 and "expected a .npz file name" in err and err.count("\n") == 1
    assert not (tmp_path / "o.txt").exists()


def test_raw_needs_an_s3000_source(cli, tmp_path):
    write_sequence(tmp_path / "a.npz", small_seq())
    code, _, err = cli("record", "--dataset", f"npz:{tmp_path / 'a.npz'}", "--out", tmp_path / "o.npz",
                       "--raw", tmp_path / "o.bin")
    assert code == 2 and "raw bytes exist only for s3000" in err and err.count("\n") == 1


@pytest.mark.slow
def test_sigterm_keeps_what_was_read(tmp_path):
    pytest.importorskip("serial")
    from pallet_bench.sources import open_dataset
    from pallet_bench.sources.s3000.simulator import PtySimulator

    link = tmp_path / "tty"
    out, raw = tmp_path / "live.npz", tmp_path / "live.bin"
    with PtySimulator(link=link, rate_hz=16, seed=9) as sim:
        p = subprocess.Popen([sys.executable, "-m", "pallet_bench.cli", "record", "--dataset", f"s3000:{link}",
                              "--out", str(out), "--raw", str(raw)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        # wait until the recorder has read at least 15 telegrams' worth of bytes
        part = raw.with_name(raw.name + ".part")
        while time.monotonic() < deadline and (not part.exists() or part.stat().st_size < 15 * 1548):
            time.sleep(0.1)
        sent_before = sim.stats.telegrams
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert "(stopped)" in err
    seq = read_sequence(out)                       # exists and validates
    assert 14 <= len(seq) <= sent_before + 1
    assert np.all(np.diff(seq.stamps) > 0)
    # the frames are the telegrams sent, bit for bit and without a gap
    from pallet_bench.sources.s3000.codec import encode_values
    got = [encode_values(s.ranges, s.flags) for s in seq.scans]
    sent = [s.values for s in sim.stats.sent]
    i0 = next(i for i, v in enumerate(sent) if v is not None and np.array_equal(v, got[0]))
    assert all(np.array_equal(g, v) for g, v in zip(got, sent[i0:]))
    # the raw capture holds the same telegrams and replays to the same frames (the signal
    # may land after a chunk was saved raw but before its scans were taken: a few more)
    replay = list(open_dataset(f"s3000:{raw}").frames())
    assert len(seq) <= len(replay) <= len(seq) + 3
    for (_, a, _, _), b in zip(replay, seq.scans):
        np.testing.assert_array_equal(a.ranges, b.ranges)
        assert a.stamp == b.stamp
    assert not any(f.name.endswith((".tmp", ".part")) for f in tmp_path.iterdir())


def test_a_source_failing_midway_keeps_what_was_read(cli, tmp_path, monkeypatch):
    from pallet_bench.errors import DatasetError
    from pallet_bench.sources.npz import NpzSource

    write_sequence(tmp_path / "a.npz", small_seq())

    def failing_sequences(self):
        yield read_sequence(tmp_path / "a.npz")
        raise DatasetError("b.npz: not a readable .npz file")

    monkeypatch.setattr(NpzSource, "sequences", failing_sequences)
    code, _, err = cli("record", "--dataset", f"npz:{tmp_path / 'a.npz'}", "--out", tmp_path / "o.npz")
    assert code == 2 and "b.npz" in err
    assert len(read_sequence(tmp_path / "o.npz")) == 8
