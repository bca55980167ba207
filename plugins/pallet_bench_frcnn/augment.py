"""Training augmentation. Geometric changes are made to the points and face poses
before rendering (exact boxes, physically possible scans: mirror, small rotation about
the sensor, small shift, point dropout, range noise); the paper's +-90 deg rotations
are made to the bitmap and its boxes (not physical, but what Mohamed et al. trained on)."""
from __future__ import annotations

import numpy as np

from pallet_bench.pallet import wrap_angle
from pallet_bench.raster import Grid

from .anchors import face_box


def augment_points(points: np.ndarray, faces: np.ndarray, rng: np.random.Generator):
    p, f = points.copy(), faces.copy()
    if rng.random() < 0.5:                          # mirror left/right
        p[:, 1] *= -1
        f[:, 1] *= -1
        f[:, 2] = -f[:, 2]
    a = rng.uniform(-0.2, 0.2)                      # rotate about the sensor
    c, s = np.cos(a), np.sin(a)
    rot = np.array([[c, -s], [s, c]])
    p, f[:, :2] = p @ rot.T, f[:, :2] @ rot.T
    f[:, 2] = wrap_angle(f[:, 2] + a)
    shift = rng.uniform(-0.3, 0.3, 2)
    p, f[:, :2] = p + shift, f[:, :2] + shift
    if len(p):
        keep = rng.random(len(p)) > rng.uniform(0.0, 0.15)   # dropout
        p = p[keep]
        p = p + rng.normal(0.0, 0.005, p.shape)
    return p, f


def boxes_for(faces: np.ndarray, grid: Grid, margin_m: float) -> np.ndarray:
    """Boxes of the faces that lie mostly inside the image, clipped to it."""
    out = []
    for face in faces:
        b = face_box(grid, face, margin_m)
        cb = np.clip(b, 0, [grid.width - 1, grid.height - 1, grid.width - 1, grid.height - 1])
        area = (b[2] - b[0]) * (b[3] - b[1])
        if (cb[2] - cb[0]) * (cb[3] - cb[1]) > 0.6 * area:
            out.append(cb)
    return np.array(out, np.float32).reshape(-1, 4)


def rot90(img: np.ndarray, boxes: np.ndarray, k: int):
    """np.rot90 of a square image by k quarter turns (counter-clockwise) and its boxes."""
    n = img.shape[1]
    b = boxes.copy()
    for _ in range(k % 4):
        img = np.rot90(img)
        x0, y0, x1, y1 = b[:, 0].copy(), b[:, 1].copy(), b[:, 2].copy(), b[:, 3].copy()
        b = np.stack([y0, n - 1 - x1, y1, n - 1 - x0], axis=1)
    return np.ascontiguousarray(img), b


def training_image(points, faces, grid: Grid, margin_m: float, rng: np.random.Generator | None,
                   rotate: bool = True):
    """(bitmap float32 (H, W), boxes (K, 4)) of one frame, augmented when rng is given."""
    if rng is not None:
        points, faces = augment_points(points, faces, rng)
    img = grid.render(points, value=1, dtype=np.float32)
    boxes = boxes_for(faces, grid, margin_m)
    if rng is not None and rotate and grid.height == grid.width and rng.random() < 0.3:
        img, boxes = rot90(img, boxes, int(rng.choice([1, 3])))
    return img, boxes
