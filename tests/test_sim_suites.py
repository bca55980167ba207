"""Suites: parsing, errors, determinism, the `sim:` source and `pallet-bench simulate`."""
from __future__ import annotations

import hashlib
import time
from pathlib import Path

import numpy as np
import pytest

from pallet_bench.errors import DatasetError
from pallet_bench.scan import frames_hash
from pallet_bench.sim.suites import load_suite, suite_names
from pallet_bench.sources import open_dataset, summarize
from pallet_bench.sources.npz import read_sequence


def _sha(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.npz"))}


def test_builtin_suites_parse():
    assert {"smoke", "standard", "hard", "office"} <= set(suite_names())
    for name in suite_names():
        suite = load_suite(name)
        assert suite.groups and suite.sensor.beams == (541 if name == "office" else 761)
    office = load_suite("office")   # real negatives of another scanner: no pallet anywhere
    assert all(g.pallets == (0.0, 0.0) for g in office.groups) and office.sensor.fov_deg == 270.0
    std = load_suite("standard")
    assert len(std.sequence_names()) >= 30
    assert any(g.pallets == (0.0, 0.0) for g in std.groups)          # negatives
    assert max(g.pallets[1] for g in std.groups) == 3
    hard = load_suite("hard")
    assert all(g.box_rows[1] > 0 and g.rack_legs[1] > 0 and g.half_pallets[1] > 0 for g in hard.groups)


def test_smoke_is_fast_and_has_a_pallet_a_negative_and_a_person():
    t0 = time.perf_counter()
    seqs = list(load_suite("smoke").generate(0))
    assert time.perf_counter() - t0 < 2.0
    assert any(s.truth.visible.any() for s in seqs if s.truth.pallets.shape[0])
    assert any(s.truth.pallets.shape == (0, 3) for s in seqs)
    assert any(s.meta["objects"].get("person", 0) for s in seqs)
    for s in seqs:
        assert s.truth.sensor_poses.shape == (len(s), 3)
        assert s.truth.visible.shape == (len(s), s.truth.pallets.shape[0])
        assert np.allclose(np.diff(s.stamps), 1 / 16)
        assert s.has_odometry


def test_same_seed_same_frames_other_seed_other_frames():
    a = frames_hash(load_suite("smoke").generate(0))
    assert a == frames_hash(load_suite("smoke").generate(0))
    assert a != frames_hash(load_suite("smoke").generate(1))


def test_a_spec_seed_selects_another_instance_of_the_suite(tmp_path):
    """`sim:SUITE#seed=N` is the suite generated from N whatever `--seed` says, so a
    training list can hold other instances than the one a benchmark reports."""
    from pallet_bench.evaluation.runner import Job, run_job

    h = {s: frames_hash(list(open_dataset(s).sequences())) for s in ("sim:smoke", "sim:smoke#seed=1")}
    assert h["sim:smoke#seed=1"] == frames_hash(list(open_dataset("sim:smoke", seed=1).sequences()))
    assert h["sim:smoke#seed=1"] == frames_hash(list(open_dataset("sim:smoke#seed=1", seed=5).sequences()))
    assert h["sim:smoke"] != h["sim:smoke#seed=1"]
    r = run_job(Job(detector="lines", dataset="sim:smoke#seed=1"))
    assert r["config"]["seed"] == 1 and r["frames_hash"] == h["sim:smoke#seed=1"]
    for bad in ("sim:smoke#seed=-1", "sim:smoke#seed=x", "sim:smoke#train"):
        with pytest.raises(DatasetError, match="a sim suite takes #seed=N"):
            open_dataset(bad)


def test_a_suite_path_may_hold_a_hash(tmp_path):
    """The selector is after the last '#': `sim:DIR#1/x.toml` and `sim:x#1.toml` are paths, as
    before the selector (the first '#' used to end the path: 'unknown selector')."""
    from pallet_bench.sources.sim import parse_sim_arg

    src = Path(__file__).parents[1] / "pallet_bench" / "datasets" / "smoke.toml"
    (tmp_path / "runs#3").mkdir()
    for p in (tmp_path / "runs#3" / "suite.toml", tmp_path / "suite#1.toml"):
        p.write_text(src.read_text())
        assert parse_sim_arg(str(p)) == (str(p), None)
        assert parse_sim_arg(f"{p}#seed=2") == (str(p), 2)
        hashes = [frames_hash(list(open_dataset(spec, seed=seed).sequences()))
                  for spec, seed in ((f"sim:{p}#seed=2", 0), (f"sim:{p}", 2))]
        assert hashes[0] == hashes[1]


def test_simulate_writes_identical_bytes_and_inspect_reads_them(cli, tmp_path):
    code, out, err = cli("simulate", "--suite", "smoke", "--seed", "3", "--out", tmp_path / "a")
    assert code == 0, err
    assert cli("simulate", "--suite", "smoke", "--seed", "3", "--out", tmp_path / "b")[0] == 0
    assert cli("simulate", "--suite", "smoke", "--seed", "4", "--out", tmp_path / "c")[0] == 0
    a, b, c = _sha(tmp_path / "a"), _sha(tmp_path / "b"), _sha(tmp_path / "c")
    assert list(a) == [f"{n}.npz" for n in sorted(load_suite("smoke").sequence_names())]
    assert a == b
    assert all(a[k] != c[k] for k in a)
    assert not list((tmp_path / "a").glob(".*"))                 # no temporary file left
    sim, npz = open_dataset("sim:smoke", seed=3), open_dataset(f"npz:{tmp_path / 'a'}")
    s1, s2 = summarize(sim), summarize(npz)
    for key in ("sequences", "frames", "beams", "fov_deg", "rate_hz", "labelled_pallets", "ground_truth"):
        assert s1[key] == s2[key]
    assert frames_hash(sorted(sim.sequences(), key=lambda s: s.name)) == frames_hash(npz.sequences())
    assert s1["sim"]["suite"] == "smoke" and s1["sim"]["seed"] == 3 and s1["sim"]["generation_s"] > 0


def test_ground_truth_survives_the_npz_round_trip(tmp_path):
    from pallet_bench.sources.npz import write_sequence

    for seq in load_suite("smoke").generate(0):
        back = read_sequence(write_sequence(tmp_path / f"{seq.name}.npz", seq))
        assert np.array_equal(back.truth.pallets, seq.truth.pallets)
        assert np.array_equal(back.truth.sensor_poses, seq.truth.sensor_poses)
        assert np.array_equal(back.truth.visible, seq.truth.visible)
        assert np.array_equal(np.stack([s.odom for s in back.scans]), np.stack([s.odom for s in seq.scans]))


def test_a_user_suite_file_with_another_scanner(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('[suite]\nsensor = {preset = "s300"}\n[[group]]\nname = "look"\npath = "static"\n'
                 'pallets = 1\nframes = 3\nboxes = 0\n')
    seqs = list(open_dataset(f"sim:{f}").sequences())
    assert [s.name for s in seqs] == ["look_00"] and len(seqs[0]) == 3
    scan = seqs[0].scans[0]
    assert scan.beams == 541 and np.degrees(scan.fov) == pytest.approx(270.0)
    assert 1 / np.median(np.diff(seqs[0].stamps)) == pytest.approx(12.5)
    f.write_text(f.read_text().replace("[suite]\n", "[suite]\nodometry = false\n"))
    assert not next(open_dataset(f"sim:{f}").sequences()).has_odometry


def test_plot_draws_sequences(tmp_path):
    from pallet_bench.sim.plot import main

    out = tmp_path / "scenes.png"
    assert main(["--suite", "smoke", "--out", str(out), "approach_00", "negative_00"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size < 300_000
    assert main(["--suite", "smoke", "--out", str(out), "nothing_07"]) == 2


@pytest.mark.parametrize("text, match", [
    ("[[group]]\nname = 'a'\nbogus = 1\n", r"group 'a': unknown key 'bogus'"),
    ("[[group]]\nname = 'a'\npallets = [3, 1]\n", r"group 'a' key 'pallets'"),
    ("[[group]]\nname = 'a'\npallets = [0.5, 1]\n", r"key 'pallets': expected whole numbers"),
    ("[[group]]\nname = 'a'\npath = 'fly'\n", r"key 'path': 'fly'"),
    ("[[group]]\nname = 'a'\nspeed_mps = 0\n", r"key 'speed_mps'"),
    ("[[group]]\nname = 'a'\n[[group]]\nname = 'a'\n", r"key 'name': 'a' is used twice"),
    ("[suite]\nsensor = 'x9'\n[[group]]\nname = 'a'\n", r"unknown sensor 'x9'"),
    ("[suite]\nsensor = {fov = 3}\n[[group]]\nname = 'a'\n", r"unknown setting\(s\) fov"),
    ("[suite]\ncolour = 1\n[[group]]\nname = 'a'\n", r"\[suite\] unknown key\(s\) colour"),
    ("[suite]\n", r"needs at least one \[\[group\]\]"),
    ("[[group]\nname = 1\n", r"not valid TOML"),
])
def test_bad_suite_files_name_the_file_and_key(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(DatasetError, match=match) as exc:
        load_suite(str(f))
    assert str(f) in str(exc.value) and "\n" not in str(exc.value)


def test_bad_suite_names_and_specs(cli, tmp_path):
    with pytest.raises(DatasetError, match=r"sim:nope: unknown suite; built-in: .*standard"):
        open_dataset("sim:nope")
    with pytest.raises(DatasetError, match="no such suite file"):
        open_dataset(f"sim:{tmp_path / 'missing.toml'}")
    with pytest.raises(DatasetError, match="seed must be >= 0"):
        list(open_dataset("sim:smoke", seed=-1).sequences())
    (tmp_path / "bad.toml").write_text("[[group]]\nname = 'a'\ncount = -2\n")
    code, out, err = cli("inspect", f"sim:{tmp_path / 'bad.toml'}")
    assert code == 2 and "key 'count'" in err and "Traceback" not in err and err.count("\n") == 1
    code, out, err = cli("simulate", "--suite", "nope", "--out", tmp_path / "o")
    assert code == 2 and "unknown suite" in err


@pytest.mark.slow
def test_standard_suite_sizes_and_truth():
    seqs = list(load_suite("standard").generate(0))
    frames = sum(len(s) for s in seqs)
    assert len(seqs) >= 30 and 2000 <= frames <= 6000
    negatives = [s for s in seqs if s.truth.pallets.shape[0] == 0]
    assert len(negatives) >= 5
    assert all(1 <= s.truth.pallets.shape[0] <= 3 for s in seqs if s not in negatives)
    # visible pallets lie 0.5-6 m from the sensor
    d = [np.hypot(*s.truth.in_sensor_frame(t)[:, :2].T) for s in seqs for t in range(len(s))]
    d = np.concatenate(d)
    assert d.size > 1000 and d.min() >= 0.45 and d.max() <= 7.0


def test_generated_scans_agree_with_their_ground_truth():
    """In every frame where a pallet is visible, the returns on its face strip lie on the
    ground-truth face (placed with the ground-truth sensor pose) within the noise."""
    from pallet_bench.pallet import FACE_800, relative

    checked = 0
    for seq in load_suite("smoke").generate(0):
        for t in range(len(seq)):
            faces = seq.truth.in_sensor_frame(t)
            pts = seq.scans[t].points()
            for face in faces:
                rel = relative(np.broadcast_to(face, (len(pts), 3)), np.c_[pts, np.zeros(len(pts))])
                near = (np.abs(rel[:, 1]) < FACE_800.width / 2) & (np.abs(rel[:, 0]) < 0.1)
                assert near.sum() >= 3, (seq.name, t)
                assert np.median(np.abs(rel[near, 0])) < 0.02, (seq.name, t)
                checked += 1
    assert checked > 20


def test_sim_source_generates_once():
    src = open_dataset("sim:smoke")
    first = list(src.sequences())
    assert list(src.sequences()) == first           # the very same objects, not regenerated


def test_simulate_help_lists_the_builtin_suites():
    """The help's list is written out (no simulator import at CLI start): it must stay whole."""
    import argparse

    from pallet_bench.commands import simulate

    parser = argparse.ArgumentParser()
    simulate.add_parser(parser.add_subparsers())
    help_text = next(a.help for a in parser._subparsers._group_actions[0].choices["simulate"]._actions
                     if "--suite" in a.option_strings)
    assert f"({', '.join(suite_names())})" in help_text
