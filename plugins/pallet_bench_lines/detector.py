"""The line-segment detector: find the block/opening pattern of a EUR pallet face.

Steps per scan (docs/detectors.md draws them):
1. cluster the returns at range jumps and gaps (adaptive breakpoints);
2. take each cluster's point nearest the sensor as a possible block (on the face line
   whether the block is seen square on or obliquely);
3. every pair of them spaced like two blocks of the face model (800 face: 0.35 m or
   0.70 m between block centres) proposes a face line;
4. each proposal is checked beam by beam against the model: beams that should hit a
   block must end on the face line, beams through an opening must pass behind it, and
   nothing may stand in front of the face; the best proposals are refitted (a Huber line
   through the block returns, the centre from the block edges) and checked again;
5. the refined faces' blocks are measured: widths unlike both a pallet's profiles (the
   model's and PDT's alike 8-9 cm blocks) are one more feature, and another row of blocks
   one block spacing in front of the face (the face is then a pallet's inner row, or the
   800 row of a pallet showing its 1200 side) is another, and such an inner row is
   reported only if the row in front of it is seen within `max_view_deg` (`inner_view`);
   behind the face, the pallet's inner row seen empty at a block's place, or no return
   at any place of the inner and back rows (three things in a row with nothing behind:
   box rows, rack uprights) are two more (`segments.behind_costs`, shared with `icp`);
6. the score is a logistic of the check's features (weights fitted by
   `python -m pallet_bench_lines.fit`);
7. a face with a twin one block aside on its line, nearly as good, whose blocks have more
   returns a row of blocks behind them takes the twin's pose (`aside_margin`); overlapping
   faces keep the best.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from pallet_bench.detection import Detection
from pallet_bench.pallet import (
    BLOCK_DEPTH,
    FACE_800,
    FACE_1200,
    FaceModel,
)
from pallet_bench.scan import Scan
from pallet_bench.segments import (
    beam_offsets,
    behind_costs,
    behind_offsets,
    block_centres,
    block_pair_proposals,
    blocks_ahead,
    both_ends,
    breakpoint_array,
    face_beams,
    face_regions,
    front_view_deg,
    inner_row_cost,
    is_full_circle,
    nearest_index,
    point_ranges,
    probe_hits,
    roll_seam,
    sort_by_x,
    suppress_faces,
)

DEFAULT_THRESHOLD = 0.5
MIN_SCORE = 1e-3        # faces scoring below this are dropped before the overlap suppression
OUTSIDE_BAND = 0.05     # metres beyond each end of the face that the check looks at
FACE_MODELS = {"800": FACE_800, "1200": FACE_1200}
# the check's features, in `_features` column order; the residual is sum(w_<name> * feature)
FEATURES = ("block", "open", "front", "rms", "missing", "beyond", "view", "absent", "inner", "widths", "ahead",
            "inner_empty", "no_inner")


@dataclass
class LinesConfig:
    """Settings of the `lines` detector (`--set key=value`). Lengths in metres."""

    faces: tuple[str, ...] = ("800",)   # face models to report: "800" (PDT, simulator), "1200"
    max_range: float = 8.0              # ignore returns further than this
    jump_min: float = 0.10              # breakpoint: smallest gap that always splits a cluster
    jump_ratio: float = 3.0             # breakpoint: or this many beam spacings at that range
    block_min: float = 0.03             # shortest cluster taken for a block (oblique views, far away)
    block_slack: float = 0.04           # a block cluster may be this much longer than the block
    spacing_tol: float = 0.08           # tolerance on the distance between two block centres
    line_tol: float = 0.04              # a beam "ends on the face line" within this distance
    edge_margin: float = 0.008          # beams this close to a block edge are not judged
    long_clusters: bool = True          # also propose from longer clusters' nearest points
    min_blocks: int = 2                 # blocks that must be seen (a block may be hidden or cut off)
    # The residual's weights and score_offset are a logistic regression (score = P(pallet))
    # fitted on PDT #train and sim:standard, 3:1, with the settings above and below:
    #   python -m pallet_bench_lines.fit --dataset "pdt:../shared/datasets/pdt#train" \
    #       --dataset sim:standard --shares 3,1
    # (the hypotheses depend on the weights: these are a second round of that command,
    # run with the first round's weights (refitted 2026-12-13 when `widths` came in); a
    # third round changes them by < 0.02). `w_ahead` came later and was chosen alone, the
    # rest held: python -m pallet_bench_lines.tune --dataset "pdt:../shared/datasets/pdt#train" \
    #   --grid w_ahead=0,1,1.5,2,2.5,3,4,8  (AP 0.950 -> 0.955, accuracy 0.968 -> 0.976;
    # refitting every weight with it in the fit lowered #train AP to 0.923: log-loss is not AP).
    # Then max_refine 8 -> 12 and w_widths 0.164 -> 0.08 by the same tune on #train
    #   (--grid max_refine=8,12 --grid w_widths=0.164,0.08,0: AP 0.955 -> 0.962, accuracy
    #   0.976 -> 0.980; sim:standard AP 0.899 -> 0.901)
    w_block: float = 4.391              # residual weight: block beams not on the line
    w_open: float = 7.869               # residual weight: opening beams not passing behind
    w_front: float = 12.565             # residual weight: beams stopping in front of the face
    w_rms: float = 1.515                # residual weight: rms line residual per centimetre
    w_missing: float = 2.558            # residual weight: per model block not seen
    w_beyond: float = 1.568             # residual weight: beams just beyond the face ending on its line
    w_view: float = 0.861               # residual weight: per 10 deg of view angle above view_soft_deg
    w_absent: float = 5.244             # residual weight: per model block whose beams pass behind it
    w_inner: float = 0.520              # residual weight: share of opening beams ending inside the body
    w_widths: float = 0.08              # residual weight: per cm the blocks' widths miss the nearest profile
    w_ahead: float = 2.0                # residual weight: blocks beyond one with another block 0.53 m in front, per block
    # the pallet behind the face (`segments.behind_costs`, as in `icp`): the best mean AP of
    # PDT #train, sim:standard and sim:hard of `python -m pallet_bench_lines.tune --dataset D
    #   --grid w_inner_empty=0,1,2,3,4,6,8 --grid w_no_inner=0,1,2,3,4` (docs/detectors.md)
    w_inner_empty: float = 8.0          # residual weight: per block whose inner-row place is seen empty
    w_no_inner: float = 4.0             # residual weight: no return at any place of the inner and back rows
    ahead_radius: float = 0.06          # a return this close to where that block would be counts
    inner_view: bool = True             # a face with a row ahead is reported only if that row is seen within max_view_deg
    # a face's twin one block aside on its line (within this residual of it) whose blocks have
    # more returns one row behind them gives the face its pose (0: off; `_block_aside`)
    aside_margin: float = 1.0
    width_tol: float = 0.015            # block widths within this of a profile's cost nothing
    alike_block: float = 0.082          # the second profile: every block this wide (PDT's pallets at scan height)
    view_soft_deg: float = 50.0         # view angle (ray to the face vs its normal) that starts to cost
    max_view_deg: float = 72.0          # faces seen more obliquely than this are not reported
    score_offset: float = 5.404         # logistic: residual at which the score is 0.5
    score_scale: float = 1.0            # logistic: residual per e-fold of the odds
    nms_radius: float = 0.4             # faces closer than this keep only the best
    max_refine: int = 12                # proposals refined per face model and scan (the best ones)
    refine_iterations: int = 1          # refit rounds per refined proposal
    refine_margin: float = 10.0         # only proposals with a residual below score_offset + this are refined
    samples: int = 64                   # beams judged per proposal (spread over the face)

    def __post_init__(self):
        bad = [f for f in self.faces if f not in FACE_MODELS]
        if bad or not self.faces:
            raise ValueError(f"faces must be a subset of {sorted(FACE_MODELS)}, got {self.faces}")
        checks = [
            (min(self.max_range, self.jump_min, self.jump_ratio, self.block_min, self.spacing_tol,
                 self.line_tol, self.score_scale, self.nms_radius) > 0,
             "max_range, jump_min, jump_ratio, block_min, spacing_tol, line_tol, score_scale and nms_radius must be > 0"),
            (min(self.block_slack, self.edge_margin, self.ahead_radius, self.width_tol, self.alike_block,
                 self.refine_margin) >= 0,
             "block_slack, edge_margin, ahead_radius, width_tol, alike_block and refine_margin must be >= 0"),
            (self.aside_margin >= 0, "aside_margin must be >= 0 (0 turns the check off)"),
            (1 <= self.min_blocks <= 3, "min_blocks must be 1, 2 or 3 (a face has three blocks)"),
            (self.samples >= 8, "samples must be >= 8 (beams judged per face)"),
            (self.max_refine >= 1 and self.refine_iterations >= 0, "max_refine must be >= 1, refine_iterations >= 0"),
            (0 <= self.view_soft_deg <= self.max_view_deg <= 90, "need 0 <= view_soft_deg <= max_view_deg <= 90"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)



class LinesDetector:
    """`detect(scan)`: the pallet faces in one scan (see the module docstring)."""

    def __init__(self, config: LinesConfig | None = None):
        self.config = config or LinesConfig()
        self._models = [FACE_MODELS[f] for f in self.config.faces]
        cfg = self.config
        self._weights = np.array([getattr(cfg, "w_" + f) for f in FEATURES])
        # the residual beyond which a face scores below MIN_SCORE (with 0.01 to spare for
        # rounding), when `widths`, `ahead` and the costs behind can only raise it
        self._prune_residual = np.inf
        if min(cfg.w_widths, cfg.w_ahead, cfg.w_inner_empty, cfg.w_no_inner) >= 0:
            self._prune_residual = cfg.score_offset + cfg.score_scale * np.log(1 / MIN_SCORE - 1) + 0.01

    def detect(self, scan: Scan) -> list[Detection]:
        cfg = self.config
        if scan.beams < 3:
            return []
        with np.errstate(all="ignore"):   # NaN ranges and parallel rays are expected here
            return self._detect(_Beams(scan, cfg.max_range).cluster(cfg.jump_min, cfg.jump_ratio))

    def _detect(self, beams: "_Beams") -> list[Detection]:
        cfg = self.config
        scores, cs, ds = [], [], []
        for model in self._models:
            c, d, feats, ok = self._candidates(beams, model, prune=True)
            res = np.where(ok, feats @ self._weights, np.inf)
            score = 1.0 / (1.0 + np.exp((res - cfg.score_offset) / cfg.score_scale))
            # hopeless hypotheses (score < 0.001) are not worth the suppression's loops
            keep = score >= MIN_SCORE
            c, d = self._block_aside(beams, model, c[keep], d[keep], res[keep])
            scores.append(score[keep]), cs.append(c), ds.append(d)
        if len(scores) == 1:        # one face model (the default): nothing to join
            return self._suppress(scores[0], cs[0], ds[0])
        return self._suppress(np.concatenate(scores), np.concatenate(cs), np.concatenate(ds))

    def _candidates(self, beams: "_Beams", model: FaceModel, prune: bool = False):
        """The refined face hypotheses of one model: centres (K, 2), directions (K, 2), their
        features (K, F) and whether each is possible (K,). (Also what `fit` learns from.)
        `prune`: leave `widths`, `ahead` and the costs behind at 0 where the face scores below MIN_SCORE
        without them (they only add to its residual), for `_detect`, which drops those."""
        cfg = self.config
        c, d = self._proposals(beams, model)
        if len(c) == 0:
            return _no_candidates()
        res = self._check(beams, model, c, d)
        order = res.argsort(kind="stable")
        order = order[res[order] < cfg.score_offset + cfg.refine_margin]
        # proposals of one face converge under refinement: refine only the best of them,
        # at least 10 cm apart (a few dozen: Python floats beat numpy calls)
        picked: list[int] = []
        px: list[float] = []            # the picked ones' x and y
        py: list[float] = []
        for k, (x, y) in enumerate(c[order].tolist()):
            if len(picked) == cfg.max_refine:
                break
            for xj, yj in zip(px, py):
                ex, ey = x - xj, y - yj
                if ex * ex + ey * ey < 0.01:
                    break
            else:
                picked.append(k), px.append(x), py.append(y)
        if not picked:
            return _no_candidates()
        sel = order[picked]
        c, d = c[sel], d[sel]
        for _ in range(cfg.refine_iterations):
            c2, d2, valid = self._refine(beams, model, c, d)
            c, d = np.where(valid[:, None], c2, c), np.where(valid[:, None], d2, d)
        feats, ok = self._features(beams, model, c, d)
        live = np.arange(len(c))
        if prune:
            live = (ok & (feats @ self._weights <= self._prune_residual)).nonzero()[0]
        # the block widths need every beam on the face: measured on the refined few only
        feats[live, WIDTHS] = self._widths(beams, model, c, d, live)
        # and so does the look ahead of the face: a row of blocks in front of it (one stray
        # return ahead of one block is chance, clutter; two or more make a row)
        if len(live):
            feats[live, AHEAD] = inner_row_cost(beams.valid_xy, c[live], d[live], model,
                                                cfg.ahead_radius, beams.by_x)
            if cfg.w_inner_empty or cfg.w_no_inner:
                # and behind it: a pallet's inner blocks, seen beside or through the face
                hit, qx, qy = probe_hits(beams.by_x, c[live], d[live], behind_offsets(model), cfg.ahead_radius)
                feats[live, INNER_EMPTY], feats[live, NO_INNER] = behind_costs(
                    hit, qx, qy, beams.ranges, beams.angle_min, beams.inc, beams.full_circle, cfg.ahead_radius,
                    cfg.max_range)
        if cfg.inner_view:
            # a face with a row of blocks in front of it is an inner row: the pallet's face is
            # that row, so it is reported only where that face could be, seen within
            # max_view_deg (PDT's Class2 pallets showing their 1200 side: the inner 800 rows
            # are seen at 58-71 deg, the outer one they stand behind at 70-82 deg)
            rows = live[feats[live, AHEAD] > 0]
            if len(rows):
                ok[rows] &= front_view_deg(c[rows], d[rows], model.row_spacing) <= cfg.max_view_deg
        return c, d, feats, ok

    # -- proposals: pairs of block-sized clusters spaced like two blocks of the model ---------
    def _proposals(self, beams: "_Beams", model: FaceModel):
        cfg = self.config
        _, _, centres, widths = _block_bounds(model)
        ext, count, nearest = beams.extent, beams.count, beams.nearest
        # a block seen obliquely shows its front and one side: up to the block's diagonal
        longest = np.hypot(widths.max(), BLOCK_DEPTH) + cfg.block_slack
        keep = (ext >= cfg.block_min) & (ext <= longest) & (count >= 2)
        if cfg.long_clusters:
            # a block joined to a surface behind it (deck boards seen at scan height, a wall):
            # its corner nearest the sensor still marks the face line
            keep |= (ext > longest) & (count >= 2)
        # the point nearest the sensor lies on the face line whether a block is seen square
        # on or obliquely (then its side shows too, and the centroid moves off the face)
        return block_pair_proposals(nearest[keep], centres, cfg.spacing_tol, cfg.max_view_deg)

    # -- the beam-by-beam model check, vectorised over P proposals ---------------------------
    def _check(self, beams: "_Beams", model: FaceModel, c: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Residual (P,) of each face hypothesis (inf = impossible): the weighted features."""
        feats, ok = self._features(beams, model, c, d)
        return np.where(ok, feats @ self._weights, np.inf)

    def _features(self, beams: "_Beams", model: FaceModel, c: np.ndarray, d: np.ndarray):
        """Features (P, F) of each face hypothesis (centre c, direction d; `FEATURES` names
        them) and whether it is possible at all (P,).

        Each beam over the face is put in one cell of a (P, region, state) table: region =
        which block or opening of the model it crosses (or none, near an edge), state = it
        ends on the face line, in front of it, or behind it (no return counts as behind).
        The residual is read off that table. Call inside np.errstate(all="ignore")."""
        cfg = self.config
        P = len(c)
        fb = face_beams(beams, c, d, model.width / 2 + 0.05, cfg.samples)
        cn, possible, denom, t, dr = fb.cn, fb.possible, fb.denom, fb.t, fb.dr
        # state: 0 on the line, 1 in front, 2 behind / no return, 3 behind but within the
        # pallet's depth (1.25 m, perpendicular to the face); `rise` is minus the depth behind
        # the face line (dr * denom, not dr * -denom: the sign spares a pass over the beams)
        rise = dr * denom
        on = np.abs(dr) < cfg.line_tol
        # the state as int8 arithmetic, cheaper than three nested np.where: not on the line,
        # 2 - (in front, dr <= -line_tol) + (within the depth); a judged beam (denom <= -0.1)
        # in front has rise > 0, so at most one of the two applies, and the states are those
        # above; on the not-judged ones (region 0, no sum reads its cells) it stays in 0..3
        state = ((rise < -cfg.line_tol) & (rise > -1.25)).view(np.int8)
        state -= (dr <= -cfg.line_tol).view(np.int8)
        state += 2
        state *= (~on).view(np.int8)
        lookup, nreg = _regions(model, cfg.edge_margin)
        cells = nreg * 4
        # the cell: region * 4 (the cell of state 0), 0 (not judged) for grazing rays and
        # impossible faces (a NaN ray, of a NaN face, is region 0 either way; a judged ray,
        # denom <= -0.1, meets the line within 10 |cn| of the sensor: its t is metres)
        key = lookup(t)
        key *= denom <= -0.1
        if not np.logical_and.reduce(possible):     # (rare: spares a (P, S) pass when all are)
            key *= possible[:, None]
        # + the state, + each face's first cell (in place: see segments.face_beams)
        key += state
        key += _first_cells(P, cells)
        key = key.ravel()
        # every count below is a sum of (region, state) cells: one product with a 0/1 matrix
        sums, blocks_on = _table_sums(model)
        # (sums by rows, S[k] one sum over all faces: numpy walks a (P, 3) column block three
        # numbers at a time, a (3, P) row block in one go)
        S = sums.T @ np.bincount(key, minlength=P * cells).reshape(P, cells).T
        # (no-return beams have NaN depths: only on-line ones, always finite, may enter the product)
        rise *= rise                 # now its square (in place: see segments.face_beams)
        perp2 = np.bincount(key, weights=np.where(on, rise, 0.0).ravel(),
                            minlength=P * cells).reshape(P, cells) @ blocks_on
        B = len(model.blocks)
        on_j, vis_j, behind_j = S[:B], S[B:2 * B], S[2 * B:3 * B]             # (B, P)
        no, on_blk = S[3 * B + 1], S[3 * B + 7]       # opening beams judged, block beams on the line
        # (ufunc reductions here and below, not the ndarray methods: their Python layer costs
        # more than these small sums)
        # a block hidden behind something (beams stopping in front) is unknown, not missing;
        # seen: most of its visible beams on the line, at least one (so vis_j > 0: it counts them)
        nseen = np.add.reduce(on_j >= np.maximum(1, 0.5 * vis_j), axis=0)
        # seen nearly edge-on, rows of blocks of other things mimic a face (and PDT's labels
        # stop at ~70 deg): a view angle above view_soft_deg costs, above max_view_deg rules out
        view = np.degrees(np.arccos(np.minimum(-cn / np.hypot(c[:, 0], c[:, 1]), 1.0)))
        # the shares, one division for all (numerator and denominator rows of S): block beams
        # on the line, opening beams behind, beams in front, beyond the ends on the line, and
        # opening beams within the pallet's depth
        num, den = _ratio_rows(B)
        R = S[num] / np.maximum(S[den], _RATIO_FLOOR)
        # features as rows (F, P), contiguous, then one copy as (P, F) rows
        feats = np.zeros((len(FEATURES), P))   # `widths`, `ahead`: filled in by `_candidates`
        # block, open = 1 - R[:2], front, beyond, inner = R[2:] (below), in one pass: -1 * R + 1
        # is 1 - R and 1 * R + 0 is R, number for number (shares of counts are never -0)
        feats[_RATIO_ROWS] = _RATIO_SIGN * R + _RATIO_BASE
        feats[3] = np.sqrt(perp2 / on_blk) / 0.01              # rms, per cm
        feats[4] = B - nseen                                   # missing
        # the face ends at its outer blocks: a surface continuing on the line beyond them
        # (a row of boxes, a wall) is less likely a pallet: `beyond`, R[3]
        feats[6] = np.maximum(view - cfg.view_soft_deg, 0.0) / 10.0
        # a block whose beams pass behind the face line is contradicted (something else, or
        # the face placed one block off), not merely unseen: hidden blocks stop beams in front
        feats[7] = np.add.reduce((behind_j > on_j) & (behind_j >= 2), axis=0)   # absent
        # the pallet's body behind the face (`inner`, R[4]): opening beams that end within its
        # depth (the inner blocks, seen through the openings when the face is oblique) vs. a
        # row of boxes or posts with open space or a far wall behind its gaps
        ok = possible & (nseen >= cfg.min_blocks) & (no > 0) & np.logical_and.reduce(np.isfinite(feats), axis=0) \
            & (view <= cfg.max_view_deg)
        feats = feats.T.copy()
        return feats, ok

    # -- block widths: pallet-like rows of three things show other blocks than a pallet's ----
    def _widths(self, beams: "_Beams", model: FaceModel, c: np.ndarray, d: np.ndarray,
                rows: np.ndarray | None = None) -> np.ndarray:
        """Centimetres (K,) by which the measured block widths of K faces miss the nearer of
        two profiles, summed over the blocks, each beyond `width_tol`: the face model's own
        widths (EUR 800: 10 / 14.5 / 10 cm, what the simulator renders) and every block
        `alike_block` wide (PDT's pallets show three alike 8-9 cm blocks at scan height). The
        pallet-like objects of PDT's Class2 scans show 11-14 cm blocks, the middle one
        between the two. A block's width is the span along the face of the returns'
        projections (its visible side projects onto its edge, so oblique views do not widen
        it) of the run of consecutive on-line beams through it; a block counts as narrow
        only where both its edges are clean (the next beams pass behind the face), not
        where it is cut off, hidden or unseen. `rows` (indices): measure only those faces
        (their beams are sampled as among all K). Call inside np.errstate(all="ignore")."""
        cfg = self.config
        if rows is not None and len(rows) == 0 or len(c) == 0:
            return np.zeros(0)
        cz, u = c[:, 0] + 1j * c[:, 1], d[:, 0] + 1j * d[:, 1]
        beam, _ = _window(beams, cz, u, model.width / 2 + 0.05, 4 * cfg.samples, rows)
        if rows is not None:
            cz, u, c, d = cz[rows], u[rows], c[rows], d[rows]
        # the beams' points in face coordinates: real = along the face, imag = off the line
        # (positive on the side of u's left normal; the sensor's side is the sign of -c . n)
        w = (beams.z[beam] - cz[:, None]) * np.conj(u)[:, None]
        side = np.sign(c[:, 0] * d[:, 1] - c[:, 1] * d[:, 0])[:, None]    # +1: sensor on the left
        dist = w.imag * side                                # > 0: in front of the line
        on = np.abs(dist) < cfg.line_tol                     # NaN (no return): False
        behind = ~(dist > -cfg.line_tol)                     # behind the line, or no return
        iv = _intervals(model)
        width, clean = block_widths(w.real, on, behind, iv, 0.5 * model.opening - 0.02)
        err = width[None] - _profiles(model, cfg.alike_block)[:, None, :]          # (2, K, B)
        err = np.where(err < 0, np.where(clean, -err, 0.0), err)   # narrow counts only when clean
        miss = np.add.reduce(np.fmax(err - cfg.width_tol, 0.0), axis=2)   # fmax: NaN (a block not measured) costs 0
        return np.minimum.reduce(miss, axis=0) / 0.01

    # -- refinement: robust line through the block returns, centre from the block edges ------
    def _refine(self, beams: "_Beams", model: FaceModel, c: np.ndarray, d: np.ndarray):
        """Better centres (K, 2) and directions (K, 2) of K faces from every beam on them,
        vectorised over the faces (a Huber line fit by reweighted total least squares), and
        whether each could be refined (K,). Points are complex numbers x + iy: a line's
        direction angle is half the angle of the sum of w q^2 over its centred points q.
        Call inside np.errstate(all="ignore")."""
        cfg = self.config
        cz = c[:, 0] + 1j * c[:, 1]
        u = d[:, 0] + 1j * d[:, 1]
        # at most 2 x `samples` beams spread over each face (close up a face spans hundreds)
        beam, valid = _window(beams, cz, u, model.width / 2 + 0.05, 2 * cfg.samples)
        z = beams.z[beam]                                                    # (K, W)
        w = (z - cz[:, None]) * np.conj(u)[:, None]         # face coordinates (along, off the line)
        on = (np.abs(w.imag) < cfg.line_tol) & valid[:, None]
        near = on & (_near_edges(model).searchsorted(w.real) & 1).astype(bool)   # odd: within 3 cm of a block
        valid &= np.add.reduce(near, axis=1) >= 3
        pts = np.where(near, z, 0.0)
        wt = near.astype(float)
        for step in range(3):
            p0 = np.add.reduce(pts * wt, axis=1) / np.maximum(np.add.reduce(wt, axis=1), 1e-9)
            q = pts - p0[:, None]            # off the blocks: weight 0, and masked below
            s = np.add.reduce(wt * q * q, axis=1)
            u2 = np.exp(0.5j * np.arctan2(s.imag, s.real))      # (np.angle, without its Python layer)
            if step < 2:                     # (the last round's weights would go unused)
                resid = np.abs((q * np.conj(u2)[:, None]).imag)
                wt = near * (0.01 / np.maximum(resid, 0.01))     # Huber, 1 cm: min(1, 0.01 / resid)
        u2 = np.where((u2 * np.conj(u)).real < 0, -u2, u2)
        c2 = p0 + ((cz - p0) * np.conj(u2)).real * u2       # old centre on the new line
        # each block's extent along the refitted line, from the returns on it
        tp = np.where(on, ((z - c2[:, None]) * np.conj(u2)[:, None]).real, np.nan)[:, None, :]
        lo_reach, hi_reach, centres, wb = _block_bounds(model)
        sel = (tp >= lo_reach) & (tp <= hi_reach)          # (K, B, W)
        lo = np.minimum.reduce(np.where(sel, tp, np.inf), axis=2)
        hi = np.maximum.reduce(np.where(sel, tp, -np.inf), axis=2)
        # an edge that meets the field of view, runs into another surface, or is hidden
        # does not tell where the block ends
        clean = (np.add.reduce(sel, axis=2) >= 2) & (hi - lo <= wb + 0.03) & (hi - lo >= 0.6 * wb)
        # (each window's beams rise along its row: only a window that starts at the first
        # beam or ends at the last one can hold either)
        if beam[:, 0].min() == 0 or beam[:, -1].max() == beams.n - 1:
            at_fov_edge = (beam == 0) | (beam == beams.n - 1)
            clean &= ~np.logical_or.reduce(sel & at_fov_edge[:, None, :], axis=2)
        shift = np.add.reduce(np.where(clean, 0.5 * (lo + hi) - centres, 0.0), axis=1) / np.maximum(np.add.reduce(clean, axis=1), 1)
        c2 = c2 + shift * u2
        valid &= np.isfinite(c2)
        # complex (K,) as (K, 2) rows x, y: the same numbers, without two stacks
        return c2.view(np.float64).reshape(-1, 2), u2.view(np.float64).reshape(-1, 2), valid

    # -- overlap suppression ---------------------------------------------------------------
    def _block_aside(self, beams: "_Beams", model: FaceModel, c: np.ndarray, d: np.ndarray,
                     res: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The poses (K, 2), (K, 2) of K faces after the check for the face one block aside.

        Another return on the face line one block spacing beyond an end block makes a
        block/opening pattern of the face shifted by one block, with a residual as low as
        the true face's (PDT #train: 10 of 783 found frames, 0.33-0.41 m off the label). The
        two differ behind the face: a pallet's inner row of blocks stands one row spacing
        behind each of its three blocks, so the shifted face has it behind two. Where a face
        has such a twin (parallel, in line, one block spacing along it, residual within
        `aside_margin` of its own) whose blocks have more returns one row behind them, the
        face takes the twin's pose; its score stays, the suppression then merges the two."""
        margin = self.config.aside_margin
        K = len(c)
        if K < 2 or margin <= 0:
            return c, d
        centres = block_centres(model)
        step = float(centres[1] - centres[0])
        off = c[None, :, :] - c[:, None, :]                       # (K, K, 2): face j from face i
        along = np.abs(np.einsum("ijk,ik->ij", off, d))
        across = np.abs(off[:, :, 1] * d[:, None, 0] - off[:, :, 0] * d[:, None, 1])
        twin = ((np.abs(d @ d.T) > COS_5_DEG) & (np.abs(along - step) < 0.06) & (across < 0.05)
                & (res[None, :] <= res[:, None] + margin))
        rows = np.flatnonzero(twin.any(axis=1))
        if rows.size == 0:
            return c, d
        # a negative spacing moves blocks_ahead's probes away from the sensor: the row behind
        support = blocks_ahead(beams.valid_xy, c, d, centres, -model.row_spacing,
                               self.config.ahead_radius, beams.by_x)
        c2, d2 = c.copy(), d.copy()
        for i in rows.tolist():
            js = np.flatnonzero(twin[i])
            j = js[np.argmax(support[js])]
            if support[j] > support[i]:
                c2[i], d2[i] = c[j], d[j]
        return c2, d2

    def _suppress(self, score: np.ndarray, c: np.ndarray, d: np.ndarray) -> list[Detection]:
        """One detection per face: inner block rows merge into the face in front of them,
        then overlapping faces keep the best score (`segments.suppress_faces`)."""
        return [Detection(score=s, x=x, y=y, yaw=yaw)
                for s, x, y, yaw in suppress_faces(score, c, d, self.config.nms_radius)]


WIDTHS = FEATURES.index("widths")
# `_features`' shares: rows of its sums S (after the 3B per-block rows: judged 0, no 1,
# open_behind 2, open_body 3, front 4, beyond_on 5, beyond_all 6, on_blk 7, vis_blk 8) divided
# by rows (the last two denominators at least 1, the others as they are: >= 0 counts, so a
# floor of 0 leaves them alone), the feature rows they make, and how (SIGN * share + BASE)
_RATIO_NUM = np.array([7, 2, 4, 5, 3])
_RATIO_DEN = np.array([8, 1, 0, 6, 1])
_RATIO_FLOOR = np.array([[0.0], [0.0], [0.0], [1.0], [1.0]])
_RATIO_ROWS = [FEATURES.index(f) for f in ("block", "open", "front", "beyond", "inner")]
_RATIO_SIGN = np.array([[-1.0], [-1.0], [1.0], [1.0], [1.0]])   # block, open: 1 - the share
_RATIO_BASE = np.array([[1.0], [1.0], [0.0], [0.0], [0.0]])
AHEAD = FEATURES.index("ahead")
INNER_EMPTY, NO_INNER = FEATURES.index("inner_empty"), FEATURES.index("no_inner")
COS_5_DEG = float(np.cos(np.radians(5)))     # twins one block aside: within 5 deg


@functools.lru_cache(maxsize=8)
def _ratio_rows(B: int) -> tuple[np.ndarray, np.ndarray]:
    """`_RATIO_NUM`, `_RATIO_DEN` as rows of the sums of a B-block model (read-only)."""
    num, den = _RATIO_NUM + 3 * B, _RATIO_DEN + 3 * B
    num.flags.writeable = den.flags.writeable = False
    return num, den


@functools.lru_cache(maxsize=64)
def _first_cells(P: int, cells: int) -> np.ndarray:
    """(P, 1) the first cell of each of P faces in `_features`' flat table (read-only)."""
    out = (np.arange(P) * cells)[:, None]
    out.flags.writeable = False
    return out


def _no_candidates():
    """`_candidates`' answer when there is no face hypothesis."""
    none = np.zeros((0, 2))
    return none, none, np.zeros((0, len(FEATURES))), np.zeros(0, bool)


def block_widths(t: np.ndarray, on: np.ndarray, behind: np.ndarray, intervals: np.ndarray,
                 reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Measured width (K, B) of each block of K faces, and whether both its edges are clean
    (K, B). `t` (K, W): positions along the face of W beams in beam order; `on` (K, W):
    the beam ends on the face line; `behind` (K, W): it passes behind it (or no return);
    `intervals` (B, 2): the model's blocks. A block's returns are the runs of consecutive
    on-line beams with a beam inside its interval, clipped to `reach` beyond it (so a
    surface joined on the line does not make it endless); its width is their span in t
    (NaN under two beams); an edge is clean when the beam past it passes behind."""
    K, W = t.shape
    run = (~on).cumsum(axis=1)[:, None, :]              # consecutive on-line beams share it
    tt, on3 = t[:, None, :], on[:, None, :]
    lo, hi = intervals[None, :, :1], intervals[None, :, 1:]
    seed = on3 & (tt >= lo) & (tt <= hi)                 # (K, B, W)
    first = np.minimum.reduce(np.where(seed, run, W + 1), axis=2, keepdims=True)        # run ids are <= W
    last = np.maximum.reduce(np.where(seed, run, -1), axis=2, keepdims=True)
    member = on3 & (run >= first) & (run <= last) & (tt >= lo - reach) & (tt <= hi + reach)
    count = np.add.reduce(member, axis=2)
    width = np.maximum.reduce(np.where(member, tt, -np.inf), axis=2) - np.minimum.reduce(np.where(member, tt, np.inf), axis=2)
    # the first and last member beam (argmax: the first True), W and -1 where there is none
    i_first = np.where(count > 0, member.argmax(axis=2), W)
    i_last = np.where(count > 0, W - 1 - member[:, :, ::-1].argmax(axis=2), -1)
    rows = np.arange(K)[:, None]
    # (np.minimum/np.maximum: np.clip's Python layers cost more than the arithmetic here)
    # (i_first <= W and i_last >= -1: one side of each clamp can bind)
    before = behind[rows, np.maximum(i_first - 1, 0)] & (i_first > 0)
    after = behind[rows, np.minimum(i_last + 1, W - 1)] & (i_last < W - 1)
    ok = count >= 2
    return np.where(ok, width, np.nan), ok & before & after


def _per_model(build):
    """Cache `build(model, *args)` per face model object and arguments. Keyed by identity
    (the entry holds the model, so its id stays its own): hashing the frozen dataclass
    costs about a microsecond, and the stages ask for these tables ~20 times a frame."""
    cache: dict = {}

    @functools.wraps(build)
    def get(model: FaceModel, *args):
        key = (id(model), *args)
        hit = cache.get(key)
        if hit is None or hit[0] is not model:
            hit = cache[key] = (model, build(model, *args))
        return hit[1]
    return get


def _window(beams: "_Beams", cz: np.ndarray, u: np.ndarray, half: float, most: int, rows=None):
    """Beam indices (K, W) spread evenly over each of K faces (complex centres `cz`, unit
    directions `u`, +-`half` along them), at most `most` per face, and whether each face
    spans a usable window (K,); with `rows` (indices), only those faces' rows, sampled as
    among all K (W is the widest face's)."""
    ends = cz + both_ends(half, 2) * u                   # (2, K): both ends of each face
    ia = beam_offsets(np.arctan2(ends.imag, ends.real), beams)
    i0 = np.minimum(np.maximum(np.floor(np.minimum(ia[0], ia[1])).astype(int), 0), beams.n - 1)
    i1 = np.minimum(np.maximum(np.ceil(np.maximum(ia[0], ia[1])).astype(int), 0), beams.n - 1)
    span = i1 - i0
    valid = (span >= 2) & (span <= beams.n // 2)
    span *= valid
    W = int(min(most, np.maximum.reduce(span, initial=0) + 1))
    if rows is not None:
        i0, span, valid = i0[rows], span[rows], valid[rows]
    beam = (np.arange(W) * (span[:, None] / max(W - 1, 1))).astype(int)
    beam += i0[:, None]
    return beam, valid



@_per_model
def _table_sums(model: FaceModel) -> tuple[np.ndarray, np.ndarray]:
    """0/1 matrices that turn `_features`' (region, state) cell counts, flattened as
    region * 4 + state, into its sums: (cells, 3B + 9) columns on_j, visible_j (on or
    behind), behind_j for each block j, then beams on blocks and openings, on the openings,
    opening beams behind, opening beams within the pallet's depth, beams in front (blocks
    and openings), beyond the ends on the line, beyond the ends at all, on any block,
    visible on any block; and (cells,) the on-block cells."""
    B = len(model.blocks)
    M = np.zeros(((B + 3) * 4, 3 * B + 9))
    cell = lambda region, state: 4 * region + state  # noqa: E731
    for j in range(B):
        M[cell(j + 1, 0), j] = 1
        M[[cell(j + 1, 0), cell(j + 1, 2), cell(j + 1, 3)], B + j] = 1
        M[[cell(j + 1, 2), cell(j + 1, 3)], 2 * B + j] = 1
        M[[cell(j + 1, st) for st in range(4)], 3 * B] = 1
        M[cell(j + 1, 1), 3 * B + 4] = 1
    M[[cell(B + 1, st) for st in range(4)], 3 * B] = 1
    M[[cell(B + 1, st) for st in range(4)], 3 * B + 1] = 1
    M[[cell(B + 1, 2), cell(B + 1, 3)], 3 * B + 2] = 1
    M[cell(B + 1, 3), 3 * B + 3] = 1
    M[cell(B + 1, 1), 3 * B + 4] = 1
    M[cell(B + 2, 0), 3 * B + 5] = 1
    M[[cell(B + 2, st) for st in range(4)], 3 * B + 6] = 1
    M[:, 3 * B + 7] = M[:, :B].sum(axis=1)
    M[:, 3 * B + 8] = M[:, B:2 * B].sum(axis=1)
    return M, M[:, :B].sum(axis=1)


@_per_model
def _near_edges(model: FaceModel) -> np.ndarray:
    """Sorted edges of the blocks widened by 3 cm: positions t along the face with an odd
    `np.searchsorted(edges, t)` are near a block (the openings are far wider than 6 cm)."""
    iv = _intervals(model)
    return np.stack([iv[:, 0] - 0.03, iv[:, 1] + 0.03], axis=1).ravel()


@_per_model
def _block_bounds(model: FaceModel):
    """`_refine`'s per-model constants: the blocks' extents widened to stay inside the
    neighbouring openings, as (1, B, 1) lower and upper bounds, the block centres and
    widths (B,)."""
    iv = _intervals(model)
    reach = 0.5 * model.opening - 0.02           # stay inside the neighbouring openings
    return iv[None, :, :1] - reach, iv[None, :, 1:] + reach, iv.mean(axis=1), iv[:, 1] - iv[:, 0]


@_per_model
def _profiles(model: FaceModel, alike: float) -> np.ndarray:
    """(2, B) block widths of the two profiles `_widths` accepts: the model's, all `alike`
    (<= 0: the model's twice, i.e. off)."""
    own = _intervals(model) @ np.array([-1.0, 1.0])
    return np.stack([own, np.full(len(own), alike) if alike > 0 else own])


@_per_model
def _intervals(model: FaceModel) -> np.ndarray:
    return model.block_intervals()


@_per_model
def _regions(model: FaceModel, margin: float):
    """`_features`' region lookup of a face model, cached per model and margin: a function
    of positions t along the face giving `codes * 4` (the first cell of each region in its
    table) of `segments.face_regions`, and the number of region codes."""
    edges, codes = face_regions(_intervals(model), margin, OUTSIDE_BAND)
    return _RegionLookup(edges, 4 * codes), len(model.blocks) + 3


class _RegionLookup:
    """`codes[np.searchsorted(edges, t)]` for sorted `edges` whose first and last codes are
    equal, by table: np.searchsorted's binary search costs ~10 ns a number (its branches
    mispredict), more than the eight passes below.

    The bins are h = half the smallest gap between edges wide: t * (1 / h) + off, truncated,
    is t's bin b (off puts the first edge two bins in). Rounding moves t * (1 / h) by under
    a few ulps, far less than 0.25 bin for |t| < 1e12 h, so an edge more than 0.25 bin below
    bin b is below every t that lands in b, one more than 0.25 bin above it above them: the
    count of edges below t is the count below b's window (b - 0.25, b + 1.25) plus one if t
    is above the edge inside that window (at most one edge fits in 1.5 bins; none: +inf).
    Bins before the first and past the last hold no edge; np.take clips indices into them;
    a NaN t (its index undefined) lands in one of the two, whose codes are equal, as for
    np.searchsorted, which puts NaN past every edge."""

    def __init__(self, edges: np.ndarray, codes: np.ndarray):
        self.edges, self.codes = edges, codes
        gaps = np.diff(edges)
        self.table = None
        if len(edges) < 2 or gaps.min() <= 0 or codes[0] != codes[-1]:
            return                                          # np.searchsorted as it is
        h = gaps.min() / 2
        self.inv, self.off = 1.0 / h, -(edges[0] - 2 * h) / h
        pos = edges * self.inv + self.off                   # each edge's place in bins
        n = int(np.ceil(pos[-1])) + 3
        if n > 1 << 16:                                     # (edges far apart next to near ones)
            return
        b = np.arange(n)
        below = np.add.reduce(pos[None, :] < b[:, None] - 0.25, axis=1)
        inside = (pos[None, :] >= b[:, None] - 0.25) & (pos[None, :] <= b[:, None] + 1.25)
        assert np.add.reduce(inside, axis=1).max() <= 1
        self.edge = np.where(inside.any(axis=1), edges[inside.argmax(axis=1)], np.inf)
        # codes of bin b at 2b (t below its edge) and 2b + 1 (above it)
        self.table = codes[np.minimum(np.stack([below, below + 1], axis=1), len(codes) - 1)].ravel()

    def __call__(self, t: np.ndarray) -> np.ndarray:
        if self.table is None:
            return self.codes[self.edges.searchsorted(t)]
        m = t * self.inv
        m += self.off
        b = m.astype(np.intp)
        above = self.edge.take(b, mode="clip") < t
        b += b                  # (a NaN's index, doubled, may wrap: it is clipped all the same)
        b += above
        return self.table.take(b, mode="clip")


@functools.lru_cache(maxsize=8)
def _trig(n: int, angle_min: float, inc: float) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of every beam angle: one scanner's geometry repeats scan after scan."""
    a = angle_min + inc * np.arange(n)
    c, s = np.cos(a), np.sin(a)
    c.flags.writeable = s.flags.writeable = False
    return c, s


class _Beams:
    """The scan's beams as the detector needs them: ranges (NaN beyond max_range), angles,
    Cartesian points and the breakpoint clusters (a full-circle scan's seam rolled away
    from what stands near: `segments.roll_seam`)."""

    def __init__(self, scan: Scan, max_range: float):
        scan = roll_seam(scan)
        r = scan.ranges.astype(np.float64)
        r[r > max_range] = np.nan
        self.ranges, self.n = r, scan.beams
        self.angle_min, self.inc = scan.angle_min, scan.angle_increment
        self.full_circle = is_full_circle(scan)
        self.cos, self.sin = _trig(scan.beams, scan.angle_min, scan.angle_increment)
        # (r cos, r sin) written into the columns: cheaper than a stack or an (N, 1) x (N, 2)
        # broadcast, which numpy walks two numbers at a time
        self.xy = np.empty((self.n, 2))
        np.multiply(r, self.cos, out=self.xy[:, 0])
        np.multiply(r, self.sin, out=self.xy[:, 1])
        self.z = self.xy[:, 0] + 1j * self.xy[:, 1]     # the points as complex numbers x + iy

    @functools.cached_property
    def valid_xy(self) -> np.ndarray:
        """The points of the beams with a return (M, 2): once per scan, for every face model."""
        return self.xy[np.isfinite(self.ranges)]

    @functools.cached_property
    def by_x(self) -> tuple[np.ndarray, np.ndarray]:
        """`segments.sort_by_x(valid_xy)`: once per scan, for every probe around a face."""
        return sort_by_x(self.valid_xy)

    def cluster(self, jump_min: float, jump_ratio: float) -> "_Beams":
        """The breakpoint clusters' extents (first to last point), point counts and points
        nearest the sensor (K,), (K,), (K, 2): `segments.Clusters`' numbers that the
        proposals use, without its centroids."""
        r = point_ranges(self.xy)             # once, for the breakpoints and the nearest points
        se = breakpoint_array(self.xy, self.inc, jump_min, jump_ratio, r=r)
        start, stop = se[:, 0], se[:, 1]
        self.count = stop - start
        if len(se) == 0:
            self.extent, self.nearest = np.zeros(0), np.zeros((0, 2))
            return self
        self.extent = np.hypot(*(self.xy[stop - 1] - self.xy[start]).T)
        self.nearest = self.xy[nearest_index(self.xy, se, r)]
        return self
