"""The PDT source (`pdt:DIR`): loader invariants and labels on the shared copy, selectors
and the split, and bad input on tiny subsets built in tmp_path (symlinks to the shared
files, plus a few damaged text files; nothing is copied into the repository)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pdt_files import ALLDATA, pdt_subset

from pallet_bench.errors import DatasetError
from pallet_bench.raster import PDT_README_GRID
from pallet_bench.scan import average_frames
from pallet_bench.sources import open_dataset, summarize
from pallet_bench.sources.pdt import (ANGLE_INCREMENT, ANGLE_MIN, PDTSource, face_from_label, match_columns,
                                      pdt_split, read_mat, read_scan_file)



@pytest.fixture(scope="module")
def shared(pdt_dir):
    src = open_dataset(f"pdt:{pdt_dir}")
    return src, {s.name: s for s in src.sequences()}


# --- the shared copy --------------------------------------------------------------------

def test_inspect_reports_the_shared_copy(pdt_dir, cli):
    code, out, err = cli("inspect", f"pdt:{pdt_dir}")
    assert code == 0, err
    s = json.loads(out)
    assert (s["sequences"], s["frames"], s["beams"], s["fov_deg"], s["labelled_pallets"]) == (436, 1780, 761, 190.0, 260)
    assert s["rate_hz"] == 16.0
    assert s["ground_truth"] == {"poses": 260, "no_pallet": 170, "count_only": 6, "unknown": 0}
    p = s["pdt"]
    assert (p["class1_files"], p["class2_files"], p["path_files"], p["path_sequences"]) == (260, 170, 2, 6)
    assert (p["labelled"], p["matched_columns"], p["unmatched_files"], p["missing"]) == (260, 430, [], [])
    assert p["mapping"]["grid"] == "PDT_GRID"


def test_names_order_and_geometry(shared):
    _, seqs = shared
    names = list(seqs)
    assert names[:2] == ["Class1/Scan1", "Class1/Scan2"] and names[259:261] == ["Class1/Scan260", "Class2/Scan1"]
    assert names[-6:] == [f"PalletPositionPaths{t}/{p}" for t in (1, 2) for p in (1, 2, 3)]
    for name, seq in seqs.items():
        n = 10 if name.startswith("PalletPositionPaths") else 4
        assert len(seq) == n
        np.testing.assert_allclose(seq.stamps, np.arange(n) * (0.25 if n == 10 else 1 / 16))
        s = seq.scans[0]
        assert s.beams == 761 and s.angle_min == pytest.approx(np.deg2rad(-95)) and s.angle_max == pytest.approx(np.deg2rad(95))
        assert seq.meta["split"] == pdt_split(name)


def test_no_return_values_become_nan(shared):
    _, seqs = shared
    raw_low = nan = 0
    for seq in seqs.values():
        if "file" in seq.meta and seq.meta["group"] != "paths":
            raw = read_scan_file(seq.meta["file"])
            raw_low += int((raw <= 0.05).sum())
            nan += sum(int(np.isnan(s.ranges).sum()) for s in seq.scans)
            np.testing.assert_array_equal(np.where(raw <= 0.05, np.nan, raw).astype(np.float32),
                                          np.stack([s.ranges for s in seq.scans]))
    assert raw_low == nan == 51  # the shared copy holds 51 readings of 0.05 m


def test_every_file_matches_exactly_one_column(shared, pdt_dir):
    _, seqs = shared
    dataset = read_mat(pdt_dir / ALLDATA / "DataSet565.mat", "Dataset")["Dataset"]
    cols = {"class1": [], "class2": []}
    for seq in seqs.values():
        g = seq.meta["group"]
        if g == "paths":
            continue
        j = seq.meta["column"]
        cols[g].append(j)
        mean = read_scan_file(seq.meta["file"]).mean(axis=0)
        np.testing.assert_array_equal(mean, dataset[:, j])          # exactly its column ...
    assert len(np.unique(dataset.T, axis=0)) == dataset.shape[1]    # ... and no other (columns are distinct)
    every = cols["class1"] + cols["class2"]
    assert sorted(every) == list(range(dataset.shape[1]))
    assert max(cols["class1"]) < min(cols["class2"])   # Class1 columns first
    # columns are not in file order (upstream issue #1): the shared subset keeps the upstream order
    assert seqs["Class1/Scan130"].meta["column"] == 129 and seqs["Class1/Scan131"].meta["column"] == 180
    assert seqs["Class1/Scan211"].meta["column"] == 130


def _label_fit(seq):
    """(end point -> nearest scan point distances (2,), per-label median distance of the
    face's scan points to the label line) in metres, over the 4 scans of the sequence."""
    pts = np.concatenate([s.points() for s in seq.scans])
    ends = np.array(seq.meta["face_ends_m"])
    d_end, _ = cKDTree(pts).query(ends)
    u = ends[1] - ends[0]
    length = np.linalg.norm(u)
    u /= length
    rel = pts - ends[0]
    along, across = rel @ u, rel @ np.array([-u[1], u[0]])
    on_face = (along > 0) & (along < length) & (np.abs(across) < 0.15)
    return d_end, float(np.median(np.abs(across[on_face])))


def test_labels_land_on_the_pallet_face(shared):
    _, seqs = shared
    fits = [_label_fit(s) for s in seqs.values() if s.truth.poses_known and s.truth.count]
    assert len(fits) == 260
    ends = np.concatenate([f[0] for f in fits])
    line = np.array([f[1] for f in fits])
    # measured on the shared copy (PDT_GRID): end points median 1.1 cm, p95 4.3 cm, max 12.1 cm;
    # face points to the label line: median over labels 2.2 cm, max 6.3 cm
    assert np.median(ends) < 0.015 and np.percentile(ends, 95) < 0.05 and ends.max() < 0.13
    assert np.median(line) < 0.025 and line.max() < 0.07


def test_label_pose_convention(shared):
    _, seqs = shared
    for seq in seqs.values():
        if not (seq.truth.poses_known and seq.truth.count):
            continue
        x, y, yaw = seq.truth.pallets[0]
        ends = np.array(seq.meta["face_ends_m"])
        np.testing.assert_allclose([x, y], ends.mean(axis=0), atol=1e-6)  # meta rounds to 1 um
        normal = np.array([np.cos(yaw), np.sin(yaw)])
        assert normal @ -np.array([x, y]) > 0                        # faces the sensor
        assert abs(normal @ (ends[1] - ends[0])) < 1e-5               # perpendicular to the face
        assert seq.truth.sensor_poses is None and seq.truth.visible.shape == (4, 1) and seq.truth.visible.all()
        assert seq.truth.in_sensor_frame(0).shape == (1, 3)
    # a face straight ahead, square to the sensor, has yaw = pi
    pose, _ = face_from_label([100.0, 150.0, 150.0, 150.0])
    assert abs(abs(pose[2]) - np.pi) < 1e-12


def test_label_boxes_hold_the_face_line(shared):
    _, seqs = shared
    n = 0
    for seq in seqs.values():
        if seq.truth.poses_known and seq.truth.count:
            x1, y1, x2, y2 = seq.meta["label_px"]
            for key in ("face_box_px", "pallet_box_px"):   # [x y w h], 1-based image pixels
                bx, by, bw, bh = seq.meta[key]
                assert bx - 2 <= min(x1, x2) and max(x1, x2) <= bx + bw + 2
                assert by - 2 <= min(y1, y2) and max(y1, y2) <= by + bh + 2
            n += 1
    assert n == 260


def test_refined_mapping_puts_labels_closer_than_the_readme_mapping(shared):
    _, seqs = shared
    ours, readme = [], []
    for seq in seqs.values():
        if seq.truth.poses_known and seq.truth.count:
            pts = np.concatenate([s.points() for s in seq.scans])
            tree = cKDTree(pts)
            ours.append(tree.query(np.array(seq.meta["face_ends_m"]))[0])
            readme.append(tree.query(face_from_label(seq.meta["label_px"], PDT_README_GRID)[1])[0])
    # measured: median 1.1 cm (ours) vs 1.7 cm (README's mapping)
    assert np.median(ours) < np.median(readme) - 0.004


def test_trajectory_rows_are_path_major(shared):
    _, seqs = shared
    for t in (1, 2):
        paths = [np.stack([s.ranges for s in seqs[f"PalletPositionPaths{t}/{p}"].scans]) for p in (1, 2, 3)]
        within = [np.nanmedian(np.abs(np.diff(p, axis=0))) for p in paths]
        across = [np.nanmedian(np.abs(paths[i][-1] - paths[i + 1][0])) for i in (0, 1)]
        assert max(within) < min(across)   # consecutive frames of a path are similar scans
        truth = seqs[f"PalletPositionPaths{t}/1"].truth
        assert truth.pallets is None and truth.pallet_count == 1


def test_frame_averaging_gives_the_dataset_column(shared, pdt_dir):
    _, seqs = shared
    seq = seqs["Class1/Scan12"]
    avg = average_frames(seq, 4)
    assert len(avg) == 1 and avg.truth.visible.shape == (1, 1)
    assert avg.scans[0].stamp == pytest.approx(3 / 16)


# --- selectors and the split ------------------------------------------------------------

def test_pdt_split_rule():
    assert [pdt_split(f"Class1/Scan{n}") for n in (1, 30, 31, 40, 41, 71, 80, 81, 111)] == \
        ["train", "train", "test", "test", "train", "test", "test", "train", "test"]
    assert pdt_split("Class2/Scan35") == "test" and pdt_split("Class2/Scan45") == "train"
    assert pdt_split("PalletPositionPaths1/2") == "test"
    with pytest.raises(ValueError, match="not a PDT sequence"):
        pdt_split("walk/scan")


@pytest.mark.parametrize("sel, sequences, labelled", [
    ("#test,class1", 60, 60), ("#class1,test", 60, 60), ("#train", 330, 200), ("#test", 106, 60),
    ("#paths", 6, 0), ("#class2", 170, 0), ("#class1,class2,train", 330, 200), ("#paths,train", None, None),
])
def test_selectors(pdt_dir, sel, sequences, labelled):
    spec = f"pdt:{pdt_dir}{sel}"
    if sequences is None:
        with pytest.raises(DatasetError, match="selects no sequence"):
            summarize(open_dataset(spec))
        return
    src = open_dataset(spec)
    s = summarize(src)
    assert (s["sequences"], s["labelled_pallets"]) == (sequences, labelled)
    split = {"train", "test"} & set(sel[1:].split(","))
    for seq in src.sequences():
        if split:
            assert seq.meta["split"] in split


def test_bad_selectors(pdt_dir):
    with pytest.raises(DatasetError, match="unknown selector 'tset'"):
        open_dataset(f"pdt:{pdt_dir}#tset")
    with pytest.raises(DatasetError, match="nothing after '#'"):
        open_dataset(f"pdt:{pdt_dir}#")


# --- tiny subsets in tmp_path -------------------------------------------------------------

def _write_damaged(root: Path, name: str, pdt_dir: Path, edit) -> Path:
    lines = (pdt_dir / ALLDATA / name).read_text().split("\n")
    dst = root / ALLDATA / name
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text("\n".join(edit(lines)))
    return dst


def test_subset_with_mats_keeps_the_labels_of_the_full_copy(tmp_path, pdt_dir, shared):
    _, full = shared
    root = pdt_subset(tmp_path, pdt_dir, ["Class1/Scan131.txt", "Class1/Scan5.txt", "Class2/Scan90.txt",
                                       "DataSet565.mat", "PalletImages/PalletWidth_Box250size.mat"])
    seqs = {s.name: s for s in open_dataset(f"pdt:{root}").sequences()}
    assert list(seqs) == ["Class1/Scan5", "Class1/Scan131", "Class2/Scan90"]
    for name in ("Class1/Scan5", "Class1/Scan131"):
        np.testing.assert_array_equal(seqs[name].truth.pallets, full[name].truth.pallets)
        assert seqs[name].meta["column"] == full[name].meta["column"]
    assert seqs["Class2/Scan90"].truth.count == 0
    # DIR may also name Pallet_Detection/ or AllData/ itself
    assert summarize(open_dataset(f"pdt:{root / ALLDATA}"))["sequences"] == 3


def test_a_folder_with_a_hash_in_its_name(tmp_path, pdt_dir):
    """'pdt#3' was split at the '#' ('pdt' does not exist, '3' no selector); selectors still
    follow the last '#'."""
    root = pdt_subset(tmp_path, pdt_dir, ["Class1/Scan1.txt", "Class2/Scan2.txt"]).rename(tmp_path / "pdt#3")
    assert [s.name for s in open_dataset(f"pdt:{root}").sequences()] == ["Class1/Scan1", "Class2/Scan2"]
    assert [s.name for s in open_dataset(f"pdt:{root}#class2").sequences()] == ["Class2/Scan2"]


def test_subset_without_mats_has_unknown_poses(tmp_path, pdt_dir):
    root = pdt_subset(tmp_path, pdt_dir, ["Class1/Scan1.txt", "Class1/Scan2.txt"])
    src = open_dataset(f"pdt:{root}")
    seqs = list(src.sequences())
    assert [s.name for s in seqs] == ["Class1/Scan1", "Class1/Scan2"]
    for s in seqs:
        assert s.truth.pallets is None and s.truth.pallet_count == 1
        assert s.meta["label_missing"] == "DataSet565.mat is missing"
    info = src.extra_info()["pdt"]
    assert info["labelled"] == 0 and info["unlabelled"] == ["Class1/Scan1", "Class1/Scan2"]
    assert set(info["missing"]) == {"Class2/", "TrajectoryDataset/", "DataSet565.mat",
                                    "PalletImages/PalletWidth_Box250size.mat"}
    assert summarize(src)["labelled_pallets"] == 0
    with pytest.raises(DatasetError, match="selector 'paths' but .*TrajectoryDataset does not exist"):
        open_dataset(f"pdt:{root}#paths")


def test_unmatched_file_is_counted_not_guessed(tmp_path, pdt_dir):
    root = pdt_subset(tmp_path, pdt_dir, ["DataSet565.mat", "PalletImages/PalletWidth_Box250size.mat"])

    def nudge(lines):  # one reading 1 cm longer: no column equals the mean any more
        idx, value = lines[500].split()
        lines[500] = f" {idx} {float(value) + 0.01:.6f}"
        return lines
    _write_damaged(root, "Class1/Scan3.txt", pdt_dir, nudge)
    src = open_dataset(f"pdt:{root}")
    (seq,) = list(src.sequences())
    assert seq.meta["column"] is None and seq.truth.pallets is None and seq.truth.pallet_count == 1
    assert src.extra_info()["pdt"]["unmatched_files"] == ["Class1/Scan3"]


def test_match_columns_takes_each_column_once():
    rng = np.random.default_rng(0)
    dataset = np.round(rng.uniform(0.1, 8, (761, 5)) * 400) / 400
    dataset[:, 3] = dataset[:, 1]                        # two identical columns
    means = [dataset[:, 1], dataset[:, 4], dataset[:, 1], dataset[:, 0] + 0.01]
    assert match_columns(means, dataset) == [1, 4, 3, None]


@pytest.mark.parametrize("edit, message", [
    (lambda lines: lines[:1001], r"Scan2\.txt: truncated after line 1001: 1000 of 3044 readings"),
    (lambda lines: lines[:99] + ["garbage here"] + lines[100:], r"Scan2\.txt: line 100: expected 'beam_index range_m', got 'garbage here'"),
    (lambda lines: lines[:99] + [" 7 1.000000"] + lines[100:], r"Scan2\.txt: line 100: beam index 7, expected 98"),
    (lambda lines: lines + [" 0 1.0"], r"Scan2\.txt: line 3046: more than 3044 readings"),
    (lambda lines: lines[:50] + [" 49 1.2.3"] + lines[51:], r"Scan2\.txt: line 51: expected 'beam_index range_m'"),
])
def test_damaged_scan_file_names_file_and_line(tmp_path, pdt_dir, edit, message):
    root = pdt_subset(tmp_path, pdt_dir, ["Class1/Scan1.txt"])
    _write_damaged(root, "Class1/Scan2.txt", pdt_dir, edit)
    src = open_dataset(f"pdt:{root}")
    with pytest.raises(DatasetError, match=message):
        list(src.sequences())


def test_differently_written_scan_file_reads_the_same(tmp_path, pdt_dir):
    # CRLF line ends and a '+1' index: not the upstream bytes, but the same readings
    def rewrite(lines):
        lines = [ln + "\r" for ln in lines]
        lines[2] = " +1 " + lines[2].split()[1]
        return lines
    path = _write_damaged(tmp_path / "pdt", "Class1/Scan4.txt", pdt_dir, rewrite)
    np.testing.assert_array_equal(read_scan_file(path), read_scan_file(pdt_dir / ALLDATA / "Class1/Scan4.txt"))


def test_damaged_trajectory_file(tmp_path, pdt_dir):
    from scipy.io import savemat

    root = tmp_path / "pdt"
    (root / ALLDATA / "TrajectoryDataset").mkdir(parents=True)
    good = read_mat(pdt_dir / ALLDATA / "TrajectoryDataset" / "PalletPositionPaths1.mat", "ScanRanges", "x", "y")
    bad = root / ALLDATA / "TrajectoryDataset" / "PalletPositionPaths7.mat"
    savemat(bad, {"ScanRanges": good["ScanRanges"], "x": good["y"], "y": good["x"]})  # swapped: wrong angles
    with pytest.raises(DatasetError, match=r"PalletPositionPaths7\.mat: row \d+, beam \d+: x, y are at"):
        list(open_dataset(f"pdt:{root}").sequences())
    savemat(bad, {"ScanRanges": good["ScanRanges"][:29], "x": good["x"][:29], "y": good["y"][:29]})
    with pytest.raises(DatasetError, match=r"'ScanRanges' has shape \(29, 761\)"):
        list(open_dataset(f"pdt:{root}").sequences())
    bad.write_bytes(b"not a mat file")
    with pytest.raises(DatasetError, match=r"PalletPositionPaths7\.mat: not a readable \.mat file"):
        list(open_dataset(f"pdt:{root}").sequences())


def test_missing_folders(tmp_path):
    with pytest.raises(DatasetError, match="no such folder"):
        open_dataset(f"pdt:{tmp_path / 'nope'}")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"not a PDT folder: .*Pallet_Detection/AllData has none of Class1/"):
        open_dataset(f"pdt:{tmp_path / 'empty'}")
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="not a folder"):
        open_dataset(f"pdt:{tmp_path / 'file'}")


def test_cli_missing_dir_is_one_line_exit_2(cli):
    code, out, err = cli("inspect", "pdt:/nonexistent")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "/nonexistent: no such folder" in err and "Traceback" not in err


def test_source_class_and_repeatable_sequences(shared):
    src, _ = shared
    assert isinstance(src, PDTSource) and src.kind == "pdt"
    a, b = next(iter(src.sequences())), next(iter(src.sequences()))
    assert a is not b and a.truth.pallets is not b.truth.pallets   # callers may not corrupt the cache
    np.testing.assert_array_equal(a.truth.pallets, b.truth.pallets)
    assert a.scans[0].angle_increment == pytest.approx(ANGLE_INCREMENT) and a.scans[0].angle_min == ANGLE_MIN
