"""`pdt:DIR[#SELECTORS]`: the PDT dataset of real S3000 scans (Mohamed et al., Data in
Brief 24 (2019) 103837; github.com/EmaroLab/PDT) in its upstream layout
``DIR/Pallet_Detection/AllData/...``, any subset of its files. See docs/pdt.md.

Sequences, in this order:
- ``Class1/ScanK``: the 4 consecutive scans of ``Class1/ScanK.txt`` (pallet present),
  stamped 0, 1/16, 2/16, 3/16 s; ground truth = the dataset's labelled front face.
- ``Class2/ScanK``: the same for ``Class2/ScanK.txt``; ground truth "known: no pallet".
- ``PalletPositionPathsT/P``: path P (1..3) of ``TrajectoryDataset/PalletPositionPathsT.mat``,
  its frames 0.25 s apart; ground truth "one pallet, pose unknown".

The traps of the format (the dataset README), handled here:
- beam angles are -95 deg + 0.25 deg * idx (``AngleVector.mat`` is wrong and unused);
  ranges <= 0.05 m are "no return" (``Scan.create(range_min=0.05)``).
- ``DataSet565.mat`` columns are not in file order: each text file is matched to its
  column by content (the mean of its 4 scans, from the raw text values, equals the
  column), and the label of Class1 column i is row i of ``PalletWidth_Box250size.mat``.
- labels are image pixels of the non-square PDT mapping (`raster.PDT_GRID`).

Selectors after ``#``, comma-separated: ``class1``, ``class2``, ``paths`` (a union of
groups) and ``train``, ``test`` (the project-wide split, `pdt_split`); groups and split
intersect, e.g. ``pdt:DIR#test,class1``.
"""
from __future__ import annotations

import copy
import functools
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import DatasetError
from ..pallet import wrap_angle
from ..raster import PDT_GRID, PDT_README_GRID, Grid
from ..scan import GroundTruth, Scan, ScanSequence
from .base import Source

BEAMS = 761
ANGLE_MIN = float(np.deg2rad(-95.0))
ANGLE_INCREMENT = float(np.deg2rad(0.25))
RANGE_MIN = 0.05                 # readings <= 0.05 m are the S3000's "no return"
SCANS_PER_FILE = 4
FILE_PERIOD = 1.0 / 16.0         # consecutive S3000 scans at 16 Hz
PATHS_PER_FILE = 3               # straight at the pallet, keeping it left, keeping it right
PATH_PERIOD = 0.25               # one trajectory frame per key press, stamped at 4 Hz

GROUPS = ("class1", "class2", "paths")
_FOLDERS = {"class1": "Class1", "class2": "Class2", "paths": "TrajectoryDataset"}
SPLITS = ("train", "test")
SPLIT_RULE = "Class1/Class2 file n is test when ((n - 1) // 10) % 4 == 3, else train; trajectory paths are test"

_LAYOUT = Path("Pallet_Detection") / "AllData"
_SCAN_FILE = re.compile(r"^Scan(\d+)\.txt$")
_PATH_FILE = re.compile(r"^PalletPositionPaths(\d+)\.mat$")
_SEQ_NAME = re.compile(r"^Class([12])/Scan(\d+)$")


def pdt_split(sequence_name: str) -> str:
    """"train" or "test" for a PDT sequence name (the project-wide split).

    A Class1/Class2 file numbered n is in test when ``((n - 1) // 10) % 4 == 3``: blocks
    of 10 consecutive files, every fourth block, so neighbouring (similar) scans stay on
    one side. Trajectory paths are always test."""
    m = _SEQ_NAME.match(sequence_name)
    if m:
        n = int(m.group(2))
        return "test" if ((n - 1) // 10) % 4 == 3 else "train"
    if sequence_name.startswith("PalletPositionPaths"):
        return "test"
    raise ValueError(f"'{sequence_name}' is not a PDT sequence name")


# --- reading files ---------------------------------------------------------------------

_INDEX_TOKENS = [str(i).encode() for i in range(BEAMS)] * SCANS_PER_FILE


def _file_key(path: Path) -> tuple[str, int, int]:
    st = path.stat()
    return (os.path.abspath(path), st.st_mtime_ns, st.st_size)


def read_scan_file(path: str | os.PathLike) -> np.ndarray:
    """One ``ScanK.txt`` -> (4, 761) float64 raw range values (metres, as written: no
    return is still 0.05 here). Cached by path, mtime and size."""
    path = Path(path)
    try:
        return _read_scan_file(*_file_key(path))
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file") from None


@functools.lru_cache(maxsize=2048)
def _read_scan_file(path: str, mtime_ns: int, size: int) -> np.ndarray:
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc.strerror}") from None
    tokens = data.split()
    # fast path: the beam indices compared as bytes, only the ranges parsed as floats
    if len(tokens) == 2 * len(_INDEX_TOKENS) and tokens[0::2] == _INDEX_TOKENS:
        try:
            out = np.array(tokens[1::2], dtype=np.float64).reshape(SCANS_PER_FILE, BEAMS)
        except ValueError:
            out = None
    else:
        out = None
    if out is None:
        out = _parse_scan_file_slowly(path, data)
    out.flags.writeable = False  # shared by the cache
    return out


def _parse_scan_file_slowly(path: str, data: bytes) -> np.ndarray:
    """Line by line, for files the fast path refuses: the ranges of a valid file written
    differently (e.g. ``+1`` as an index), else a DatasetError naming the first bad line."""
    n = SCANS_PER_FILE * BEAMS
    count, last = 0, 0
    values = np.empty(n, np.float64)
    for lineno, raw in enumerate(data.split(b"\n"), start=1):
        line = raw.strip()
        if not line:
            continue
        text = line.decode("utf-8", "replace")[:40]
        parts = line.split()
        if count == n:
            raise DatasetError(f"{path}: line {lineno}: more than {n} readings ({SCANS_PER_FILE} scans of {BEAMS} beams)")
        try:
            if len(parts) != 2:
                raise ValueError
            idx = int(parts[0])
            value = float(parts[1])
        except ValueError:
            raise DatasetError(f"{path}: line {lineno}: expected 'beam_index range_m', got '{text}'") from None
        if idx != count % BEAMS:
            raise DatasetError(f"{path}: line {lineno}: beam index {idx}, expected {count % BEAMS}")
        values[count] = value
        count, last = count + 1, lineno
    if count < n:
        raise DatasetError(f"{path}: truncated after line {last}: {count} of {n} readings "
                           f"({SCANS_PER_FILE} scans of {BEAMS} beams)")
    return values.reshape(SCANS_PER_FILE, BEAMS)


def read_mat(path: str | os.PathLike, *names: str) -> dict[str, np.ndarray]:
    """The named variables of a MATLAB v5 .mat file, cached; a DatasetError names the
    file and the variable when one is missing or unreadable."""
    path = Path(path)
    try:
        arrays = _read_mat(*_file_key(path))
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file") from None
    missing = [n for n in names if n not in arrays]
    if missing:
        raise DatasetError(f"{path}: no variable '{missing[0]}' (has: {', '.join(sorted(arrays)) or 'none'})")
    for n in names:   # text where numbers belong failed later in a float conversion (an internal error)
        if np.asarray(arrays[n]).dtype.kind in "USV":
            raise DatasetError(f"{path}: variable '{n}' holds {np.asarray(arrays[n]).dtype} values, expected numbers")
    return {n: arrays[n] for n in names}


@functools.lru_cache(maxsize=64)
def _read_mat(path: str, mtime_ns: int, size: int) -> dict:
    from scipy.io import loadmat

    try:
        arrays = loadmat(path)
    except NotImplementedError:  # scipy's answer to MATLAB v7.3 (HDF5) files
        raise DatasetError(f"{path}: MATLAB v7.3 file; save it as -v7 (the upstream PDT files are v5)") from None
    except Exception as exc:  # scipy raises ValueError, TypeError, OSError, ... on bad bytes
        raise DatasetError(f"{path}: not a readable .mat file ({type(exc).__name__}: {exc})") from None
    return {k: v for k, v in arrays.items() if not k.startswith("__")}


def load_gray_images(root: str | os.PathLike) -> list[np.ndarray]:
    """PDT's ``GrayImages250size.mat`` images (uint8 250x250, dark ink on white), one per
    DataSet565 column. For comparing bitmaps with PDT's own; the loader does not need them."""
    cells = read_mat(_find_alldata(Path(root)) / "PalletImages" / "GrayImages250size.mat", "GrayImages")["GrayImages"]
    return [np.asarray(c, np.uint8) for c in cells.reshape(-1)]


# --- content matching and labels -------------------------------------------------------

def _mean_key(mean: np.ndarray) -> bytes:
    # Ranges have 1 cm resolution, so 400 * (mean of 4) is an integer (the sum in cm):
    # an exact hash key that survives the float rounding of MATLAB's mean.
    return np.rint(np.asarray(mean, np.float64) * 400.0).astype(np.int64).tobytes()


def match_columns(means: list[np.ndarray], dataset: np.ndarray, tol: float = 1e-6) -> list[int | None]:
    """The DataSet565 column of each file, from the mean of its 4 raw scans (None when no
    column equals it within `tol` m at every beam). Each column is used at most once;
    files are matched in the order given (identical scans take columns in order)."""
    dataset = np.asarray(dataset, np.float64)
    by_key: dict[bytes, list[int]] = {}
    for j in range(dataset.shape[1]):
        by_key.setdefault(_mean_key(dataset[:, j]), []).append(j)
    used: set[int] = set()
    out: list[int | None] = []
    for mean in means:
        hit = None
        candidates = by_key.get(_mean_key(mean), [])
        if dataset.shape[0] == mean.shape[0]:
            # 1 cm data: the key finds the column; otherwise fall back to a direct search
            if not candidates:
                free = np.array([j for j in range(dataset.shape[1]) if j not in used], dtype=int)
                if free.size:
                    d = np.abs(dataset[:, free] - mean[:, None]).max(axis=0)
                    candidates = [int(free[i]) for i in np.nonzero(d <= tol)[0]]
            for j in candidates:
                if j not in used and np.abs(dataset[:, j] - mean).max() <= tol:
                    hit = j
                    break
        if hit is not None:
            used.add(hit)
        out.append(hit)
    return out


def face_from_label(width_px, grid: Grid = PDT_GRID) -> tuple[np.ndarray, np.ndarray]:
    """A ``PalletWidth`` row [x1 y1 x2 y2] (1-based image pixels, x = column) -> (pose
    [x, y, yaw] of the face centre with the normal pointing towards the sensor side,
    (2, 2) end points in metres), in the sensor frame."""
    c1, r1, c2, r2 = np.asarray(width_px, np.float64)
    ends = grid.to_metre(np.array([[r1 - 1.0, c1 - 1.0], [r2 - 1.0, c2 - 1.0]]))
    centre = ends.mean(axis=0)
    u = ends[1] - ends[0]
    normal = np.array([-u[1], u[0]])
    if normal @ (-centre) < 0:   # towards the sensor (the fork side)
        normal = -normal
    return np.array([centre[0], centre[1], float(wrap_angle(np.arctan2(normal[1], normal[0])))]), ends


# --- the mapping fit (how PDT_GRID was measured) ---------------------------------------

def fit_pdt_grid(images: list[np.ndarray], scans: list[np.ndarray], start: Grid = PDT_README_GRID,
                 ink: float = 0.25, gate_px: float = 3.0, iterations: int = 50) -> Grid:
    """Fit the axis-aligned pixel <-> metre mapping of PDT's images: every pixel with ink
    darkness ``(255 - v) / 255 > ink`` is paired with the nearest scan point of its image
    (within `gate_px` under the current mapping) and ``row = r0 - rx x``, ``col = c0 +
    cy y`` are solved by darkness-weighted least squares, until the mapping stops moving.
    `scans` are (761,) range columns (DataSet565), one per image."""
    from scipy.spatial import cKDTree

    angles = ANGLE_MIN + ANGLE_INCREMENT * np.arange(BEAMS)
    pts, inks = [], []
    for img, r in zip(images, scans):
        r = np.asarray(r, np.float64)
        ok = r > RANGE_MIN
        pts.append(np.stack([r[ok] * np.cos(angles[ok]), r[ok] * np.sin(angles[ok])], axis=1))
        w = (255.0 - np.asarray(img, np.float64)) / 255.0
        rr, cc = np.nonzero(w > ink)
        inks.append((np.stack([rr, cc], axis=1).astype(np.float64), w[rr, cc]))
    p = np.array([start.r0, start.rx, start.c0, start.cy])
    h, wd = images[0].shape
    for _ in range(iterations):
        xs, ys, rs, cs, ws = [], [], [], [], []
        for xy, (rc, w) in zip(pts, inks):
            pr = np.stack([p[0] - p[1] * xy[:, 0], p[2] + p[3] * xy[:, 1]], axis=1)
            inside = (pr[:, 0] > -1) & (pr[:, 0] < h) & (pr[:, 1] > -1) & (pr[:, 1] < wd)
            if not inside.any() or not len(rc):
                continue
            d, k = cKDTree(pr[inside]).query(rc)
            g = d < gate_px
            near = xy[inside][k[g]]
            xs.append(near[:, 0]); ys.append(near[:, 1]); rs.append(rc[g, 0]); cs.append(rc[g, 1]); ws.append(w[g])
        x, y, r, c, sw = (np.concatenate(v) for v in (xs, ys, rs, cs, ws))
        sw = np.sqrt(sw)
        r0, rx = np.linalg.lstsq(np.stack([np.ones_like(x), -x], 1) * sw[:, None], r * sw, rcond=None)[0]
        c0, cy = np.linalg.lstsq(np.stack([np.ones_like(y), y], 1) * sw[:, None], c * sw, rcond=None)[0]
        new = np.array([r0, rx, c0, cy])
        done = np.abs(new - p).max() < 1e-4
        p = new
        if done:
            break
    return Grid(h, wd, r0=float(p[0]), rx=float(p[1]), c0=float(p[2]), cy=float(p[3]))


# --- the source -------------------------------------------------------------------------

def _find_alldata(root: Path) -> Path:
    """DIR, DIR/Pallet_Detection or DIR/Pallet_Detection/AllData -> the AllData folder."""
    if not root.exists():
        raise DatasetError(f"{root}: no such folder (expected the PDT dataset, DIR/{_LAYOUT.as_posix()}/...)")
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder (expected the PDT dataset, DIR/{_LAYOUT.as_posix()}/...)")
    for cand in (root / _LAYOUT, root / "AllData", root):
        if cand.is_dir() and any((cand / n).exists() for n in ("Class1", "Class2", "TrajectoryDataset", "DataSet565.mat")):
            return cand
    raise DatasetError(f"{root}: not a PDT folder: {root / _LAYOUT} has none of Class1/, Class2/, "
                       f"TrajectoryDataset/ (download: github.com/EmaroLab/PDT)")


def _numbered(folder: Path, pattern: re.Pattern) -> list[tuple[int, Path]]:
    out = []
    for p in folder.iterdir():
        m = pattern.match(p.name)
        if m and p.is_file():
            out.append((int(m.group(1)), p))
    return sorted(out)


def _parse_selectors(spec: str, text: str) -> tuple[set[str], set[str]]:
    """(groups named, splits named); either may be empty (= all)."""
    groups, splits = set(), set()
    for raw in text.split(","):
        s = raw.strip().lower()
        if s in GROUPS:
            groups.add(s)
        elif s in SPLITS:
            splits.add(s)
        else:
            raise DatasetError(f"dataset spec '{spec}': unknown selector '{raw.strip()}'; "
                               f"known: {', '.join(GROUPS + SPLITS)}")
    return groups, splits


@dataclass
class _Loaded:
    sequences: list[tuple[str, np.ndarray, float, GroundTruth, dict]]   # name, ranges (T, 761), period, truth, meta
    info: dict


@dataclass
class _Labels:
    """The Class1 label variables (row i = Class1 column i); None when absent."""

    widths: np.ndarray | None = None        # PalletWidth [x1 y1 x2 y2]
    face_boxes: np.ndarray | None = None    # PalletBox of PalletWidth_Box250size.mat [x y w h]
    pallet_boxes: np.ndarray | None = None  # PalletBox of WholePalletBox340samples.mat [x y w h]


class PDTSource(Source):
    """The PDT dataset (see the module docstring); `grid` is the image mapping used for labels."""

    kind = "pdt"

    def __init__(self, spec: str, arg: str, seed: int = 0, grid: Grid = PDT_GRID, **options):
        super().__init__(spec, arg, seed)
        path, sep, sel = arg.rpartition("#")
        if not sep or "/" in sel or Path(arg).expanduser().exists():   # a folder named like 'runs#3' is a path
            path, sel = arg, ""
        elif not sel.strip():
            raise DatasetError(f"dataset spec '{spec}': nothing after '#'; selectors: {', '.join(GROUPS + SPLITS)}")
        self.root = Path(path).expanduser()
        self.alldata = _find_alldata(self.root)
        named, splits = _parse_selectors(spec, sel) if sel else (set(), set())
        for g in sorted(named):  # a group asked for by name must be there
            if not (self.alldata / _FOLDERS[g]).is_dir():
                raise DatasetError(f"dataset spec '{spec}': selector '{g}' but {self.alldata / _FOLDERS[g]} does not exist")
        self.groups, self.splits = named or set(GROUPS), splits or set(SPLITS)
        self.grid = grid
        self._loaded: _Loaded | None = None

    def sequences(self) -> Iterator[ScanSequence]:
        for name, ranges, period, truth, meta in self._load().sequences:
            scans = [Scan.create(ranges[i], ANGLE_MIN, ANGLE_INCREMENT, i * period, range_min=RANGE_MIN)
                     for i in range(ranges.shape[0])]
            yield ScanSequence(name, scans, copy.deepcopy(truth), dict(meta))   # the loaded cache stays as read

    def extra_info(self) -> dict:
        return self._load().info

    # The heavy part runs once per source; parsed files are also cached across sources.
    def _load(self) -> _Loaded:
        if self._loaded is None:
            missing: list[str] = []
            files = {g: self._scan_files(g, missing) for g in ("class1", "class2")}
            raw = {g: [read_scan_file(p) for _, p in files[g]] for g in files}
            columns, n_columns = self._match(raw, missing)
            labels = self._labels(missing) if files["class1"] else _Labels()
            seqs, unlabelled = [], []
            for g in files:
                for (n, path), ranges, col in zip(files[g], raw[g], columns[g]):
                    name = f"{_FOLDERS[g]}/Scan{n}"
                    meta = {"file": str(path), "group": g, "number": n, "split": pdt_split(name), "column": col}
                    if g == "class2":
                        truth = GroundTruth.no_pallet()
                    else:
                        truth, extra = self._class1_truth(col, n_columns, labels)
                        meta.update(extra)
                        if "label_missing" in extra:
                            unlabelled.append(name)
                    seqs.append((name, ranges, FILE_PERIOD, truth, meta))
            path_files = self._path_files(missing)
            for t, path in path_files:
                for p, ranges in enumerate(_read_paths(path), start=1):
                    meta = {"file": str(path), "group": "paths", "number": t, "path": p, "split": "test"}
                    seqs.append((f"PalletPositionPaths{t}/{p}", ranges, PATH_PERIOD, GroundTruth.count_only(1), meta))
            if not seqs:
                raise DatasetError(f"{self.spec}: selects no sequence in {self.alldata}"
                                   + (f" (missing: {', '.join(missing)})" if missing else ""))
            unmatched = [f"{_FOLDERS[g]}/Scan{n}" for g in files for (n, _), c in zip(files[g], columns[g]) if c is None]
            info = {
                "root": str(self.alldata),
                "selectors": {"groups": sorted(self.groups), "splits": sorted(self.splits)},
                "class1_files": len(files["class1"]),
                "class2_files": len(files["class2"]),
                "path_files": len(path_files),
                "path_sequences": len(path_files) * PATHS_PER_FILE,
                "labelled": len(files["class1"]) - len(unlabelled),
                "unlabelled": unlabelled,
                "dataset_columns": n_columns,
                "label_rows": None if labels.widths is None else int(labels.widths.shape[0]),
                "matched_columns": sum(c is not None for g in columns for c in columns[g]),
                "unmatched_files": unmatched,
                "missing": missing,
                "mapping": _describe_grid(self.grid),
                "split": SPLIT_RULE,
            }
            self._loaded = _Loaded(seqs, {"pdt": info})
        return self._loaded

    def _scan_files(self, group: str, missing: list[str]) -> list[tuple[int, Path]]:
        """The selected ScanK.txt of one class folder, by number."""
        folder = self.alldata / _FOLDERS[group]
        if not folder.is_dir():
            missing.append(f"{_FOLDERS[group]}/")
            return []
        if group not in self.groups:
            return []
        return [(n, p) for n, p in _numbered(folder, _SCAN_FILE)
                if pdt_split(f"{_FOLDERS[group]}/Scan{n}") in self.splits]

    def _match(self, raw: dict[str, list[np.ndarray]], missing: list[str]) -> tuple[dict, int | None]:
        """The DataSet565 column of every loaded file (None: unmatched), and the column count."""
        columns = {g: [None] * len(raw[g]) for g in raw}
        if not any(raw.values()):
            return columns, None
        path = self.alldata / "DataSet565.mat"
        if not path.is_file():
            missing.append("DataSet565.mat")
            return columns, None
        dataset = read_mat(path, "Dataset")["Dataset"]
        if dataset.ndim == 2 and dataset.shape[0] != BEAMS and dataset.shape[1] == BEAMS:
            dataset = dataset.T  # one scan per row instead of per column
        if dataset.ndim != 2 or dataset.shape[0] != BEAMS or dataset.dtype.kind != "f":
            raise DatasetError(f"{path}: variable 'Dataset' has shape {dataset.shape}, expected ({BEAMS}, N)")
        means = [r.mean(axis=0) for g in raw for r in raw[g]]
        matched = iter(match_columns(means, dataset))
        return {g: [next(matched) for _ in raw[g]] for g in raw}, int(dataset.shape[1])

    def _labels(self, missing: list[str]) -> _Labels:
        labels = _Labels()
        width_path = self.alldata / "PalletImages" / "PalletWidth_Box250size.mat"
        if width_path.is_file():
            labels.widths = _label_rows(width_path, "PalletWidth")
            labels.face_boxes = _label_rows(width_path, "PalletBox", optional=True)
        else:
            missing.append("PalletImages/PalletWidth_Box250size.mat")
        whole_path = self.alldata / "PalletImages" / "WholePalletBox340samples.mat"
        if whole_path.is_file():
            labels.pallet_boxes = _label_rows(whole_path, "PalletBox", optional=True)
        return labels

    def _class1_truth(self, col: int | None, n_columns: int | None, labels: _Labels) -> tuple[GroundTruth, dict]:
        """The ground truth of a Class1 file in column `col`, and what goes into its meta."""
        w = labels.widths
        if col is None:
            reason = "no DataSet565 column matches the file" if n_columns is not None else "DataSet565.mat is missing"
        elif w is None:
            reason = "PalletWidth_Box250size.mat is missing"
        elif col >= w.shape[0] or not np.all(np.isfinite(w[col])):
            reason = f"no PalletWidth row for column {col}"
        else:
            pose, ends = face_from_label(w[col], self.grid)
            truth = GroundTruth(pallets=pose[None, :], sensor_poses=None,
                                visible=np.ones((SCANS_PER_FILE, 1), bool), pallet_count=1)
            meta = {"label_px": _row(w, col), "face_ends_m": ends.round(6).tolist()}
            for key, boxes in (("face_box_px", labels.face_boxes), ("pallet_box_px", labels.pallet_boxes)):
                if boxes is not None and col < boxes.shape[0]:
                    meta[key] = _row(boxes, col)
            return truth, meta
        return GroundTruth.count_only(1), {"label_missing": reason}   # a pallet is there, pose unknown

    def _path_files(self, missing: list[str]) -> list[tuple[int, Path]]:
        folder = self.alldata / _FOLDERS["paths"]
        if not folder.is_dir():
            missing.append(f"{_FOLDERS['paths']}/")
            return []
        if "paths" not in self.groups or "test" not in self.splits:
            return []
        return _numbered(folder, _PATH_FILE)


def _read_paths(path: Path) -> list[np.ndarray]:
    """A PalletPositionPathsT.mat -> 3 arrays (frames, 761), rows path-major (rows
    0..9 are path 1: consecutive rows of a path are similar scans)."""
    a = read_mat(path, "ScanRanges", "x", "y")
    r, x, y = (np.asarray(a[k], np.float64) for k in ("ScanRanges", "x", "y"))
    if r.ndim != 2 or r.shape[1] != BEAMS or r.shape[0] == 0 or r.shape[0] % PATHS_PER_FILE:
        raise DatasetError(f"{path}: variable 'ScanRanges' has shape {r.shape}, expected "
                           f"({PATHS_PER_FILE} paths x frames, {BEAMS})")
    if x.shape != r.shape or y.shape != r.shape:
        raise DatasetError(f"{path}: variables 'x', 'y' have shapes {x.shape}, {y.shape}; 'ScanRanges' has {r.shape}")
    if not np.any(r > RANGE_MIN):   # NaN compares false: all-NaN ran as frames without a point
        raise DatasetError(f"{path}: variable 'ScanRanges' has no valid return (all NaN or <= {RANGE_MIN} m)")
    # the stored x, y must agree with the beam angles we assume (-95..95 deg, 0.25 deg)
    ok = r > RANGE_MIN
    angles = ANGLE_MIN + ANGLE_INCREMENT * np.arange(BEAMS)
    err = np.abs(wrap_angle(np.arctan2(y, x) - angles[None, :]))[ok]
    if err.size and float(err.max()) > np.deg2rad(0.01):
        bad = int(np.nonzero(ok.ravel())[0][np.argmax(err)])
        raise DatasetError(f"{path}: row {bad // BEAMS + 1}, beam {bad % BEAMS}: x, y are at "
                           f"{np.degrees(err.max()):.3f} deg from -95 + 0.25 * beam deg")
    frames = r.shape[0] // PATHS_PER_FILE
    return [r[i * frames:(i + 1) * frames] for i in range(PATHS_PER_FILE)]


def _label_rows(path: Path, name: str, optional: bool = False) -> np.ndarray | None:
    """An (N, 4) label variable, row i = Class1 column i."""
    if optional and name not in _read_mat(*_file_key(path)):
        return None
    a = read_mat(path, name)[name]
    if a.dtype == object:  # a MATLAB cell array of 1x4 rows
        try:
            a = np.stack([np.asarray(c, np.float64).reshape(-1) for c in a.reshape(-1)])
        except ValueError:
            raise DatasetError(f"{path}: variable '{name}' is a cell array whose cells are not 4 numbers each") from None
    a = np.asarray(a, np.float64)
    if a.ndim != 2 or a.shape[1] != 4:
        raise DatasetError(f"{path}: variable '{name}' has shape {a.shape}, expected (N, 4)")
    return a


def _row(a: np.ndarray, i: int) -> list[float]:
    return [round(float(v), 6) for v in a[i]]


def _describe_grid(g: Grid) -> dict:
    name = "PDT_GRID" if g == PDT_GRID else "PDT_README_GRID" if g == PDT_README_GRID else "custom"
    return {"grid": name,
            "row_1based": f"{g.r0 + 1:.3f} - {g.rx:.3f} * x",
            "col_1based": f"{g.c0 + 1:.3f} + {g.cy:.3f} * y",
            "metres_per_pixel": [round(v, 5) for v in g.metres_per_pixel]}
