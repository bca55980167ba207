"""Synthetic scans for the frcnn tests: a small exact ray cast of a EUR pallet's nine
blocks (pallet.block_rectangles) by a S3000-like scanner, and random clutter."""
from __future__ import annotations

import numpy as np

from pallet_bench.pallet import block_rectangles, pallet_body_frame, transform_points
from pallet_bench.scan import Scan

ANGLE_MIN, ANGLE_INC, BEAMS = np.radians(-95.0), np.radians(0.25), 761


def pallet_segments(face_pose) -> np.ndarray:
    """(36, 4) block edges [x0, y0, x1, y1] in the sensor frame."""
    body = pallet_body_frame(np.asarray(face_pose, float))
    segs = []
    for x0, y0, x1, y1 in block_rectangles():
        c = transform_points(body, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
        segs += [np.r_[c[i], c[(i + 1) % 4]] for i in range(4)]
    return np.array(segs)


def cast(segments: np.ndarray, range_max: float = 8.0) -> np.ndarray:
    a = ANGLE_MIN + ANGLE_INC * np.arange(BEAMS)
    d = np.stack([np.cos(a), np.sin(a)], 1)
    p, e = segments[:, :2], segments[:, 2:] - segments[:, :2]
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p[None, :, 0] * e[None, :, 1] - p[None, :, 1] * e[None, :, 0]) / den
        u = (p[None, :, 0] * d[:, None, 1] - p[None, :, 1] * d[:, None, 0]) / den
    t = np.where((np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1), t, np.inf)
    r = t.min(1)
    return np.where(r < range_max, r, np.nan)


def wall(y: float, x0: float, x1: float) -> np.ndarray:
    return np.array([[x0, y, x1, y]])


def pallet_scan(face_pose, clutter: bool = True) -> Scan:
    segs = [pallet_segments(face_pose)]
    if clutter:
        segs.append(wall(-2.6, 0.5, 6.0))
        segs.append(np.array([[4.5, -2.0, 4.5, 2.5]]))
    return Scan.create(cast(np.concatenate(segs)), ANGLE_MIN, ANGLE_INC)


def empty_scan() -> Scan:
    return Scan.create(cast(np.concatenate([wall(-2.6, 0.5, 6.0), wall(2.4, 0.5, 6.0)])), ANGLE_MIN, ANGLE_INC)


def pdt_subset(tmp_path, pdt_dir, files=("Class1/Scan1.txt", "Class1/Scan21.txt", "Class2/Scan1.txt")):
    """A PDT folder of symlinks to a few shared files and the label files
    (`pdt_files.pdt_subset`). The defaults: one Class1 file in the training part of #train,
    one in the retrain validation fold (Scan21, block 2), one Class2 file."""
    from pdt_files import LABEL_FILES
    from pdt_files import pdt_subset as symlinked

    return symlinked(tmp_path, pdt_dir, (*files, *LABEL_FILES))
