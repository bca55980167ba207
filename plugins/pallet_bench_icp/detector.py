"""The ICP detector: match the pallet's scan-height cross-section to the scan.

Steps per scan (docs/detectors.md):
1. proposals, independent of how the scan falls into clusters: every pair of block-sized
   breakpoint clusters (`pallet_bench.segments`) spaced like two blocks of the 800 face
   (0.35 m or 0.70 m) proposes a face line through them;
2. a cheap pre-score of every proposal, vectorised: beams across the face must end on the
   blocks, pass through the openings and not stop in front of the face; only the best
   `icp_candidates` distinct proposals go on (open3d builds a KD-tree per call), and of
   those near a better one only the nearly as good (`same_radius`, `same_gap`);
3. one open3d point-to-point ICP (points as z = 0) per proposal, of the returns around
   the front row against the faces towards the fork of `pallet.block_rectangles`' front
   blocks; the SE(2) pose is solved in the plane from open3d's final correspondences, then
   the face is centred on its blocks' returns (all faces at once, numpy);
4. score: a logistic of a residual made of the fitness and inlier RMSE over the returns
   inside the footprint (all nine blocks), the same beam check on the fitted face and the
   block-width evidence (the narrowest block wider than the model's end blocks: PDT's
   Class2 look-alikes), a row of blocks in front of the face (an inner row) and the
   pallet behind it (its inner row's places seen empty, or no return at any place of the
   inner and back rows: a row of three things with nothing behind). The weights:
   `python -m pallet_bench_icp.fit` (see its doc).
"""
from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass

import numpy as np

from pallet_bench.detection import Detection
from pallet_bench.errors import require
from pallet_bench.pallet import BLOCK_DEPTH, FACE_800, PALLET_LENGTH, PALLET_WIDTH, block_rectangles
from pallet_bench.scan import Scan
from pallet_bench.segments import (FaceBeams, beam_offsets, beam_terms, behind_costs, behind_offsets,
                                   block_centres, block_pair_proposals, block_runs, breakpoint_array, face_beams,
                                   face_regions, front_view_deg, is_full_circle, probe_hits, roll_seam, sort_by_x,
                                   suppress_faces)

DEFAULT_THRESHOLD = 0.5
BEYOND = 0.05            # metres beyond each end of the face that the beam check looks at


@dataclass
class ICPConfig:
    """Settings of the `icp` detector (`--set key=value`). Lengths in metres."""

    max_range: float = 8.0          # ignore returns further than this
    jump_min: float = 0.10          # breakpoint clusters: smallest gap that always splits
    jump_ratio: float = 3.0         # ... or this many beam spacings at that range
    block_min: float = 0.03         # shortest cluster taken for a block (far away, oblique)
    block_slack: float = 0.04       # a block cluster may be this much longer than its diagonal
    spacing_tol: float = 0.08       # tolerance on the distance between two block centres
    icp_candidates: int = 3         # proposals per scan that go to open3d (the best pre-scores)
    pre_max: float = 2.5            # proposals with a pre-score residual above this are dropped
    same_radius: float = 1.2        # a proposal this close to a picked one with a pre-score residual
    same_gap: float = 1.0           # ... above this and this much above the best one gets no ICP
    footprint_margin: float = 0.08  # ICP source: returns this far around the footprint
    max_correspondence: float = 0.08  # ICP gate: returns further from the model are outliers
    iterations: int = 15            # ICP iterations per proposal, at most
    converged: float = 1e-3         # ... fewer once fitness and RMSE change by less than this (relative)
    model_step: float = 0.02        # spacing of the model outline points
    icp_sides: bool = False         # model: whole block outlines (False: only the faces towards the fork)
    centre_from_blocks: bool = True  # after ICP, centre the face on the blocks' returns along its line
    icp_rows: int = 1               # rows of blocks in the ICP model (1: the front row only)
    inlier_distance: float = 0.04   # a return this close to a block outline fits the model
    min_support: int = 6            # fewer fitting returns inside the footprint: no pallet
    samples: int = 48               # beams judged per face by the beam check
    line_tol: float = 0.07          # beam check: a beam "ends on the face" within this distance
    edge_margin: float = 0.01       # beam check: beams this close to a block edge are not judged
    min_blocks: int = 2             # beam check: blocks that must be seen
    w_fit: float = 1.1              # residual: 1 - ICP fitness inside the footprint
    w_rmse: float = 0.15            # residual: inlier RMSE per cm
    w_block: float = 0.45           # residual: share of block beams not ending on the blocks
    w_open: float = 2.5             # residual: share of opening beams not passing behind the face
    w_front: float = 1.7            # residual: share of beams stopping in front of the face
    w_missing: float = 1.6          # residual: per block of the face not seen
    w_beyond: float = 0.2           # residual: share of beams just beyond the ends on the face line
    w_view: float = 0.1             # residual: per 10 deg of view angle above view_soft_deg
    w_wide: float = 0.42            # residual: per cm the narrowest block is wider than wide_above
    # w_ahead chosen on PDT #train, the rest held: python -m pallet_bench_lines.tune --detector icp
    #   --dataset "pdt:../shared/datasets/pdt#train" --grid w_ahead=0,0.25,0.5,0.75,1,2
    #   (AP 0.954 -> 0.963, frame accuracy 0.971 -> 0.973; sim:standard AP 0.859 -> 0.866)
    w_ahead: float = 0.5            # residual: per block beyond one with another block 0.53 m in front
    ahead_radius: float = 0.06      # ... a return this close to where that block would be counts
    # w_inner_empty, w_no_inner, score_offset, score_scale: python -m pallet_bench_icp.fit --dataset
    #   "pdt:../shared/datasets/pdt#train" --dataset sim:standard --dataset sim:hard --shares 2,1,1
    #   --free w_inner_empty,w_no_inner --fit-scale --offset accuracy --cv (docs/detectors.md)
    w_inner_empty: float = 2.73     # residual: per block whose inner-row place (0.53 m behind it) is seen empty
    w_no_inner: float = 1.431       # residual: no return at any block place of the inner and back rows
    wide_above: float = 0.11        # block width evidence: the model's 0.10 m end blocks + 1 cm of scatter
    width_tol: float = 0.04         # ... a return is on the face line within this distance
    width_reach: float = 0.06       # ... and belongs to a block within this distance of its edges
    view_soft_deg: float = 50.0     # view angle that starts to cost
    max_view_deg: float = 75.0      # faces seen more obliquely than this are not reported
    inner_view: bool = True         # a face with a row ahead is reported only if that row is seen within max_view_deg
    score_offset: float = 1.647     # logistic: residual at which the score is 0.5
    score_scale: float = 0.461      # logistic: residual per e-fold of the odds
    nms_radius: float = 0.4         # faces closer than this keep only the best

    def __post_init__(self):
        if self.iterations < 1 or self.icp_candidates < 1:
            raise ValueError("iterations and icp_candidates must be >= 1")
        if self.icp_rows not in (1, 2, 3):
            raise ValueError("icp_rows must be 1, 2 or 3")
        if self.line_tol <= 0 or self.score_scale <= 0 or self.model_step <= 0 or self.width_tol <= 0:
            raise ValueError("line_tol, score_scale, model_step and width_tol must be > 0")
        if self.converged < 0 or self.width_reach < 0:
            raise ValueError("converged and width_reach must be >= 0")
        if min(self.max_range, self.jump_min, self.jump_ratio, self.block_min, self.spacing_tol,
               self.max_correspondence, self.inlier_distance, self.nms_radius) <= 0:
            raise ValueError("max_range, jump_min, jump_ratio, block_min, spacing_tol, max_correspondence, "
                             "inlier_distance and nms_radius must be > 0")
        if min(self.block_slack, self.footprint_margin, self.edge_margin, self.ahead_radius) < 0:
            raise ValueError("block_slack, footprint_margin, edge_margin and ahead_radius must be >= 0")
        if self.min_support < 1 or self.samples < 8 or not 1 <= self.min_blocks <= 3:
            raise ValueError("min_support must be >= 1, samples >= 8, min_blocks 1, 2 or 3")
        if not 0 <= self.view_soft_deg <= self.max_view_deg <= 90:
            raise ValueError("need 0 <= view_soft_deg <= max_view_deg <= 90")


def model_outline(step: float, rows: int = 3, sides: bool = True) -> np.ndarray:
    """(M, 2) points every `step` metres along the block outlines of the first `rows` rows
    (3: all nine blocks) at scan height, in the pallet body frame (origin at the
    front-face centre, x into the pallet)."""
    out = []
    for x0, y0, x1, y1 in block_rectangles()[:3 * rows]:
        edges = (((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0)))
        for (ax, ay), (bx, by) in (edges if sides else edges[3:]):
            k = max(int(np.ceil(np.hypot(bx - ax, by - ay) / step)), 1)
            s = np.arange(k) / k
            out.append(np.stack([ax + s * (bx - ax), ay + s * (by - ay)], axis=1))
    return np.concatenate(out)


_RECTS = block_rectangles()                                     # (9, 4), fixed geometry
# the blocks are a grid: 3 rows along the 1200 side (x) times 3 columns along the face (y)
_ROWS_X = np.unique(_RECTS[:, [0, 2]], axis=0).tolist()         # x0, x1 of each of the 3 rows
_COLS_Y = np.unique(_RECTS[:, [1, 3]], axis=0).tolist()         # y0, y1 of each of the 3 columns
assert len(_ROWS_X) * len(_COLS_Y) == len(_RECTS), "block_distance assumes the blocks form a grid"


def block_distance(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Exact distance of body-frame points (x, y: (K,) each) to the nearest block outline
    (0 inside a block would be wrong for a scanner: inside points are as far as the
    nearest edge).

    Per axis, m = max(x0 - x, x - x1) is the signed distance to the nearest row (column)
    of blocks: > 0 outside it, minus the distance to its nearer edge inside. Outside every
    block the nearest one is in the nearest row and the nearest column, at
    hypot(max(mx, 0), max(my, 0)); inside a block its nearest edge is min(-mx, -my) away
    (the other blocks are further: the gaps between blocks are wider than a block). The
    same numbers as the distance to each of the nine blocks and the least of them, with
    six (K,) arrays instead of a (K, 9) one."""
    mx, my = _signed_gap(x, _ROWS_X), _signed_gap(y, _COLS_Y)
    outside = np.hypot(np.maximum(mx, 0.0), np.maximum(my, 0.0))
    return np.where(outside > 0, outside, np.maximum(-np.maximum(mx, my), 0.0))


def _signed_gap(v: np.ndarray, intervals: list[list[float]]) -> np.ndarray:
    """min over the intervals of max(lo - v, v - hi), one interval at a time (scalar operands
    are numpy's fast case; a broadcast (K, 3) array costs more at these sizes)."""
    gap = None
    for lo, hi in intervals:
        g = np.maximum(lo - v, v - hi)
        gap = g if gap is None else np.minimum(gap, g)
    return gap


class _Beams:
    """The scan's beams as the detector needs them: ranges (NaN beyond max_range), unit
    ray directions and Cartesian points (NaN rows for no return)."""

    def __init__(self, scan: Scan, max_range: float, trig: dict | None = None):
        scan = roll_seam(scan)        # a full-circle scan's seam away from what stands near
        r = scan.ranges.astype(np.float64)
        r[r > max_range] = np.nan
        self.ranges, self.n = r, scan.beams
        self.angle_min, self.inc = scan.angle_min, scan.angle_increment
        self.full_circle = is_full_circle(scan)
        key = (self.n, self.angle_min, self.inc)
        if trig is None or key not in trig:             # one scanner's rays, computed once
            a = scan.angles()
            rays = (np.cos(a), np.sin(a))
            if trig is not None:
                trig.clear()
                trig[key] = rays
        else:
            rays = trig[key]
        self.cos, self.sin = rays
        self.x, self.y = r * self.cos, r * self.sin      # contiguous: the ranges' hypot takes them as they are
        self.xy = np.empty((self.n, 2))
        self.xy[:, 0] = self.x
        self.xy[:, 1] = self.y
        self.pts = self.xy[np.isfinite(r)]
        self.by_x = None       # `segments.sort_by_x(pts)`, once the `ahead` check asks for it


class ICPDetector:
    """`detect(scan)`: pallets found by matching the block model (see the module docstring)."""

    def __init__(self, config: ICPConfig | None = None):
        # open3d's OpenMP threads fight over a busy machine and make each small ICP ~100x
        # slower; one thread is the fair setting for a per-frame detector. This only takes
        # effect if open3d is not imported yet and the user did not choose otherwise.
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        self._o3d = require("open3d", "icp", "the icp detector")
        self.config = config or ICPConfig()
        reg = self._o3d.pipelines.registration
        self._estimation = reg.TransformationEstimationPointToPoint()
        self._criteria = reg.ICPConvergenceCriteria(relative_fitness=max(self.config.converged, 1e-6),
                                                    relative_rmse=max(self.config.converged, 1e-6),
                                                    max_iteration=self.config.iterations)
        outline = model_outline(self.config.model_step, self.config.icp_rows, self.config.icp_sides)
        self._model = np.column_stack([outline, np.zeros(len(outline))])
        # open3d only reads the target (and builds its KD-tree in each call): one for every scan
        self._target = self._o3d.geometry.PointCloud(self._o3d.utility.Vector3dVector(self._model))
        self._model_2d = outline
        cfg = self.config
        depth = block_rectangles()[3 * cfg.icp_rows - 1, 2]             # back of the last modelled row
        # the ICP source box: x in (-footprint_margin, _src_depth), |y| < _src_half
        self._src_depth = min(depth + cfg.footprint_margin, PALLET_LENGTH - 0.03)
        self._src_half = PALLET_WIDTH / 2 + cfg.footprint_margin
        self._face = iv = FACE_800.block_intervals()
        self._centres = iv.mean(axis=1)
        reach = 0.5 * FACE_800.opening - 0.03             # centring: stay inside the neighbouring openings
        self._reach_lo, self._reach_hi = iv[:, :1] - reach, iv[:, 1:] + reach       # (B, 1)
        self._span_hi, self._span_lo = (iv[:, 1] - iv[:, 0]) + 0.03, 0.4 * (iv[:, 1] - iv[:, 0])
        self._blocks_centring = (self._centres.tolist(), self._span_hi.tolist(), self._span_lo.tolist())
        self._edges, codes = face_regions(self._face, cfg.edge_margin, BEYOND)
        # the beam check's (region, state) cells: 3 states per region, B + 3 regions per face
        self._cells = 3 * (len(iv) + 3)
        self._codes3 = 3 * codes
        self._cell_sums = _cell_sums(len(iv))
        self._check_half = FACE_800.width / 2 + BEYOND
        self._width_half = FACE_800.width / 2 + cfg.width_reach
        # a block seen obliquely shows its front and one side: up to the block's diagonal
        self._longest = np.hypot((iv[:, 1] - iv[:, 0]).max(), BLOCK_DEPTH) + cfg.block_slack
        self._reach = float(np.hypot(PALLET_LENGTH, PALLET_WIDTH / 2 + cfg.footprint_margin) + 0.1)   # ICP moves a face little
        self._ahead_centres = centres = block_centres(FACE_800)     # `segments.inner_row_cost`'s probes
        spacing = FACE_800.row_spacing
        self._ahead_offsets = (centres, np.full(len(centres), spacing))
        # the row in front's block places, then the inner and back rows' (`segments.behind_costs`' probes)
        self._row_offsets = tuple(np.concatenate(o) for o in zip(self._ahead_offsets, behind_offsets(FACE_800)))
        self._trig: dict = {}          # the rays of the last scanner geometry seen (not scan state)

    def detect(self, scan: Scan) -> list[Detection]:
        if scan.beams < 3:
            return []
        with np.errstate(all="ignore"):        # NaN ranges and grazing rays are expected here
            return self._detect(_Beams(scan, self.config.max_range, self._trig))

    def _detect(self, beams: _Beams) -> list[Detection]:
        found = self._faces(beams)
        return [] if found is None else self._suppress(*found[:3])

    def _faces(self, beams: _Beams):
        """(score, centre, direction, terms) of the fitted faces before suppression, or None;
        `terms` are the residual's parts (for tuning and tests)."""
        cfg = self.config
        c, d = self._proposals(beams)
        if len(c) == 0:
            return None
        pre = self._residual(beams, c, d, *self._check(beams, c, d))
        order = pre.argsort(kind="stable")
        pre = pre[order]
        keep = pre <= cfg.pre_max
        order, pre = order[keep], pre[keep]
        if cfg.w_ahead and len(order):   # an inner row of a pallet should not take a face's ICP slot
            pre = pre + cfg.w_ahead * self._ahead_cost(beams, c[order], d[order])
            again = pre.argsort(kind="stable")
            order, pre = order[again], pre[again]
        # the greedy pick in plain Python over a few dozen candidates, with each picked
        # one's distances to all (a numpy call per candidate would cost more than the ICP)
        cx, cy = c[order, 0], c[order, 1]
        score_of = pre.tolist()
        took: list[int] = []
        dist: list[list[float]] = []                        # per picked one, to every candidate
        for k in range(len(order)):
            if len(took) == cfg.icp_candidates:
                break
            if took:
                gap = min(row[k] for row in dist)
                # proposals of one face (block pairs 0-1, 1-2, 0-2) converge under ICP: keep
                # one; a much worse proposal near a picked one is the same pallet taken one
                # block off or at an inner row: not worth an ICP (PDT #train: none scored a hit)
                if gap < 0.15 or (score_of[k] > cfg.same_gap and score_of[k] > score_of[took[0]] + cfg.same_gap
                                  and gap < cfg.same_radius):
                    continue
            took.append(k)
            if len(took) < cfg.icp_candidates:
                dist.append(np.hypot(cx - cx[k], cy - cy[k]).tolist())
        picked = order[took].tolist()
        if not picked:
            return None
        c2, d2, fit, rmse = self._icp(self._near_points(beams, c[picked]), c[picked], d[picked])
        if len(c2) == 0:
            return None
        # the check's and the width's beams over the fitted faces in one pass (a few faces:
        # numpy's per-call cost is the work, and the two share every per-beam formula)
        fb_check, fb_width = face_beams_pair(beams, c2, d2, (self._check_half, cfg.samples), (self._width_half, 512))
        terms = self._check(beams, c2, d2, fb_check)
        wide = self._wide_cost(beams, c2, d2, fb_width)
        ahead, inner_empty, no_inner = self._row_costs(beams, c2, d2)
        ok_front = np.ones(len(c2), bool)
        if cfg.inner_view and (ahead > 0).any():
            # a face with a row of blocks in front of it is an inner row: its pallet's face is
            # that row, so it is reported only where that face could be (`lines`' rule; PDT's
            # Class2 pallets showing their 1200 side put the outer row at 70-82 deg)
            ok_front = ~((ahead > 0) & (front_view_deg(c2, d2, FACE_800.row_spacing) > cfg.max_view_deg))
        # a few faces: the residual and the score as plain Python floats, `_residual`'s terms
        # in its order (the same roundings), exp numpy's
        res = []
        for bm, om, ff, bo, ms, vw, ok, f, r, w, a, ie, ni, of in zip(*(t.tolist() for t in terms), fit.tolist(),
                                                                      rmse.tolist(), wide.tolist(), ahead.tolist(),
                                                                      inner_empty.tolist(), no_inner.tolist(),
                                                                      ok_front.tolist()):
            q = (cfg.w_block * bm + cfg.w_missing * ms + cfg.w_open * om + cfg.w_front * ff + cfg.w_beyond * bo
                 + cfg.w_view * max(vw - cfg.view_soft_deg, 0.0) / 10.0)
            q = q if ok and of and math.isfinite(q) else math.inf
            res.append(q + cfg.w_fit * (1.0 - f) + cfg.w_rmse * r / 0.01 + cfg.w_wide * w + cfg.w_ahead * a
                       + cfg.w_inner_empty * ie + cfg.w_no_inner * ni)
        score = [1.0 / (1.0 + e) for e in np.exp([(q - cfg.score_offset) / cfg.score_scale for q in res]).tolist()]
        return np.array(score), c2, d2, dict(zip(("block_miss", "open_miss", "front", "beyond", "missing", "view", "ok"),
                                                 terms), fitness=fit, rmse=rmse, wide=wide, ahead=ahead,
                                             inner_empty=inner_empty, no_inner=no_inner, residual=np.array(res))

    # -- proposals: pairs of block-sized clusters spaced like two blocks of the face ----------
    def _proposals(self, beams: _Beams):
        cfg = self.config
        centres = self._centres
        rng = np.hypot(beams.x, beams.y)      # `segments.point_ranges(xy)`, once, for the breakpoints and the nearest points
        se = breakpoint_array(beams.xy, beams.inc, cfg.jump_min, cfg.jump_ratio, r=rng)
        if not len(se):
            return block_pair_proposals(np.zeros((0, 2)), centres, cfg.spacing_tol, cfg.max_view_deg)
        start, stop = se[:, 0], se[:, 1]
        ext = np.hypot(*(beams.xy[stop - 1] - beams.xy[start]).T)
        keep = (ext >= cfg.block_min) & (ext <= self._longest) & (stop - start >= 2)
        # the point nearest the sensor is on the face line whether a block is seen square on
        # or obliquely (the centroid is not: the block's side pulls it back); found only for
        # the block-sized clusters, as `segments.Clusters.nearest` (the first beam at the
        # cluster's smallest range), over a (clusters x longest cluster) window of beams
        start, stop = start[keep], stop[keep]
        if len(start) == 0:
            return block_pair_proposals(np.zeros((0, 2)), centres, cfg.spacing_tol, cfg.max_view_deg)
        idx = np.minimum(start[:, None] + np.arange((stop - start).max()), beams.n - 1)
        # ranges recomputed from the points, as `Clusters.nearest` does: PDT's 1 cm ranges tie
        # often, and the tie must break on the same beam
        r = np.where(idx < stop[:, None], rng[idx], np.inf)
        nearest = beams.xy[idx[np.arange(len(start)), r.argmin(axis=1)]]
        return block_pair_proposals(nearest, centres, cfg.spacing_tol, cfg.max_view_deg)

    # -- ICP of the model against the returns in the footprint -------------------------------
    def _near_points(self, beams: _Beams, c: np.ndarray) -> np.ndarray:
        """The returns of the beams that can reach some proposal's footprint (a slice of
        beams per proposal, a fraction of the scan): every step of `_icp` is over (faces x
        returns)."""
        reach, inc, n = self._reach, beams.inc, beams.n     # a few faces: plain Python floats
        dist = np.hypot(c[:, 0], c[:, 1]).tolist()
        half = np.arcsin([min(reach / v, 1.0) if v else 1.0 for v in dist]).tolist()
        mid = beam_offsets(np.arctan2(c[:, 1], c[:, 0]), beams).tolist()
        windows = []
        for v, h, m in zip(dist, half, mid):
            if v <= reach:                                  # the sensor is inside: every beam
                h = math.pi
            a, b = math.floor(m - h / inc), math.ceil(m + h / inc) + 1
            if beams.full_circle and b - a < n:             # a window across the seam goes on at the other end
                if a < 0:
                    windows.append((n + a, n))
                if b > n:
                    windows.append((0, b - n))
            windows.append((max(a, 0), min(b, n)))
        if (0, beams.n) in windows:                         # often, near a pallet: every return
            return beams.pts
        use = np.zeros(beams.n, bool)
        for a, b in windows:
            use[a:b] = True
        return beams.xy[use & np.isfinite(beams.ranges)]

    def _icp(self, pts: np.ndarray, c: np.ndarray, d: np.ndarray):
        """Faces (P, 2) centres and directions after ICP, with their fitness and inlier RMSE
        (metres), for the P proposals `c`, `d`; faces whose ICP had too little support are
        left out. Only the open3d calls loop over the proposals: the selection of each
        source, the 2D solve, the centring and the fitness are done for all at once (a
        few faces: numpy's per-call cost is most of the work, so few calls). What is one
        number per face is plain Python floats (+ - * / round as numpy's do; the
        transcendental functions stay numpy's, one call over all faces)."""
        cfg, o3d = self.config, self._o3d
        P = len(c)
        (cx, cy), (ux, uy) = c.T.tolist(), d.T.tolist()
        nx, ny = [-v for v in uy], ux                        # the face's normal ...
        for p in range(P):                                   # ... away from the sensor: body x axis
            if nx[p] * cx[p] + ny[p] * cy[p] < 0:
                nx[p], ny[p] = -nx[p], -ny[p]
        yaw = np.arctan2(ny, nx)
        both = np.concatenate([yaw, -yaw])                  # the body yaws and their inverses'
        cos2, sin2 = np.cos(both), np.sin(both)
        cos, sin = cos2[:P], sin2[:P]
        px, py = pts[:, 0].copy(), pts[:, 1].copy()        # contiguous: both transforms read them
        cols = np.array([cx, cy])[:, :, None]
        qx, qy = _to_body_columns(px, py, cols[0], cols[1], cos[:, None], sin[:, None])   # (P, N) each
        # the source: returns around the modelled rows of blocks (inner rows not modelled
        # would only pull the model)
        in_src = (qx > -cfg.footprint_margin) & (qx < self._src_depth) & (np.abs(qy) < self._src_half)
        # open3d's initial guesses: sensor -> body, the inverse of each body pose
        start = np.array([[[ci, -si, 0.0, -(co * x0 + sn * y0)], [si, ci, 0.0, sn * x0 - co * y0], _Z_ROW, _W_ROW]
                          for co, sn, ci, si, x0, y0 in zip(cos.tolist(), sin.tolist(), cos2[P:].tolist(),
                                                            sin2[P:].tolist(), cx, cy)])
        xyz = np.zeros((len(pts), 3))
        xyz[:, :2] = pts
        reg = o3d.pipelines.registration
        srcs, seen, model, kept = [], [], [], []
        for p in range(P):
            src = in_src[p].nonzero()[0]
            if len(src) < cfg.min_support:
                continue
            res = reg.registration_icp(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz[src])), self._target,
                                       cfg.max_correspondence, start[p], self._estimation, self._criteria)
            corr = np.asarray(res.correspondence_set)
            if len(corr) >= cfg.min_support:
                srcs.append(src)
                seen.append(src[corr[:, 0]])
                model.append(corr[:, 1])
                kept.append(p)
        if not kept:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0)
        # back to SE(2): with every point at z = 0, open3d's 3D solution may include a turn
        # about an in-plane axis (a mirror image in 2D); its final correspondences fix the
        # 2D pose exactly (one closed-form Kabsch step in the plane per face)
        count = [len(i) for i in seen]
        body = [(-(co * tx + sn * ty), sn * tx - co * ty, -y) for tx, ty, y, co, sn in
                _kabsch_2d_rows(pts[np.concatenate(seen)], self._model_2d[np.concatenate(model)], count)]
        bx, by, byaw = zip(*body)
        cos, sin = np.cos(byaw), np.sin(byaw)
        cols = np.array([bx, by])[:, :, None]
        qx, qy = _to_body_columns(px, py, cols[0], cols[1], cos[:, None], sin[:, None])
        cos, sin = cos.tolist(), sin.tolist()
        if cfg.centre_from_blocks:
            size = [len(i) for i in srcs]
            face, at = np.arange(len(kept)).repeat(size), np.concatenate(srcs)
            shift = self._centring_shift(qx[face, at], qy[face, at], [0, *itertools.accumulate(size[:-1])])
            bx = [x - sn * v for x, sn, v in zip(bx, sin, shift)]
            by = [y + co * v for y, co, v in zip(by, cos, shift)]
            qy -= np.array(shift)[:, None]                  # the slide is along the body's y axis
        # fitness over the returns inside the footprint (open3d's own also counts the wall
        # behind and the clutter around the pallet), but not just behind it: the scanner
        # never sees the back of the back blocks, and a wall there would pull the model in
        inside = (qx > -0.03) & (qx < PALLET_LENGTH - 0.03) & (np.abs(qy) < PALLET_WIDTH / 2 + 0.03)
        dist = np.empty(inside.shape)
        dist.fill(np.inf)
        dist[inside] = block_distance(qx[inside], qy[inside])
        good = dist < cfg.inlier_distance                   # (inf outside the footprint)
        n_in, n_good = np.add.reduce(inside, axis=1).tolist(), np.add.reduce(good, axis=1).tolist()
        sq = np.add.reduce(np.where(good, dist, 0.0) ** 2, axis=1).tolist()
        rows = [(x, y, -sn, co, ng / max(ni, 1), math.sqrt(q / max(ng, 1)))
                for x, y, co, sn, ni, ng, q in zip(bx, by, cos, sin, n_in, n_good, sq)
                if ni >= cfg.min_support and ng >= cfg.min_support]
        if not rows:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0)
        out = np.array(rows)
        return out[:, :2], out[:, 2:4], out[:, 4], out[:, 5]

    def _centre_on_blocks(self, src: np.ndarray, body: np.ndarray) -> np.ndarray:
        """One face (body pose (3,)) slid along its line by `_centring_shift` on the returns
        `src` (K, 2)."""
        qx, qy = _to_body_all(src, body[None])
        shift = self._centring_shift(qx[0], qy[0], [0])[0] if len(src) else 0.0
        c, s = np.cos(body[2]), np.sin(body[2])
        return np.array([body[0] - s * shift, body[1] + c * shift, body[2]])

    def _centring_shift(self, x: np.ndarray, y: np.ndarray, starts: list[int]) -> list[float]:
        """How far (P, a list) to slide each fitted face along its line (its body y axis) so that
        the blocks' returns among its ICP source are centred on the model's blocks; 0 where
        no block's returns are clean. `x`, `y` (M,): the faces' ICP sources one after the
        other, each in its face's body frame, face p's from `starts[p]` on (none empty).
        Point-to-point ICP pins the face line well but its position along the line only
        weakly (a few returns at the block edges pull it); the middle of each block's
        returns is symmetric even where real blocks are narrower than the model's (PDT's
        are)."""
        # returns on the face line within reach of each block (B, M); reach: inside the
        # neighbouring openings; then per block and face (segments of the sources): (B, P)
        sel = np.abs(x) < self.config.line_tol
        sel = sel & (y >= self._reach_lo) & (y <= self._reach_hi)
        lo = np.minimum.reduceat(np.where(sel, y, np.inf), starts, axis=1).T.tolist()      # (P, B)
        hi = np.maximum.reduceat(np.where(sel, y, -np.inf), starts, axis=1).T.tolist()
        count = np.add.reduceat(sel, starts, axis=1, dtype=np.intp).T.tolist()
        out = []
        for lo_p, hi_p, n_p in zip(lo, hi, count):          # a few faces and blocks: plain Python
            off, clean = [], 0
            for a, b, n, centre, wide, narrow in zip(lo_p, hi_p, n_p, *self._blocks_centring):
                if n >= 2 and narrow <= b - a <= wide:
                    off.append(0.5 * (a + b) - centre)
                    clean += 1
                else:
                    off.append(0.0)
            total = off[0]
            for v in off[1:]:                               # left to right, as numpy's row sum
                total += v
            out.append(total / max(clean, 1))
        return out

    # -- the beam-by-beam check of faces, vectorised over P proposals --------------------------
    def _check(self, beams: _Beams, c: np.ndarray, d: np.ndarray, fb: FaceBeams | None = None):
        """Per proposal (P,): share of block beams off the blocks, share of opening beams not
        passing behind, share of beams stopping in front, share of beams just beyond the ends
        on the face line, blocks seen, view angle (deg), possible (bool). `fb`: the faces'
        `face_beams(beams, c, d, _check_half, samples)`, where the caller has them."""
        cfg = self.config
        P = len(c)
        if fb is None:
            fb = face_beams(beams, c, d, self._check_half, cfg.samples)
        # every judged beam falls in one cell of a (P, region, state) table: region = which
        # block, opening or end band it crosses (0: not judged), state = 0 it goes behind the
        # face or has no return, 1 it ends on the face (|dr| < line_tol), 2 it stops in front
        key = self._codes3[self._edges.searchsorted(fb.t)]
        # grazing rays, impossible faces: not judged (a NaN denominator makes t NaN: region 0)
        key *= (fb.denom <= -0.1) & fb.possible[:, None]
        key += fb.dr < cfg.line_tol                          # (NaN: 0)
        key += fb.dr <= -cfg.line_tol
        key += np.arange(0, P * self._cells, self._cells)[:, None]
        table = np.bincount(key.ravel(), minlength=P * self._cells).reshape(P, -1)
        # every count the shares need, as sums of cells, in one product (small integers:
        # exact in floating point whatever the order of the sums)
        sums = table @ self._cell_sums
        num, den = sums[:, 0:8:2], sums[:, 1:8:2]
        np.maximum(den[:, 3], 1, out=den[:, 3])
        share = num / den
        B = len(self._face)
        # a block is seen where most of its visible beams end on it (a block hidden by
        # something in front is unknown): on >= max(1, (on + behind) / 2)
        n_seen = np.add.reduce(sums[:, 8:8 + B] >= np.maximum(sums[:, 8 + B:], 1), axis=1)
        block_miss, open_miss = 1.0 - share[:, 0], 1.0 - share[:, 1]
        front_frac, beyond_on, n_open = share[:, 2], share[:, 3], sums[:, 3]
        view = np.degrees(np.arccos(np.minimum(np.maximum(-fb.cn / np.hypot(c[:, 0], c[:, 1]), -1.0), 1.0)))
        missing = B - n_seen
        ok = fb.possible & (n_seen >= cfg.min_blocks) & (n_open > 0) & (view <= cfg.max_view_deg)
        return block_miss, open_miss, front_frac, beyond_on, missing, view, ok

    def block_widths(self, beams: _Beams, c: np.ndarray, d: np.ndarray, fb: FaceBeams | None = None) -> np.ndarray:
        """(P, B) width along each face of its returns on the line around each block (NaN:
        fewer than two; `segments.block_runs`), every beam over the face judged (not
        `samples`: a block is a few beams wide). Each return is placed along the face where
        it lies, not where its ray meets the line, so the side of a block seen obliquely
        does not widen it. `fb`: the faces' `face_beams(beams, c, d, _width_half, 512)`,
        where the caller has them."""
        cfg = self.config
        if fb is None:
            fb = face_beams(beams, c, d, self._width_half, 512)
        on = (np.abs(fb.dr) < cfg.width_tol) & (fb.denom < -0.1) & fb.possible[:, None]
        return block_runs(fb.t + fb.dr * fb.along, on, self._face, cfg.width_reach)

    def _wide_cost(self, beams: _Beams, c: np.ndarray, d: np.ndarray, fb: FaceBeams | None = None) -> np.ndarray:
        """Block-width evidence, cm per face: how much the narrowest seen block of the face
        is wider than `wide_above`. PDT's Class2 look-alikes have three 12-14 cm blocks,
        PDT's pallet ~9 cm ones, the simulator EUR's 10 / 14.5 / 10 cm: the narrowest
        block tells them apart without punishing EUR's wide middle block."""
        w = self.block_widths(beams, c, d, fb)
        narrowest = np.fmin.reduce(w, axis=1)                  # NaN: no block measured
        return np.where(np.isfinite(narrowest), np.maximum(narrowest - self.config.wide_above, 0.0), 0.0) / 0.01

    def _ahead_cost(self, beams: _Beams, c: np.ndarray, d: np.ndarray) -> np.ndarray:
        """A row of blocks one block spacing (0.53 m) in front of the face, per block beyond
        one (`segments.inner_row_cost`): the face is then an inner 800 row of a pallet,
        e.g. of one that shows the sensor its 1200 side (PDT's Class2 look-alikes)."""
        seen = np.add.reduce(self._probe_hits(beams, c, d, self._ahead_offsets)[0], axis=1)
        return np.maximum(seen - 1, 0) / (len(self._ahead_centres) - 1)

    def _row_costs(self, beams: _Beams, c: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per face: the `ahead` cost (`_ahead_cost`) and the two costs of the pallet behind
        the face (`segments.behind_costs`: its inner row's places seen empty, and no return
        at any place of the inner and back rows), all from one probe of the scan."""
        if len(c) == 0:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        hit, qx, qy = self._probe_hits(beams, c, d, self._row_offsets)
        B = len(self._ahead_centres)
        ahead = np.maximum(np.add.reduce(hit[:, :B], axis=1) - 1, 0) / (B - 1)
        behind = (slice(None), slice(B, None))
        empty, no_inner = behind_costs(hit[behind], qx.reshape(hit.shape)[behind].ravel(),
                                       qy.reshape(hit.shape)[behind].ravel(), beams.ranges, beams.angle_min,
                                       beams.inc, beams.full_circle, self.config.ahead_radius,
                                       self.config.max_range)
        return ahead, empty, no_inner

    def _probe_hits(self, beams: _Beams, c: np.ndarray, d: np.ndarray, offsets: tuple[np.ndarray, np.ndarray]):
        """`segments.probe_hits` on the scan's points (sorted once, when first asked)."""
        if beams.by_x is None:
            beams.by_x = sort_by_x(beams.pts)
        return probe_hits(beams.by_x, c, d, offsets, self.config.ahead_radius)

    def _residual(self, beams, c, d, block_miss, open_miss, front_frac, beyond_on, missing, view, ok):
        cfg = self.config
        res = (cfg.w_block * block_miss + cfg.w_missing * missing + cfg.w_open * open_miss + cfg.w_front * front_frac
               + cfg.w_beyond * beyond_on + cfg.w_view * np.maximum(view - cfg.view_soft_deg, 0.0) / 10.0)
        return np.where(ok & np.isfinite(res), res, np.inf)

    def _suppress(self, score, c, d) -> list[Detection]:
        """One detection per face, as in `lines` (`segments.suppress_faces`): an inner row
        fitted behind a face merges into it, then overlapping faces keep the best. (An unfit
        face scores 0, never NaN.)"""
        return [Detection(score=s, x=x, y=y, yaw=yaw)
                for s, x, y, yaw in suppress_faces(score, c, d, self.config.nms_radius)]


def _cell_sums(B: int) -> np.ndarray:
    """(cells, 8 + 2B) 0/1 matrix: the beam check's (region, state) table times it gives, per
    face, the numerator and denominator of each share in turn (blocks' on / on + behind,
    openings' behind / all, in front / all judged but the end bands, end bands' on / all),
    then each block's on, then each block's behind count. Regions: 0 not judged, 1..B
    blocks, B + 1 openings, B + 2 end bands; states 0 behind, 1 on, 2 in front."""
    W = np.zeros((B + 3, 3, 8 + 2 * B))
    blocks, opening, beyond = slice(1, B + 1), B + 1, B + 2
    W[blocks, 1, 0] = 1
    W[blocks, :2, 1] = 1
    W[opening, 0, 2] = 1
    W[opening, :, 3] = 1
    W[blocks, 2, 4] = W[opening, 2, 4] = 1
    W[1:B + 2, :, 5] = 1
    W[beyond, 1, 6] = 1
    W[beyond, :, 7] = 1
    for k in range(B):
        W[1 + k, 1, 8 + k] = W[1 + k, 0, 8 + B + k] = 1
    out = W.reshape(3 * (B + 3), -1)
    out.flags.writeable = False
    return out


def face_beams_pair(beams, c: np.ndarray, d: np.ndarray, first: tuple[float, int],
                    second: tuple[float, int]) -> tuple[FaceBeams, FaceBeams]:
    """`segments.face_beams(beams, c, d, half_width, samples)` for the two (half_width,
    samples) settings `first` and `second` of the same (finite) faces, element for element
    the same numbers: what is one number per face in plain Python floats (a few faces:
    + - * / round as numpy's; arctan2 stays numpy's, one call), then every per-beam
    formula once over both settings' beams side by side."""
    (h1, s1), (h2, s2) = first, second
    nb = beams.n
    (cx, cy), (dx, dy) = c.T.tolist(), d.T.tolist()
    n0, n1, cn, cd, ex, ey = [], [], [], [], [], []
    for x, y, u, v in zip(cx, cy, dx, dy):
        k = u * y - v * x                               # (n . c) for n = (-dy, dx)
        f = -1.0 if k > 0 else 1.0                      # the normal points towards the sensor
        n0.append(v * -f)
        n1.append(u * f)
        cn.append(-abs(k))
        cd.append(u * x + v * y)
        for h in (-h1, h1, -h2, h2):                    # both ends of both settings
            ex.append(x + h * u)
            ey.append(y + h * v)
    ia = beam_offsets(np.arctan2(ey, ex), beams).tolist()
    lo, span, possible = ([], []), ([], []), ([], [])
    for p, k in enumerate(cn):
        for j in (0, 1):
            a, b = ia[4 * p + 2 * j], ia[4 * p + 2 * j + 1]
            i0, i1 = math.floor(min(a, b)), math.ceil(max(a, b))
            possible[j].append(k < -0.05 and i1 - i0 < nb // 2 and i1 >= 0 and i0 < nb)
            i0 = min(max(i0, 0), nb - 1)
            lo[j].append(i0)
            span[j].append(min(max(i1, 0), nb - 1) - i0)
    S1, S2 = int(min(s1, max([0, *span[0]]) + 1)), int(min(s2, max([0, *span[1]]) + 1))
    # per-face columns as contiguous (P, 1) arrays (a strided column costs numpy more)
    q1, q2, n0, n1, dx, dy, cn, cd = np.array([[v / max(S1 - 1, 1) for v in span[0]],
                                               [v / max(S2 - 1, 1) for v in span[1]], n0, n1, dx, dy, cn, cd])[:, :, None]
    lo1, lo2 = np.array(lo)[:, :, None]
    idx = np.empty((len(c), S1 + S2), int)
    idx[:, :S1] = np.arange(S1) * q1
    idx[:, S1:] = np.arange(S2) * q2
    idx[:, :S1] += lo1
    idx[:, S1:] += lo2
    denom, r_line, t, dr, along = beam_terms(beams, idx, n0, n1, cn, cd, dx, dy)
    n, cn, possible = np.concatenate([n0, n1], axis=1), cn[:, 0], np.array(possible)
    a, b = slice(None, S1), slice(S1, None)
    return (FaceBeams(n, cn, possible[0], idx[:, a], denom[:, a], r_line[:, a], t[:, a], dr[:, a], along[:, a]),
            FaceBeams(n, cn, possible[1], idx[:, b], denom[:, b], r_line[:, b], t[:, b], dr[:, b], along[:, b]))


def _to_body_all(pts: np.ndarray, body: np.ndarray, cos: np.ndarray | None = None,
                 sin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) in each of P body frames (P, 3): x and y, (P, N) each. `cos`, `sin`:
    of the yaws, where the caller has them."""
    if cos is None:
        cos, sin = np.cos(body[:, 2]), np.sin(body[:, 2])
    return _to_body_columns(pts[:, 0], pts[:, 1], body[:, :1], body[:, 1:2], cos[:, None], sin[:, None])


def _to_body_columns(px, py, bx, by, c, s) -> tuple[np.ndarray, np.ndarray]:
    """`_to_body_all` from the points' x and y (N,) and the poses' x, y, cos and sin as
    (P, 1) columns (contiguous ones: numpy broadcasts a strided column about twice as
    slowly)."""
    dx = px - bx
    dy = py - by
    return c * dx + s * dy, c * dy - s * dx


def _kabsch_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The proper rigid motion (x, y, yaw) that best maps points a (K, 2) onto b (K, 2)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    h = (a - ca).T @ (b - cb)
    yaw = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = np.cos(yaw), np.sin(yaw)
    t = cb - np.array([[c, -s], [s, c]]) @ ca
    return np.array([t[0], t[1], yaw])


def _kabsch_2d_grouped(a: np.ndarray, b: np.ndarray, group: np.ndarray, n: int) -> np.ndarray:
    """`_kabsch_2d` of each group of point pairs (a[k], b[k]) with `group` k in 0..n-1, all
    at once: (n, 3)."""
    order = group.argsort(kind="stable")                # each group's pairs together, in point order
    return np.array([r[:3] for r in _kabsch_2d_rows(a[order], b[order], np.bincount(group, minlength=n).tolist())])


def _kabsch_2d_rows(a: np.ndarray, b: np.ndarray, count: list[int]) -> list[tuple]:
    """`_kabsch_2d` of consecutive groups of point pairs (a[k], b[k]), `count[g]` pairs in
    group g, as rows (x, y, yaw, cos yaw, sin yaw). The sums are `np.bincount`'s (in point
    order), of the four columns [a, b] together: bin 4 * group + column; the per-group rest
    is plain Python floats."""
    n = len(count)
    key = (np.arange(0, 4 * n, 4).repeat(count)[:, None] + _COLUMNS).ravel()
    ab = np.concatenate([a, b], axis=1)
    mean = np.bincount(key, ab.ravel(), 4 * n).reshape(n, 4) / np.array(count, np.float64)[:, None]  # ca | cb
    dab = ab - mean.repeat(count, axis=0)
    # the products da_i * db_j in the order h00 h01 h10 h11
    h = np.bincount(key, (dab[:, :2, None] * dab[:, None, 2:]).ravel(), 4 * n).reshape(n, 4).tolist()
    yaw = np.arctan2([h01 - h10 for _, h01, h10, _ in h], [h00 + h11 for h00, _, _, h11 in h])
    c, s = np.cos(yaw).tolist(), np.sin(yaw).tolist()
    return [(m2 - (ck * m0 - sk * m1), m3 - (sk * m0 + ck * m1), y, ck, sk)
            for (m0, m1, m2, m3), ck, sk, y in zip(mean.tolist(), c, s, yaw.tolist())]


_COLUMNS = np.arange(4)
_Z_ROW, _W_ROW = [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]           # the last rows of a planar 4 x 4 pose


def _inverse_all(p: np.ndarray, cos: np.ndarray | None = None, sin: np.ndarray | None = None) -> np.ndarray:
    """`_inverse` of each pose of (P, 3) (`cos`, `sin`: of the yaws, where the caller has
    them)."""
    if cos is None:
        cos, sin = np.cos(p[:, 2]), np.sin(p[:, 2])
    out = np.empty_like(p)
    out[:, 0] = -(cos * p[:, 0] + sin * p[:, 1])
    out[:, 1] = sin * p[:, 0] - cos * p[:, 1]
    out[:, 2] = -p[:, 2]
    return out


def _se2_matrices(p: np.ndarray) -> np.ndarray:
    """`_se2_matrix` of each pose of (P, 3): (P, 4, 4)."""
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    T = np.zeros((len(p), 4, 4))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, :2, 3] = p[:, :2]
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    return T


def _inverse(p: np.ndarray) -> np.ndarray:
    c, s = np.cos(p[2]), np.sin(p[2])
    return np.array([-(c * p[0] + s * p[1]), s * p[0] - c * p[1], -p[2]])


def _se2_matrix(p: np.ndarray) -> np.ndarray:
    c, s = np.cos(p[2]), np.sin(p[2])
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = p[:2]
    return T
