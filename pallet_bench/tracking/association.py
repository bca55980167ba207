"""Per-frame data association: non-maximum suppression of point detections, then a
gated Hungarian assignment of detections to tracks.

"Overlap" of two point detections: each detection stands for a pallet face, whose
footprint we take as a disc of the face's width (0.8 m, the EUR 800 face) centred on
the face centre. The overlap of two detections is the intersection-over-union of their
discs, a function of the distance between the centres only; with a 0.8 m disc the
paper's overlap 0.3 suppresses a detection within 0.35 m of a better one. A disc rather
than the detector's bitmap box, so that every detector (with or without boxes, with or
without yaw) is suppressed by the same rule.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment

from .kalman import count_nonzero


def disc_iou(distance, diameter: float):
    """IoU of two discs of the same diameter whose centres are `distance` apart."""
    r = diameter / 2.0
    d = np.minimum(np.abs(np.asarray(distance, float)), 2 * r)
    inter = 2 * r * r * np.arccos(d / (2 * r)) - 0.5 * d * np.sqrt(np.maximum(4 * r * r - d * d, 0.0))
    return inter / (2 * np.pi * r * r - inter)


def nms_radius(overlap: float, diameter: float) -> float:
    """The centre distance below which two footprints overlap by more than `overlap`."""
    lo, hi = 0.0, diameter
    for _ in range(60):  # IoU falls monotonically with distance: bisection
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if disc_iou(mid, diameter) > overlap else (lo, mid)
    return 0.5 * (lo + hi)


def nms(xy: np.ndarray, scores: np.ndarray, radius: float) -> np.ndarray:
    """Greedy non-maximum suppression: indices of the detections kept, best score first
    (ties: input order). A detection is suppressed when it lies closer than `radius` to a
    kept, better one (i.e. its footprint overlaps by more than the overlap threshold)."""
    keep = nms_rows(np.ascontiguousarray(xy.T), scores, radius)
    return np.arange(xy.shape[0]) if keep is None else keep


def nms_rows(xy: np.ndarray, scores: np.ndarray, radius: float) -> np.ndarray | None:
    """`nms` of the points xy (2+, m) (rows x, y, ...), or None when it keeps them all
    (the usual frame; what the tracker calls)."""
    m = xy.shape[1]
    if m <= 1:
        return None
    d = xy[:2, :, None] - xy[:2, None, :]   # dx, dy of every pair in one call
    d *= d
    close = d[0] + d[1] < radius * radius
    if count_nonzero(close) == m:  # the usual case: nothing overlaps (only the diagonal)
        return None
    order = np.argsort(-scores, kind="stable")
    close = close[order][:, order]
    alive = np.ones(m, bool)
    keep = []
    for i in range(m):
        if alive[i]:
            keep.append(order[i])
            alive &= ~close[i]
    return np.array(keep, np.intp)


def spread_apart(v: np.ndarray, radius: float) -> bool:
    """True when the values v (m,) (one coordinate of m points) are pairwise at least
    `radius` apart, so that no two of the points are closer than `radius` and `nms_rows`
    would keep them all: the usual frame's check without its m x m distances. Exact, not a
    heuristic: a sorted gap >= radius makes every difference in that coordinate >= radius
    (rounding is monotone), hence its square and the squared distance >= radius^2. False
    (run `nms_rows`) when some gap is smaller, or is NaN (a NaN value, which also leaves the
    sort's order undefined, always has a NaN gap).

    In Python floats: at ~20 values a sort and a loop cost less than half the five NumPy
    calls of the same test (the same doubles, the same IEEE subtraction)."""
    return spread_apart_values(v.tolist(), radius)


def spread_apart_values(u: list, radius: float) -> bool:
    """`spread_apart` of the values u (a list of floats; sorted in place)."""
    if radius <= 0:
        return False
    if not u:
        return True             # no two points at all (as before the Python-float loop)
    u.sort()
    prev = u[0]
    for x in u[1:]:
        if not x - prev >= radius:
            return False
        prev = x
    return True


def nms_values(xs: list, ys: list, scores: list, radius: float) -> list | None:
    """`nms_rows` of the points (xs[j], ys[j]) in Python floats (the tracker's path for a
    few detections): the indices kept, best score first, or None when it keeps them all.
    The same float operations as `nms_rows` (dx^2 + dy^2 < radius^2 per pair); scores
    must not be NaN (the order of a sort with NaN keys differs from np.argsort's)."""
    m = len(xs)
    if m <= 1:
        return None
    r2 = radius * radius
    close = [[(xi - xj) * (xi - xj) + (yi - yj) * (yi - yj) < r2 for xj, yj in zip(xs, ys)]
             for xi, yi in zip(xs, ys)]
    if sum(map(sum, close)) == m:   # only the diagonal
        return None
    order = sorted(range(m), key=lambda j: -scores[j])   # stable, as argsort(kind="stable")
    alive = [True] * m
    keep = []
    for i in order:
        if alive[i]:
            keep.append(i)
            row = close[i]
            alive = [a and not row[j] for j, a in enumerate(alive)]
    return keep


@lru_cache(maxsize=64)
def _grid(n: int, m: int) -> tuple[np.ndarray, np.ndarray, list, frozenset]:
    """Of an (n, m) gate: k * m for k < n, the flat index of row k's start; arange(n), the
    rows `assign` returns for a one-to-one gate, as an array and a list; and the set of
    column indices 0..m-1. The arrays are read-only (cached)."""
    offsets, rows = np.arange(0, n * m, m), np.arange(n)
    offsets.setflags(write=False)
    rows.setflags(write=False)
    return offsets, rows, rows.tolist(), frozenset(range(m))


def assign(cost: np.ndarray, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost one-to-one assignment of rows (tracks) to columns (detections)
    among the `allowed` pairs (the gate). Returns matched (rows, cols), rows ascending
    (rows may be a read-only array; cols is rows itself when row k takes column k for
    every row, so that a caller can skip reordering the columns)."""
    if cost.size == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    n, m = allowed.shape
    # the usual frame: one allowed pair per row and per column. The flat indices (a 1-D
    # nonzero: a third of the cost of the 2-D one) give it away: with n of them, sorted,
    # the k-th lies in row k exactly when its offset from k * m is a column index, and no
    # column is taken twice when the n offsets are distinct (one set and a subset test:
    # half the cost of min, max and a set)
    flat = allowed.reshape(-1).nonzero()[0]
    if flat.size == n:
        offsets, rows, rows_list, columns = _grid(n, m)
        cols = flat - offsets
        cl = cols.tolist()
        taken = set(cl)
        if len(taken) == n and taken <= columns:
            return (rows, rows) if cl == rows_list else (rows, cols)
    rows, cols = allowed.nonzero()
    rl, cl = rows.tolist(), cols.tolist()
    if len(set(rl)) == len(rl) and len(set(cl)) == len(cl):
        # no row and no column with two allowed pairs: no track competes for a detection
        # and vice versa, the gate alone decides (sets of ~20 ints cost less than counts
        # along both axes)
        return rows, cols
    # larger than any sum of allowed costs: the solver first maximises the number of
    # allowed pairs, then minimises their cost
    big = 1.0 + 2.0 * min(cost.shape) * float(np.max(np.abs(cost[allowed])))
    c = np.where(allowed, cost, big)
    rows, cols = linear_sum_assignment(c)
    ok = allowed[rows, cols]
    return rows[ok], cols[ok]
