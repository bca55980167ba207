"""Clustering and line-segment utilities on one scan, for any detector.

Everything works on the beam-ordered Cartesian points of a `Scan` (`Scan.xy()`, NaN rows
for no return), so beam order (counter-clockwise, guaranteed by `Scan.create`) is the
order of points along each cluster and segment.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from .pallet import FaceModel


def keep_apart(order: list[int], x: list[float], y: list[float], min_dist2: float,
               eligible: list[bool] | None = None) -> list[int]:
    """Greedy suppression of a detector's few faces, in plain Python (numpy's per-call cost
    on N x N arrays is more than the work): the indices of `order` (best first) that lie at
    least sqrt(`min_dist2`) from every one kept before them; `eligible[i]` False: never kept."""
    kept: list[int] = []
    for i in order:
        if (eligible is None or eligible[i]) and all(
                (x[k] - x[i]) * (x[k] - x[i]) + (y[k] - y[i]) * (y[k] - y[i]) >= min_dist2 for k in kept):
            kept.append(i)
    return kept


SIN_10_DEG = float(np.sin(np.radians(10)))   # faces within 10 deg count as parallel


def merge_rows_behind(score: list[float], x: list[float], y: list[float], dx: list[float], dy: list[float],
                      nx: list[float], ny: list[float], alive: list[bool], nearest_first: list[int]) -> None:
    """Seen obliquely, a pallet's middle and back rows of blocks show the face's pattern one
    and two row depths (0.53 m, 1.06 m) further from the sensor: they are the same pallet.
    For a detector's few faces as plain lists (centres x, y; directions dx, dy along them;
    normals nx, ny turned to the sensor), visited in `nearest_first` order: every live face
    parallel to a live face i (within 10 deg), 0.35-1.25 m behind it and within 0.2 m of its
    centre along it is merged into i, which keeps the better score. Updates `score` and
    `alive` in place."""
    N = len(score)

    def behind(i: int, j: int) -> bool:
        ex, ey = x[j] - x[i], y[j] - y[i]
        depth = -(ex * nx[i] + ey * ny[i])
        return (abs(dx[j] * dy[i] - dy[j] * dx[i]) < SIN_10_DEG and 0.35 < depth < 1.25
                and abs(ex * dx[i] + ey * dy[i]) < 0.2)

    for i in nearest_first:
        if alive[i]:
            inner = [j for j in range(N) if j != i and alive[j] and behind(i, j)]
            if inner:
                score[i] = max(score[i], max(score[j] for j in inner))
                for j in inner:
                    alive[j] = False


def suppress_faces(score: np.ndarray, c: np.ndarray, d: np.ndarray,
                   nms_radius: float) -> list[tuple[float, float, float, float]]:
    """One detection per face, for a classical detector's few faces (scores (N,), centres
    (N, 2), unit directions (N, 2) along them; a NaN score is never kept): rows of blocks
    behind a face merge into it (`merge_rows_behind`), then faces closer than `nms_radius`
    keep the best score (`keep_apart`). Returns (score, x, y, yaw) of the kept faces, best
    first; yaw is the face normal turned to the sensor. N is a handful: plain Python floats,
    pairs judged only when the loops ask, cost less than numpy's calls on N x N arrays."""
    s = score.tolist()
    x, y, dx, dy = c[:, 0].tolist(), c[:, 1].tolist(), d[:, 0].tolist(), d[:, 1].tolist()
    nx, ny = [-v for v in dy], list(dx)                   # the face normal (-dy, dx) ...
    for i in range(len(s)):                               # ... turned towards the sensor
        if nx[i] * x[i] + ny[i] * y[i] > 0:
            nx[i], ny[i] = -nx[i], -ny[i]
    alive = [math.isfinite(v) for v in s]
    merge_rows_behind(s, x, y, dx, dy, nx, ny, alive, np.hypot(c[:, 0], c[:, 1]).argsort(kind="stable").tolist())
    order = sorted(range(len(s)), key=lambda i: -s[i])     # stable: ties keep their order
    kept = keep_apart(order, x, y, nms_radius ** 2, alive)
    yaw = np.arctan2(ny, nx).tolist()
    return [(s[i], x[i], y[i], yaw[i]) for i in kept]


def point_ranges(xy: np.ndarray) -> np.ndarray:
    """Each point's distance (N,) from the sensor (NaN rows: NaN), as `breakpoint_array`
    and `nearest_index` compute it: a caller that needs both passes it to each (`r=`), and
    it is computed once. (np.hypot of contiguous columns: on the strided columns of the
    (N, 2) array it takes twice as long, and it is the slowest ufunc of the clustering.)"""
    return np.hypot(xy[:, 0].copy(), xy[:, 1].copy())


def breakpoints(xy: np.ndarray, angle_increment: float, jump_min: float = 0.05,
                jump_ratio: float = 3.0, *, r: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Split the beams into clusters of consecutive valid returns: a new cluster starts
    after a no-return beam or where two neighbouring points lie further apart than
    ``max(jump_min, jump_ratio * r * angle_increment)`` (the adaptive breakpoint rule:
    the allowed gap grows with range, so a distant wall is not cut into pieces).

    Returns half-open beam-index ranges ``[(start, stop), ...]``, each a cluster. `r`:
    `point_ranges(xy)`, where the caller has it."""
    starts, stops = _cluster_bounds(xy, angle_increment, jump_min, jump_ratio, r)
    return list(zip(starts.tolist(), stops.tolist()))


def breakpoint_array(xy: np.ndarray, angle_increment: float, jump_min: float = 0.05,
                     jump_ratio: float = 3.0, *, r: np.ndarray | None = None) -> np.ndarray:
    """`breakpoints` as a (K, 2) integer array of [start, stop) rows (what
    `summarize_clusters` takes without converting a list)."""
    return _columns(*_cluster_bounds(xy, angle_increment, jump_min, jump_ratio, r))


def _columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.stack([a, b], axis=1) for two (K,) arrays of one dtype, without np.stack's Python
    layer (a few microseconds, called a few times a scan)."""
    out = np.empty((len(a), 2), a.dtype)
    out[:, 0] = a
    out[:, 1] = b
    return out


def _cluster_bounds(xy: np.ndarray, angle_increment: float, jump_min: float,
                    jump_ratio: float, r: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """`breakpoints`' cluster starts and stops, as two index arrays."""
    if xy.shape[0] == 0:
        none = np.zeros(0, np.intp)
        return none, none
    x, y = xy[:, 0], xy[:, 1]
    valid = np.isfinite(x)
    if r is None:
        r = point_ranges(xy)
    step = np.hypot(x[1:] - x[:-1], y[1:] - y[:-1])
    allowed = np.maximum(jump_min, jump_ratio * np.fmin(r[:-1], r[1:]) * angle_increment)
    # a link to or from a no-return beam has a NaN step, and NaN compares False: such a
    # link is broken without testing `valid` on both sides (no valid beam at all: no clusters)
    broken = ~(step <= allowed)
    # cluster starts: a valid beam whose link to the previous beam is broken
    start = valid.copy()
    start[1:] &= broken
    valid[:-1] &= broken                                    # now the cluster stops
    return start.nonzero()[0], valid.nonzero()[0] + 1       # (np.flatnonzero's Python layer costs more)


@dataclass(frozen=True)
class Segment:
    """A straight run of points: beams ``[start, stop)``, the fitted line (a point on it
    and a unit direction, pointing from the first to the last beam) and the projections
    of its extreme points onto the line."""

    start: int
    stop: int
    point: np.ndarray      # (2,) centroid
    direction: np.ndarray  # (2,) unit
    t0: float              # along-line coordinate of the first point, relative to `point`
    t1: float              # ... of the last point
    rms: float             # perpendicular residual, metres

    @property
    def length(self) -> float:
        return self.t1 - self.t0

    @property
    def midpoint(self) -> np.ndarray:
        return self.point + 0.5 * (self.t0 + self.t1) * self.direction

    @property
    def ends(self) -> np.ndarray:
        return np.stack([self.point + self.t0 * self.direction, self.point + self.t1 * self.direction])


def fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Total-least-squares line through (M, 2) points: centroid, unit direction, rms
    perpendicular residual. The direction is oriented from the first to the last point."""
    c = points.mean(axis=0)
    d = points - c
    cov = d.T @ d
    w, v = np.linalg.eigh(cov)
    u = v[:, 1]
    if (points[-1] - points[0]) @ u < 0:
        u = -u
    rms = float(np.sqrt(max(w[0], 0.0) / len(points)))
    return c, u, rms


def _segment(xy: np.ndarray, a: int, b: int) -> Segment:
    pts = xy[a:b]
    c, u, rms = fit_line(pts)
    t = (pts - c) @ u
    return Segment(a, b, c, u, float(t.min()), float(t.max()), rms)


def split_cluster(xy: np.ndarray, a: int, b: int, tol: float = 0.02, min_points: int = 3) -> list[tuple[int, int]]:
    """Iterative end-point fit ("split" of split-and-merge) of the points ``xy[a:b]``:
    split at the point furthest from the chord while it is further than `tol`. Returns
    beam ranges of the pieces; neighbouring pieces share their corner point. Pieces
    shorter than `min_points` are kept (a block seen edge-on): the caller filters."""
    out = []
    stack = [(a, b)]
    while stack:
        s, e = stack.pop()
        if e - s < 2 * min_points:
            out.append((s, e))
            continue
        p0, p1 = xy[s], xy[e - 1]
        chord = p1 - p0
        norm = np.hypot(chord[0], chord[1])
        if norm < 1e-9:
            out.append((s, e))
            continue
        rel = xy[s:e] - p0
        dist = np.abs(rel[:, 0] * chord[1] - rel[:, 1] * chord[0]) / norm
        k = int(np.argmax(dist[1:-1])) + 1
        if dist[k] <= tol:
            out.append((s, e))
            continue
        # the split point (a corner) ends one piece and starts the next
        stack.append((s + k, e))
        stack.append((s, s + k + 1))
    out.sort()
    return out


def extract_segments(xy: np.ndarray, angle_increment: float, *, jump_min: float = 0.05,
                     jump_ratio: float = 3.0, split_tol: float = 0.02, min_points: int = 3) -> list[Segment]:
    """Clusters by breakpoints, each split into straight pieces, each piece line-fitted.
    Pieces with fewer than `min_points` points are dropped."""
    segs = []
    for a, b in breakpoints(xy, angle_increment, jump_min, jump_ratio):
        if b - a < min_points:
            continue
        for s, e in split_cluster(xy, a, b, split_tol, min_points):
            if e - s >= min_points:
                segs.append(_segment(xy, s, e))
    return segs


@dataclass(frozen=True)
class Clusters:
    """Per-cluster summaries, all arrays of length K (one row per cluster)."""

    start: np.ndarray      # first beam index
    stop: np.ndarray       # one past the last beam index
    count: np.ndarray      # valid points
    centroid: np.ndarray   # (K, 2)
    first: np.ndarray      # (K, 2) the first point (beam order)
    last: np.ndarray       # (K, 2) the last point
    nearest: np.ndarray    # (K, 2) the point closest to the sensor (on a box's front: a corner or its face)

    @property
    def extent(self) -> np.ndarray:
        """Distance from the first to the last point."""
        return np.hypot(*(self.last - self.first).T)

    def __len__(self) -> int:
        return int(self.start.size)


def summarize_clusters(xy: np.ndarray, ranges: list[tuple[int, int]] | np.ndarray) -> Clusters:
    """Vectorised summaries of `breakpoints` clusters (every point of a cluster is valid),
    given as its list or as `breakpoint_array`'s (K, 2) array."""
    if len(ranges) == 0:
        z2 = np.zeros((0, 2))
        zi = np.zeros(0, int)
        return Clusters(zi, zi, zi, z2, z2, z2, z2)
    se = np.asarray(ranges)
    start, stop = se[:, 0], se[:, 1]
    # no-return points (outside every cluster) count 0 in the running sums
    filled = np.where(np.isfinite(xy), xy, 0.0)
    csum = np.zeros((len(xy) + 1, 2))
    filled.cumsum(axis=0, out=csum[1:])
    count = stop - start
    centroid = (csum[stop] - csum[start]) / count[:, None]
    return Clusters(start, stop, count, centroid, xy[start], xy[stop - 1], xy[nearest_index(xy, se)])


def nearest_index(xy: np.ndarray, se: np.ndarray, r: np.ndarray | None = None) -> np.ndarray:
    """The beam (K,) of each cluster's point nearest the sensor (`Clusters.nearest`; the
    first such beam on a tie), for clusters given as `breakpoint_array`'s non-empty (K, 2)
    [start, stop) rows (every point of a cluster valid). `r`: `point_ranges(xy)`, where
    the caller has it."""
    start, stop = se[:, 0], se[:, 1]
    # (no-return beams lie only in the gaps between clusters: their NaN ranges reach
    # neither a cluster's minimum nor the comparison below, where the gaps' level is NaN)
    if r is None:
        r = point_ranges(xy)
    # argmin per cluster, vectorised: the minimum range of each [start, stop) ...
    bounds = se.ravel()              # start0, stop0, start1, ...: clusters and the gaps between
    rmin = np.minimum.reduceat(r, bounds[:-1] if bounds[-1] == len(r) else bounds)[::2]
    # ... and the first beam of the cluster that attains it: every beam from the first
    # cluster's start to the last one's stop gets its cluster's minimum (NaN in the gaps)
    level = np.empty(2 * len(start) - 1)
    level[1::2] = np.nan
    level[::2] = rmin
    at_min = start[0] + (r[start[0]:stop[-1]] == level.repeat(bounds[1:] - bounds[:-1])).nonzero()[0]
    return at_min[at_min.searchsorted(start)]


def is_full_circle(scan) -> bool:
    """The scan's beams go all the way round (a 360 deg scanner): its first and last beams
    are neighbours, and a face may lie across the seam between them."""
    return scan.angle_increment * (scan.beams + 0.5) >= 2 * np.pi


def roll_seam(scan, clear_deg: float = 15.0):
    """A full-circle scan with its beams rolled so that the seam (between the last beam
    and the first) lies where the nearest return within +-`clear_deg` is farthest (no
    return counts as far): clusters break at the seam and faces across it or beside it
    cannot be judged whole, so it goes where nothing near stands. Any other scan as it is;
    the points are the same either way."""
    if not is_full_circle(scan) or scan.beams < 3:
        return scan
    from scipy.ndimage import minimum_filter1d

    inc, n = scan.angle_increment, scan.beams
    # a scan from -180 to +180 deg inclusive reads its first direction twice: rolled, the
    # repeat would sit mid-scan and turn every beam after it by one step; drop it
    if (n - 1) * inc >= 2 * np.pi - 0.5 * inc:
        n -= 1
    half = max(int(round(np.radians(clear_deg) / inc)), 1)
    r = np.where(np.isfinite(scan.ranges[:n]), scan.ranges[:n], np.inf)
    k = int(np.argmax(minimum_filter1d(r, 2 * half + 1, mode="wrap")))   # the seam goes before beam k

    def roll(a):
        return None if a is None else np.roll(a[:n], -k)
    angle_min = float(np.angle(np.exp(1j * (scan.angle_min + k * inc)))) if k else scan.angle_min
    return dataclasses.replace(scan, ranges=roll(scan.ranges), angle_min=angle_min,
                               intensities=roll(scan.intensities), flags=roll(scan.flags))


def beam_offsets(angles: np.ndarray, beams) -> np.ndarray:
    """Fractional beam index of each direction (`angles` in radians): (angle - angle_min) /
    inc, taken modulo a turn on a full-circle scan (`beams.full_circle`), where every
    direction has its beam."""
    a = angles - beams.angle_min
    if beams.full_circle:
        a %= 2 * np.pi
    return a / beams.inc


@dataclass(frozen=True)
class FaceBeams:
    """The beams that cross P hypothesised face lines, as a face check reads them (all (P, S)
    but the first three): the face normal `n` (P, 2) pointing towards the sensor, its
    offset `cn` (P,) (< 0), whether the face can be judged at all `possible` (P,), beam
    indices `idx`, `denom` (ray . normal; near 0 = grazing), the range at which each ray
    meets the line `r_line`, the position along the face `t` (0 = centre) and the measured
    range minus `r_line`, `dr` (< 0: the beam stops in front of the face); `along` (ray .
    face direction: a return at range r lies r * along from the sensor along the face)."""

    n: np.ndarray
    cn: np.ndarray
    possible: np.ndarray
    idx: np.ndarray
    denom: np.ndarray
    r_line: np.ndarray
    t: np.ndarray
    dr: np.ndarray
    along: np.ndarray | None = None


_NEG_X = np.array([-1.0, 1.0])          # (x, y) -> (-x, y): with a column swap, a quarter turn
_NEG_X.flags.writeable = False


@functools.lru_cache(maxsize=16)
def both_ends(half_width: float, ndim: int = 3) -> np.ndarray:
    """-half_width and +half_width as a read-only (2, 1, ..., 1) array of `ndim` dimensions:
    times the faces' directions, both ends of every face in one broadcast product (built
    once per width and shape)."""
    out = np.array([-half_width, half_width]).reshape((2,) + (1,) * (ndim - 1))
    out.flags.writeable = False
    return out


def face_beams(beams, c: np.ndarray, d: np.ndarray, half_width: float, samples: int) -> FaceBeams:
    """Sample at most `samples` beams, evenly, over each face's span (centre `c` (P, 2),
    unit direction `d` (P, 2), +-`half_width` along it): statistics need no more. `beams`
    has `ranges`, `cos`, `sin` (N,), `angle_min`, `inc`, `n`, `full_circle`. Vectorised over
    faces."""
    # per-face columns as (P, 1) views: numpy's per-call cost, not the arithmetic, is what
    # counts for a few dozen faces, so every product below is one broadcast call
    dx, dy, cx, cy = d[:, :1], d[:, 1:], c[:, :1], c[:, 1:]
    cn = dx * cy - dy * cx                              # (n . c) for n = (-dy, dx)
    flip = np.where(cn > 0, -1.0, 1.0)                  # the normal points towards the sensor
    n = d[:, ::-1] * (flip * _NEG_X)                    # (-dy, dx) * flip in one product
    cn = -np.abs(cn)
    cd = dx * cx + dy * cy
    ends = c + both_ends(half_width) * d                 # (2, P, 2): both ends
    ia = beam_offsets(np.arctan2(ends[..., 1], ends[..., 0]), beams)
    i0 = np.floor(np.minimum(ia[0], ia[1])).astype(int)
    i1 = np.ceil(np.maximum(ia[0], ia[1])).astype(int)
    possible = (cn[:, 0] < -0.05) & (i1 - i0 < beams.n // 2) & (i1 >= 0) & (i0 < beams.n)
    # (np.minimum/np.maximum: np.clip's Python layers cost more than the arithmetic here)
    i0 = np.minimum(np.maximum(i0, 0), beams.n - 1)
    span = np.minimum(np.maximum(i1, 0), beams.n - 1) - i0
    S = int(min(samples, np.maximum.reduce(span, initial=0) + 1))
    # (P, S) arrays updated in place where the formula allows: fewer fresh allocations,
    # which glibc keeps returning to the system and faulting back in
    idx = (np.arange(S) * (span[:, None] / max(S - 1, 1))).astype(int)
    idx += i0[:, None]
    return FaceBeams(n, cn[:, 0], possible, idx, *beam_terms(beams, idx, n[:, :1], n[:, 1:], cn, cd, dx, dy))


def beam_terms(beams, idx: np.ndarray, nx, ny, cn, cd, dx, dy):
    """`FaceBeams`' per-beam arrays (denom, r_line, t, dr, along), each shaped as `idx`
    (P, S), of the beams `idx` across P faces given by (P, 1) columns: the normal
    (nx, ny) towards the sensor, its offset cn, cd = d . c and the direction (dx, dy)."""
    cos, sin = beams.cos[idx], beams.sin[idx]
    denom = cos * nx
    denom += sin * ny
    r_line = cn / denom
    along = cos * dx
    along += sin * dy
    t = along * r_line
    t -= cd
    dr = beams.ranges[idx]
    dr -= r_line
    return denom, r_line, t, dr, along


def block_pair_proposals(anchors: np.ndarray, centres: np.ndarray, spacing_tol: float,
                         max_view_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Face hypotheses from pairs of block-like clusters spaced like two blocks of a face.

    `anchors` (K, 2): each candidate block's point nearest the sensor (it lies on the face
    line whether the block is seen square on or obliquely); `centres` (B,): the block
    centres along the face model. Every pair of anchors whose distance matches the spacing
    of blocks a < b (within `spacing_tol`) proposes a face: centre (P, 2) and unit
    direction (P, 2). Faces seen more obliquely than `max_view_deg` are dropped."""
    none = np.zeros((0, 2)), np.zeros((0, 2))
    if len(anchors) < 2:
        return none
    reach = centres[-1] - centres[0] + spacing_tol       # close enough to be any two blocks
    # all pairs i < j at once, (K, K) (cheaper than gathering np.triu_indices' pairs), x and
    # y apart (a trailing axis of 2 makes numpy loop in steps of 2); a squared distance with
    # a margin picks the few near ones, the exact test follows
    K = len(anchors)
    ax, ay = anchors[:, 0], anchors[:, 1]
    dx, dy = ax[None, :] - ax[:, None], ay[None, :] - ay[:, None]     # [i, j]: anchors[j] - anchors[i]
    d2 = dx * dx
    d2 += dy * dy
    i, j = ((d2 < (reach * (1 + 1e-6)) ** 2) & _upper(K)).nonzero()
    ex, ey = dx[i, j], dy[i, j]
    dist = np.hypot(ex, ey)
    near = (dist < reach).nonzero()[0]            # indices: cheaper than four boolean gathers
    i, j, ex, ey, dist = i[near], j[near], ex[near], ey[near], dist[near]
    # every pair of blocks a < b at once (rows in the order a, then b), not a loop over them
    a, b = _block_pairs(len(centres))
    pair, k = (np.abs(dist[None, :] - (centres[b] - centres[a])[:, None]) < spacing_tol).nonzero()
    if len(k) == 0:
        return none
    # the faces, x and y apart (the same arithmetic as on (P, 2) rows, in fewer, contiguous calls)
    dk = dist[k]
    ux, uy = ex[k] / dk, ey[k] / dk                      # unit directions
    ca, cb = (centres[a])[pair], (centres[b])[pair]
    ik, jk = i[k], j[k]
    cx = 0.5 * ((ax[ik] - ca * ux) + (ax[jk] - cb * ux))
    cy = 0.5 * ((ay[ik] - ca * uy) + (ay[jk] - cb * uy))
    # pairs of clusters roughly along one ray make faces seen too obliquely to report
    keep = (np.abs(cx * uy - cy * ux) / np.hypot(cx, cy) >= _cos_deg(max_view_deg)).nonzero()[0]
    return _columns(cx[keep], cy[keep]), _columns(ux[keep], uy[keep])


@functools.lru_cache(maxsize=8)
def _cos_deg(deg: float) -> np.float64:
    """cos of an angle in degrees (numpy's, as computed before it was cached)."""
    return np.cos(np.radians(deg))


@functools.lru_cache(maxsize=64)
def _upper(K: int) -> np.ndarray:
    """(K, K) True above the diagonal (pairs i < j), read-only: K repeats scan after scan."""
    m = np.arange(K)[:, None] < np.arange(K)
    m.flags.writeable = False
    return m


@functools.lru_cache(maxsize=16)
def _block_pairs(B: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair of blocks a < b of a B-block face (rows in the order a, then b), read-only."""
    a, b = np.array([(a, b) for a in range(B) for b in range(a + 1, B)], dtype=int).reshape(-1, 2).T
    a.flags.writeable = b.flags.writeable = False
    return a, b


def face_regions(intervals: np.ndarray, margin: float, band: float) -> tuple[np.ndarray, np.ndarray]:
    """Sorted edges along a face and the region code of each piece between them, so that
    `codes[np.searchsorted(edges, t)]` classifies positions t along the face: 0 = not
    judged (further out, or within `margin` of a block edge), 1..B = block, B + 1 = an
    opening, B + 2 = just beyond the face's ends (within `band`). `intervals` (B, 2):
    the blocks' start/end along the face (`FaceModel.block_intervals()`)."""
    B = len(intervals)
    edges, codes = [intervals[0, 0] - band], [0, B + 2]
    for k, (lo, hi) in enumerate(intervals):
        edges += [lo - margin, lo + margin, hi - margin, hi + margin]
        codes += [0, k + 1, 0, B + 1 if k < B - 1 else B + 2]
    edges.append(intervals[-1, 1] + band)
    codes.append(0)
    return np.array(edges), np.array(codes)


def block_runs(t: np.ndarray, on: np.ndarray, intervals: np.ndarray, reach: float) -> np.ndarray:
    """Width along the face of the returns on the face line around each block: for P faces
    with returns at positions `t` (P, S) along the face, `on` (P, S) True where a return
    is on the face line, the span (max - min of t) of the on-line returns within `reach`
    of each block of `intervals` (B, 2); (P, B) metres, NaN where fewer than two are
    there. A block seen square on spans about its width; a look-alike with wider blocks
    spans more."""
    lo, hi = intervals[:, 0] - reach, intervals[:, 1] + reach
    sel = on[:, None, :] & (t[:, None, :] >= lo[None, :, None]) & (t[:, None, :] <= hi[None, :, None])
    tt = t[:, None, :]
    span = np.maximum.reduce(np.where(sel, tt, -np.inf), axis=2) - np.minimum.reduce(np.where(sel, tt, np.inf), axis=2)
    return np.where(np.add.reduce(sel, axis=2) >= 2, span, np.nan)


def sort_by_x(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x and y (M,) each of (M, 2) points, ordered by x: what `blocks_ahead` searches (a
    detector that probes one scan twice sorts its points once)."""
    order = points[:, 0].argsort()
    return points[order, 0], points[order, 1]


def blocks_ahead(points: np.ndarray, c: np.ndarray, d: np.ndarray, along: np.ndarray,
                 spacing: float, radius: float, by_x: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """How many (P,) of a face's blocks have a return `spacing` in front of them, towards
    the sensor: for P faces (centres c (P, 2), unit directions d (P, 2) along the face, blocks
    at `along` (B,) along it) and the scan's valid `points` (M, 2), whether any
    point lies within `radius` of each block moved by `spacing` along the face normal
    that points to the sensor side (a negative `spacing`: behind the face, away from it).

    A pallet's front face has open floor in front of it (the forks come from there); a row
    of its inner blocks, or an 800 row of a pallet that shows the sensor its 1200 side,
    has the next row of blocks one block spacing (0.53 m along the 1200 side) in front.
    `by_x`: `sort_by_x(points)`, where the caller has it."""
    if len(c) == 0 or len(points) == 0:
        return np.zeros(len(c), int)
    hit = probe_hits(sort_by_x(points) if by_x is None else by_x, c, d,
                     (along, np.full(len(along), float(spacing))), radius)[0]
    return np.add.reduce(hit, axis=1)


def probe_hits(by_x: tuple[np.ndarray, np.ndarray], c: np.ndarray, d: np.ndarray,
               offsets: tuple[np.ndarray, np.ndarray], radius: float):
    """Whether any return lies within `radius` of each probe of each face: (P, K) bool, with
    the probes' x and y (P * K,). `by_x`: `sort_by_x` of the scan's valid points; faces:
    centres c (P, 2), unit directions d (P, 2) along them; `offsets` (along, towards): each
    probe's place along the face and along its normal towards the sensor (negative: behind
    the face), (K,) each. (`blocks_ahead` counts its answers for one row of probes.)"""
    px, py = by_x
    along, towards = offsets
    K = len(along)
    if len(c) == 0:
        return np.zeros((0, K), bool), np.zeros(0), np.zeros(0)
    # x and y of all probes in one (P, 2, K) sum, the normal flipped towards the sensor,
    # each probe's x strip of the sorted points gathered flat
    n = d[:, ::-1] * _NEG_X                             # (-dy, dx) ...
    n *= np.where(np.add.reduce(n * c, axis=1) > 0, -1.0, 1.0)[:, None]     # ... towards the sensor
    q = c[:, :, None] + along * d[:, :, None] + towards * n[:, :, None]
    qx, qy = q[:, 0].ravel(), q[:, 1].ravel()
    if len(px) == 0:
        return np.zeros((len(c), K), bool), qx, qy
    lo = px.searchsorted(qx - radius)
    count = px.searchsorted(qx + radius, side="right") - lo
    total = int(np.add.reduce(count))
    if total == 0:
        return np.zeros((len(c), K), bool), qx, qy
    owner = np.arange(len(qx)).repeat(count)
    idx = np.arange(total) + (lo - (np.add.accumulate(count) - count))[owner]
    dx, dy = px[idx] - qx[owner], py[idx] - qy[owner]
    d2 = dx * dx
    d2 += dy * dy
    return (np.bincount(owner[d2 < radius * radius], minlength=len(qx)) > 0).reshape(len(c), -1), qx, qy


def seen_through(ranges: np.ndarray, angle_min: float, inc: float, full_circle: bool,
                 qx: list[float], qy: list[float], radius: float) -> list[bool]:
    """Whether the scanner sees through each place (qx[k], qy[k]): of the beams within
    `radius` of its bearing, more than half end beyond it (or have no return: NaN).
    False where no beam points there. A few places: plain Python floats, a slice of the
    ranges each."""
    n = len(ranges)
    out = []
    for x, y in zip(qx, qy):
        rq = math.hypot(x, y)
        a = math.atan2(y, x) - angle_min                    # `beam_offsets`
        if full_circle:
            a %= 2 * math.pi
        mid, half = a / inc, math.asin(min(radius / rq, 1.0)) / inc
        i0, i1 = math.floor(mid - half), math.ceil(mid + half)
        if full_circle:                                     # the window goes on across the seam
            seen = ranges.take(range(i0, i1 + 1), mode="wrap").tolist()
        else:                                               # (a window outside the field of view: no beam)
            lo, hi = max(i0, 0), min(i1 + 1, n)
            seen = ranges[lo:hi].tolist() if hi > lo else []
        far = rq + radius
        through = sum(1 for v in seen if not v < far)       # NaN (no return) passes
        out.append(2 * through > len(seen) > 0)
    return out


def behind_costs(hit: np.ndarray, qx: np.ndarray, qy: np.ndarray, ranges: np.ndarray, angle_min: float,
                 inc: float, full_circle: bool, radius: float,
                 max_range: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """The two costs of the pallet behind P faces, from `probe_hits` (P, 2B) of their B
    blocks' places one and two rows behind them (the inner row first): how many of the
    inner row's places are seen empty (no return there, and `seen_through`; a place hidden
    behind the face's own block is unknown and costs nothing), and 1 where none of the 2B
    places has a return at all. A pallet's inner blocks show beside or through its face; a
    row of three things with nothing behind it (boxes, rack uprights) is not a pallet.
    Places beyond `max_range` (less `radius`), where the caller dropped the returns, are
    unknown too: no evidence either way (a pallet 7 m off has its back row there)."""
    P, K = hit.shape
    B = K // 2
    if math.isfinite(max_range) and P:
        far = (np.hypot(qx, qy) > max_range - radius).reshape(P, K)
        hit = hit | far
    face, k = np.nonzero(~hit[:, :B])
    at = face * K + k                                       # in the probes' flat order
    empty = [0.0] * P
    for p, seen in zip(face.tolist(), seen_through(ranges, angle_min, inc, full_circle,
                                                   qx[at].tolist(), qy[at].tolist(), radius)):
        empty[p] += seen
    return np.array(empty), (~hit.any(axis=1)).astype(np.float64)


def inner_row_cost(points: np.ndarray, c: np.ndarray, d: np.ndarray, model: FaceModel,
                   radius: float = 0.06, by_x: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The `ahead` evidence of P faces of `model` (P,) in [0, 1]: the share of the face's
    blocks beyond the first with a return one row of blocks (`model.row_spacing`) in front
    of them (`blocks_ahead`). One stray return is clutter; 0 for a pallet's front face, 1 for
    an inner row of a pallet seen whole (e.g. of one that shows the sensor its other side).
    `by_x`: `sort_by_x(points)`, where the caller has it."""
    centres = block_centres(model)
    n = blocks_ahead(points, c, d, centres, model.row_spacing, radius, by_x)
    return np.maximum(n - 1, 0) / (len(centres) - 1)


@functools.lru_cache(maxsize=16)
def block_centres(model: FaceModel) -> np.ndarray:
    """The block centres along a face model (read-only: shared between calls)."""
    centres = model.block_intervals().mean(axis=1)
    centres.flags.writeable = False
    return centres


@functools.lru_cache(maxsize=16)
def behind_offsets(model: FaceModel) -> tuple[np.ndarray, np.ndarray]:
    """`probe_hits`' offsets of the places one and two rows behind a face's blocks (the
    inner row first), as `behind_costs` takes them (read-only: shared between calls)."""
    centres = block_centres(model)
    along = np.tile(centres, 2)
    towards = np.repeat([-model.row_spacing, -2 * model.row_spacing], len(centres))
    along.flags.writeable = towards.flags.writeable = False
    return along, towards


def front_view_deg(c: np.ndarray, d: np.ndarray, spacing: float) -> np.ndarray:
    """View angles (K,) in degrees (between the ray to the centre and the face normal) of
    the faces `spacing` in front of K faces (centres c (K, 2), unit directions d (K, 2)),
    moved along their normals towards the sensor: the front row of a pallet whose inner
    row is the face given."""
    cx, cy, dx, dy = c[:, 0], c[:, 1], d[:, 0], d[:, 1]
    cn = dx * cy - dy * cx                       # n . c for the normal n = (-dy, dx)
    m = np.where(cn > 0, -spacing, spacing)      # spacing times the sign turning n to the sensor
    # the face in front: c + m n, at -|n . c| + spacing along the normal towards the sensor
    cos = (np.abs(cn) - spacing) / np.hypot(cx - m * dy, cy + m * dx)
    return np.degrees(np.arccos(np.minimum(cos, 1.0)))
