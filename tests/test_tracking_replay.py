"""Replaying recorded detections through the tracker gives exactly what `run` measured."""
from __future__ import annotations

import json

import pytest

from pallet_bench import DatasetError
from pallet_bench.evaluation.runner import Job, run_job
from pallet_bench.tracking.replay import main, read_detections, replay


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "smoke.jsonl"
    result = run_job(Job(detector="lines", dataset="sim:smoke", egomotion="odometry", detections_path=str(path)))
    return path, result


def test_replay_reproduces_the_run(recorded):
    path, result = recorded
    res, ms, ego = replay("sim:smoke", read_detections(str(path)), "odometry")
    assert ego == "odometry" and len(ms) == result["frames"]
    assert res.summary == result["tracking"]


def test_replay_with_other_settings_and_the_command(recorded, tmp_path, capsys):
    path, _ = recorded
    out = tmp_path / "r.json"
    assert main(["--dataset", "sim:smoke", "--detections", str(path), "--egomotion", "none",
                 "--decision", "sprt", "--track", "min_reads=3", "--json", str(out)]) == 0
    assert "egomotion none, decision sprt" in capsys.readouterr().out
    saved = json.loads(out.read_text())
    assert saved["tracker"] == {"min_reads": "3", "decision": "sprt"} and saved["summary"]["pallets"] >= 1


def test_replay_refuses_detections_of_another_dataset(recorded, tmp_path, capsys):
    path, _ = recorded
    lines = path.read_text().splitlines()
    short = tmp_path / "short.jsonl"
    short.write_text("\n".join(lines[:-1]) + "\n")   # one frame missing
    with pytest.raises(DatasetError, match="frames"):
        replay("sim:smoke", read_detections(str(short)), "odometry")
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"sequence": "a", "frame": 0}\n')
    assert main(["--dataset", "sim:smoke", "--detections", str(bad)]) == 2
    assert "line 1" in capsys.readouterr().err


def test_replay_of_a_file_that_is_not_text(recorded, tmp_path, capsys):
    """A binary file (an .npz given by mistake) was a UnicodeDecodeError traceback: the
    decoding fails in the reading, outside the per-record check."""
    path, _ = recorded
    binary = tmp_path / "scans.jsonl"
    binary.write_bytes(path.read_bytes()[:300] + b"\n\xbe\xff\x00 not text\n")
    assert main(["--dataset", "sim:smoke", "--detections", str(binary)]) == 2
    err = capsys.readouterr().err
    assert err == f"replay: error: {binary}: not UTF-8 text, so not a --detections JSONL\n"
