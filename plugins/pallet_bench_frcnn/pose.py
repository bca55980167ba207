"""Face pose from the scan points inside a region: a robust line fit of the front-most
points (RANSAC, then total least squares on the inliers). The centre along the line
comes from the EUR block pattern (three blocks of 100/145/100 mm with 227.5 mm
openings) matched to the inliers, so a partly hidden end block does not drag it; the
yaw is the line's normal pointing to the sensor side (a pallet straight ahead, facing
the sensor, has yaw = pi). On PDT train this centre is 1.8 cm (median, along the face)
from the hand-labelled one, against 2.5 cm for the middle of the inliers' extent."""
from __future__ import annotations

import numpy as np

from pallet_bench.pallet import FACE_800
from pallet_bench.raster import Grid

INLIER_M = 0.02      # a block face is flat to ~1 cm; PDT ranges are in 1 cm steps
MIN_POINTS = 4
_BLOCKS = FACE_800.block_intervals()          # (3, 2) along the face, centred
_SHIFTS = np.arange(-0.2, 0.2001, 0.0025)      # candidate centre offsets along the line


def in_box(rc: np.ndarray, box, pad_px: float) -> np.ndarray:
    """(M,) bool: pixel positions rc (M, 2) [row, col] inside `box` [x0, y0, x1, y1] grown by pad_px."""
    x0, y0, x1, y1 = box
    return ((rc[:, 1] >= x0 - pad_px) & (rc[:, 1] <= x1 + pad_px)
            & (rc[:, 0] >= y0 - pad_px) & (rc[:, 0] <= y1 + pad_px))


def points_in_box(points: np.ndarray, grid: Grid, box, pad_px: float = 2.0) -> np.ndarray:
    """The scan points (M, 2) whose pixel falls inside `box` [x0, y0, x1, y1] (+ pad)."""
    if len(points) == 0:
        return points
    return points[in_box(grid.to_pixel(points), box, pad_px)]


def _line_through(p: np.ndarray, q: np.ndarray):
    d = q - p
    n = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return n, np.einsum("...i,...i->...", n, p)


def fit_face(points: np.ndarray, max_pairs: int = 256) -> tuple[float, float, float] | None:
    """(x, y, yaw) of the front-most line through `points` (M, 2), or None."""
    m = len(points)
    if m < MIN_POINTS:
        return None
    i, j = np.triu_indices(m, 1)
    if i.size > max_pairs:  # deterministic subsample: same input, same answer
        pick = np.random.default_rng(m).choice(i.size, max_pairs, replace=False)
        i, j = i[pick], j[pick]
    far = np.linalg.norm(points[i] - points[j], axis=1) > 0.08
    if not far.any():
        return None
    i, j = i[far], j[far]
    n, c = _line_through(points[i], points[j])                # (K, 2), (K,)
    dist = np.abs(points @ n.T - c)                           # (M, K)
    count = (dist < INLIER_M).sum(0)
    # Most inliers wins; among ties the line nearest the sensor (the front face).
    good = count == count.max()
    k = np.flatnonzero(good)[np.argmin(np.abs(c[good]))]
    inl = points[dist[:, k] < INLIER_M]
    for _ in range(2):  # total least squares, then re-select inliers
        centre = inl.mean(0)
        _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
        d = vt[0]
        nrm = np.array([-d[1], d[0]])
        sel = np.abs((points - centre) @ nrm) < INLIER_M
        if sel.sum() < MIN_POINTS:
            break
        inl = points[sel]
    centre = inl.mean(0)
    _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
    d = vt[0]
    t = (inl - centre) @ d
    mid = centre + d * block_centre(t)
    nrm = np.array([-d[1], d[0]])
    if nrm @ (-mid) < 0:  # point towards the sensor
        nrm = -nrm
    return float(mid[0]), float(mid[1]), float(np.arctan2(nrm[1], nrm[0]))


def block_centre(t: np.ndarray) -> float:
    """The face centre along the line, from positions `t` (M,) of the face points: the
    shift that puts most points on blocks and fewest in openings, refined by the middle
    of each block seen whole; the middle of the extent when no block is seen whole."""
    rel = t[None, :] - _SHIFTS[:, None]
    on = np.zeros(rel.shape, bool)
    for a, b in _BLOCKS:
        on |= (rel >= a - 0.01) & (rel <= b + 0.01)
    score = on.sum(1) - 2 * (~on & (np.abs(rel) < 0.45)).sum(1)
    c0 = float(_SHIFTS[score == score.max()].mean())
    centres, widths = _BLOCKS.mean(1), _BLOCKS[:, 1] - _BLOCKS[:, 0]
    r = t - c0
    k = np.argmin(np.abs(r[:, None] - centres[None, :]), axis=1)
    ok = np.abs(r - centres[k]) <= widths[k] / 2 + 0.01
    est = []
    for b in range(len(centres)):
        tb = t[ok & (k == b)]
        if tb.size >= 2 and tb.max() - tb.min() > 0.6 * widths[b]:
            est.append((tb.min() + tb.max()) / 2 - centres[b])
    if est:
        return float(np.mean(est))
    return float((t.min() + t.max()) / 2)
