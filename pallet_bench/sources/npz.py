"""`npz:PATH`: the project's sequence format (docs/interfaces.md), one file or a folder.

Reading validates strictly and names the file, the array and what is wrong. Writing is
deterministic (fixed zip timestamps, sorted arrays: the same data gives the same bytes)
and atomic (a temporary name, then a rename), so a crash never leaves a half file.
"""
from __future__ import annotations

import difflib
import io
import logging
import os
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import DatasetError
from ..scan import GroundTruth, Scan, ScanSequence
from .base import Source, span_problem

log = logging.getLogger(__name__)

REQUIRED = ("ranges", "angle_min", "angle_increment", "stamps")
OPTIONAL = ("range_min", "range_max", "intensities", "odom", "gt_sensor_pose", "gt_pallets",
            "gt_visible", "gt_partly_visible", "gt_pallet_count", "flags")


def sequence_to_arrays(seq: ScanSequence) -> dict[str, np.ndarray]:
    """The arrays of the .npz format for one sequence (all scans share one geometry)."""
    if not seq.scans:
        raise DatasetError(f"{seq.name}: an empty sequence cannot be written")
    first = seq.scans[0]
    for i, s in enumerate(seq.scans):
        if s.beams != first.beams or s.angle_min != first.angle_min or s.angle_increment != first.angle_increment:
            raise DatasetError(f"{seq.name}: frame {i} has another scan geometry than frame 0")
    a: dict[str, np.ndarray] = {
        "ranges": np.stack([s.ranges for s in seq.scans]).astype(np.float32),
        "angle_min": np.float64(first.angle_min),
        "angle_increment": np.float64(first.angle_increment),
        "stamps": np.array([s.stamp for s in seq.scans], np.float64),
        "range_min": np.float64(first.range_min),
    }
    if np.isfinite(first.range_max):
        a["range_max"] = np.float64(first.range_max)
    if all(s.intensities is not None for s in seq.scans):
        a["intensities"] = np.stack([s.intensities for s in seq.scans]).astype(np.float32)
    if all(s.flags is not None for s in seq.scans):
        a["flags"] = np.stack([s.flags for s in seq.scans]).astype(np.uint8)
    if seq.has_odometry:
        a["odom"] = np.stack([s.odom for s in seq.scans]).astype(np.float64)
    t = seq.truth
    if t.pallets is not None:
        a["gt_pallets"] = np.asarray(t.pallets, np.float64).reshape(-1, 3)
    elif t.pallet_count is not None:
        a["gt_pallet_count"] = np.int64(t.pallet_count)
    if t.sensor_poses is not None:
        a["gt_sensor_pose"] = np.asarray(t.sensor_poses, np.float64)
    if t.visible is not None:
        a["gt_visible"] = np.asarray(t.visible, bool)
    if t.partly_visible is not None and t.visible is not None:
        a["gt_partly_visible"] = np.asarray(t.partly_visible, bool)
    return a


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Write arrays as an uncompressed .npz with fixed timestamps, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(fd, 0o666 & ~_umask())   # mkstemp's 0600 would hide a written dataset from other users
        with os.fdopen(fd, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_STORED) as zf:
            for name in sorted(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asarray(arrays[name]), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_sequence(path: str | os.PathLike, seq: ScanSequence) -> Path:
    return write_npz(path, sequence_to_arrays(seq))


def _fail(path: Path, what: str) -> DatasetError:
    return DatasetError(f"{path}: {what}")


def _check(path: Path, name: str, arr: np.ndarray, dtype_kind: str, shape: tuple) -> np.ndarray:
    if arr.dtype.kind not in dtype_kind:
        want = {"f": "float", "u": "unsigned integer", "b": "bool", "iu": "integer"}.get(dtype_kind, dtype_kind)
        raise _fail(path, f"array '{name}' has dtype {arr.dtype}, expected {want}")
    if len(shape) != arr.ndim or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise _fail(path, f"array '{name}' has shape {arr.shape}, expected {want}")
    return arr


def _unreadable(path: Path, exc: Exception) -> DatasetError:
    """Damaged bytes surface from zipfile, zlib and NumPy's header parser as many types
    (BadZipFile, EOFError, zlib.error, tokenize.TokenError, NotImplementedError for a
    garbled zip version, ValueError, ...); each means the same to a user."""
    kind = "zlib.error" if isinstance(exc, zlib.error) else type(exc).__name__
    return _fail(path, f"not a readable .npz file ({kind}: {exc})")


def read_sequence(path: str | os.PathLike) -> ScanSequence:
    """One .npz file -> ScanSequence, with strict validation."""
    path = Path(path)
    try:
        loaded = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise _fail(path, "no such file") from None
    except Exception as exc:   # noqa: BLE001 - see _unreadable
        raise _unreadable(path, exc) from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):   # a single .npy array under an .npz name
        raise _fail(path, "not a readable .npz file (a single .npy array, not an archive of named arrays)")
    try:
        with loaded as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:   # noqa: BLE001 - see _unreadable
        raise _unreadable(path, exc) from None
    for name in REQUIRED:
        if name not in arrays:
            raise _fail(path, f"missing array '{name}'")
    unknown = sorted(set(arrays) - set(REQUIRED) - set(OPTIONAL))
    # a near miss of a format name is a typo that would silently change the meaning (no
    # `gt_pallets` means "truth unknown"): refused; anything else is the user's own data
    known = list(REQUIRED) + list(OPTIONAL)
    for name in unknown:
        near = difflib.get_close_matches(name, known, n=1, cutoff=0.8)
        if near:
            raise _fail(path, f"unknown array '{name}' (did you mean '{near[0]}'?)")
    if unknown:
        log.warning("%s: array(s) %s are not part of the format: ignored", path, ", ".join(unknown))
    ranges = _check(path, "ranges", arrays["ranges"], "f", (None, None))
    T, N = ranges.shape
    if T == 0 or N == 0:
        raise _fail(path, f"array 'ranges' has shape {ranges.shape}: no frames or no beams")
    amin = float(_check(path, "angle_min", arrays["angle_min"], "f", ()))
    ainc = float(_check(path, "angle_increment", arrays["angle_increment"], "f", ()))
    if not np.isfinite(amin) or not np.isfinite(ainc) or ainc == 0:
        raise _fail(path, f"angle_min={amin}, angle_increment={ainc}: not a valid scan geometry")
    if problem := span_problem(ainc, N):
        raise _fail(path, problem)
    stamps = _check(path, "stamps", arrays["stamps"], "f", (T,))
    if not np.all(np.isfinite(stamps)):
        raise _fail(path, "array 'stamps' has non-finite values")
    bad = np.nonzero(np.diff(stamps) <= 0)[0]
    if bad.size:
        raise _fail(path, f"array 'stamps' is not strictly increasing at frame {int(bad[0]) + 1}")
    rmin = float(_check(path, "range_min", arrays["range_min"], "f", ())) if "range_min" in arrays else 0.0
    rmax = float(_check(path, "range_max", arrays["range_max"], "f", ())) if "range_max" in arrays else float("inf")
    if not (np.isfinite(rmin) and rmin >= 0 and rmax > rmin):   # NaN fails every comparison
        raise _fail(path, f"range_min={rmin}, range_max={rmax}: expected 0 <= range_min < range_max")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(ranges) & (ranges > max(rmin, 0.0)) & (ranges < rmax)
    if not np.any(valid):
        bounds = "" if (rmin, rmax) == (0.0, float("inf")) else f" or outside range_min={rmin}, range_max={rmax}"
        raise _fail(path, f"array 'ranges' has no valid return in any frame (all NaN, inf or <= 0{bounds})")
    inten = _check(path, "intensities", arrays["intensities"], "f", (T, N)) if "intensities" in arrays else None
    flags = _check(path, "flags", arrays["flags"], "u", (T, N)) if "flags" in arrays else None
    odom = _check(path, "odom", arrays["odom"], "f", (T, 3)) if "odom" in arrays else None
    if odom is not None and not np.all(np.isfinite(odom)):
        raise _fail(path, "array 'odom' has non-finite values")
    truth = GroundTruth()
    if "gt_pallets" in arrays:
        truth.pallets = _check(path, "gt_pallets", arrays["gt_pallets"], "f", (None, 3)).astype(np.float64)
        if not np.all(np.isfinite(truth.pallets)):   # else every frame counts a pallet nothing can match
            raise _fail(path, "array 'gt_pallets' has non-finite values")
        truth.pallet_count = int(truth.pallets.shape[0])
    elif "gt_pallet_count" in arrays:
        truth.pallet_count = int(_check(path, "gt_pallet_count", arrays["gt_pallet_count"], "iu", ()))
        if truth.pallet_count < 0:
            raise _fail(path, f"gt_pallet_count={truth.pallet_count}: expected >= 0")
    if "gt_sensor_pose" in arrays:
        truth.sensor_poses = _check(path, "gt_sensor_pose", arrays["gt_sensor_pose"], "f", (T, 3)).astype(np.float64)
        if not np.all(np.isfinite(truth.sensor_poses)):
            raise _fail(path, "array 'gt_sensor_pose' has non-finite values")
    if "gt_visible" in arrays:
        if truth.pallets is None:
            raise _fail(path, "array 'gt_visible' without 'gt_pallets'")
        truth.visible = _check(path, "gt_visible", arrays["gt_visible"], "b", (T, truth.pallets.shape[0]))
    elif truth.pallets is not None and truth.pallets.shape[0]:
        truth.visible = np.ones((T, truth.pallets.shape[0]), bool)
    if "gt_partly_visible" in arrays:
        if truth.pallets is None or "gt_visible" not in arrays:
            raise _fail(path, "array 'gt_partly_visible' without 'gt_pallets' and 'gt_visible'")
        truth.partly_visible = _check(path, "gt_partly_visible", arrays["gt_partly_visible"], "b",
                                      (T, truth.pallets.shape[0]))
    scans = [Scan.create(ranges[t], amin, ainc, float(stamps[t]), range_min=rmin, range_max=rmax,
                         intensities=None if inten is None else inten[t],
                         flags=None if flags is None else flags[t],
                         odom=None if odom is None else odom[t]) for t in range(T)]
    return ScanSequence(path.stem, scans, truth, {"file": str(path)})


class NpzSource(Source):
    kind = "npz"

    def __init__(self, spec: str, arg: str, seed: int = 0, **options):
        super().__init__(spec, arg, seed)
        self.path = Path(arg)
        if self.path.is_dir():
            self.files = sorted(f for f in self.path.glob("*.npz") if f.is_file())
            if not self.files:
                raise DatasetError(f"{self.path}: folder has no .npz file")
        elif self.path.exists():
            self.files = [self.path]
        else:
            raise DatasetError(f"{self.path}: no such file or folder")

    def sequences(self) -> Iterator[ScanSequence]:
        for f in self.files:
            yield read_sequence(f)
