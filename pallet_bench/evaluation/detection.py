"""Detection metrics: AP, precision/recall/F1, frame-level pallet/no-pallet accuracy and
localisation errors. One set of definitions for every detector (docs/results.md has
them in full); pure functions on arrays, no detector, no file.

Which frames count:
- a frame whose ground-truth poses are unknown (`truth is None`: PDT trajectories, bags)
  contributes nothing to the detection and localisation figures;
- a known-negative frame (`truth` of shape (0, 3)) contributes its detections as false
  positives;
- a frame on which the detector raised (`failed`) has no detections, so its visible
  pallets are false negatives: a crash is not a way to skip hard frames;
- a detection that matches no visible pallet but lies within the radius of a pallet that
  is present and not visible in that frame (`hidden`: out of range, too few beams,
  occluded), or of the back 800 face of a pallet seen from behind (its other end shows
  the same pattern; the truth names one face), is "don't care": neither a true nor a
  false positive; and a frame with no visible pallet that only such detections flag is
  left out of the frame-level accuracy.

A figure the data cannot support is None (JSON null), never 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from ..pallet import wrap_angle
from ..scan import GroundTruth
from .matching import back_faces_facing, distances, match, score_order, score_order_matches
from .records import SequenceLog

MATCH_RADIUS_M = 0.3


@dataclass(frozen=True)
class FrameData:
    """One frame reduced to arrays, in that frame's sensor frame.

    scores (D,); poses (D, 3) x, y, yaw with yaw NaN where the detector gives none;
    truth (K, 3) visible faces or None (poses unknown); hidden (H, 2) centres of faces
    present but not visible, or None; has_pallet True/False/None (unknown)."""

    sequence: str
    frame: int
    scores: np.ndarray
    poses: np.ndarray
    truth: np.ndarray | None
    hidden: np.ndarray | None = None
    has_pallet: bool | None = None
    failed: bool = False


def frame_data(sequence: str, frame: int, detections, truth, hidden=None, has_pallet=None,
               failed: bool = False) -> FrameData:
    """FrameData from a list of `Detection`s (anything with score, x, y, yaw)."""
    scores = np.array([d.score for d in detections], np.float64)
    poses = np.array([[d.x, d.y, np.nan if d.yaw is None else d.yaw] for d in detections],
                     np.float64).reshape(-1, 3)
    t = None if truth is None else np.asarray(truth, np.float64).reshape(-1, 3)
    h = None if hidden is None else np.asarray(hidden, np.float64).reshape(-1, 2)
    return FrameData(sequence, int(frame), scores, poses, t, h, has_pallet, failed)


def hidden_faces(gt: GroundTruth, t: int, partly: bool = False) -> np.ndarray | None:
    """(H, 2) centres of frame t's "don't care" faces in its sensor frame: present pallets
    not visible in that frame (`partly`: not even partly visible) and the back faces of
    pallets seen from behind; None when the truth cannot say (no poses or visibility, or
    no pallet)."""
    if gt.pallets is None or gt.visible is None or not gt.pallets.shape[0]:
        return None
    every = gt.in_sensor_frame(t, visible_only=False)
    shown = gt.seen(t) if partly else np.asarray(gt.visible[t], bool)
    return np.concatenate([every[~shown, :2], back_faces_facing(every)])


def frames_from_logs(logs: Iterable[SequenceLog]) -> list[FrameData]:
    """The FrameData of every frame of every log, in order. Hidden faces come from the
    log's GroundTruth (`hidden_faces`)."""
    out = []
    for log in logs:
        gt = log.truth
        for rec in log.frames:
            hidden = hidden_faces(gt, rec.index) if rec.truth is not None else None
            out.append(frame_data(log.name, rec.index, rec.detections, rec.truth, hidden,
                                  rec.has_pallet, rec.error is not None))
    return out


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC all-point interpolated AP (VOC 2010 onwards): precision is replaced by its
    running maximum from the right (the best precision at this recall or higher), and
    AP is the sum over recall steps of step width x that precision. recall and precision
    (N,) are the curve's points in order of falling threshold; an empty curve gives 0."""
    r = np.concatenate([[0.0], np.asarray(recall, np.float64), [1.0]])
    p = np.concatenate([[0.0], np.asarray(precision, np.float64), [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    step = np.nonzero(r[1:] != r[:-1])[0]
    return float(np.sum((r[step + 1] - r[step]) * p[step + 1]))


def pr_curve(scores: np.ndarray, is_tp: np.ndarray, n_pos: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The precision-recall curve at every distinct score: scores (N,), is_tp (N,) bool
    (from `score_order_matches`, "don't care" detections removed), n_pos the number of
    visible ground-truth faces. Returns (precision, recall, thresholds), each (M,), in
    order of falling threshold; the point at threshold s counts every detection scoring
    >= s, so tied scores enter together. recall is NaN when n_pos == 0."""
    scores = np.asarray(scores, np.float64)
    order = score_order(scores)
    s = scores[order]
    tp = np.cumsum(np.asarray(is_tp, bool)[order])
    n = np.arange(1, s.size + 1)
    last = np.nonzero(np.append(s[1:] != s[:-1], True))[0] if s.size else np.zeros(0, np.int64)
    precision = tp[last] / n[last]
    recall = tp[last] / n_pos if n_pos else np.full(last.size, np.nan)
    return precision, recall, s[last]


def downsample_curve(precision, recall, thresholds, max_points: int = 200) -> dict:
    """The curve as JSON lists, at most `max_points` points (evenly spaced in index,
    first and last kept)."""
    n = len(thresholds)
    idx = np.arange(n) if n <= max_points else np.unique(np.linspace(0, n - 1, max_points).round().astype(int))
    fix = lambda a: [None if not np.isfinite(v) else round(float(v), 5) for v in np.asarray(a)[idx]]
    return {"precision": fix(precision), "recall": fix(recall), "thresholds": fix(thresholds)}


def _ratio(a: float, b: float) -> float | None:
    return None if b == 0 else float(a) / float(b)


def _rmse(e: np.ndarray) -> float | None:
    return None if e.size == 0 else float(np.sqrt(np.mean(np.square(e))))


def _median(e: np.ndarray) -> float | None:
    return None if e.size == 0 else float(np.median(e))


@dataclass
class DetectionEvaluation:
    """The result of `evaluate_detection`: the JSON parts and what the report needs."""

    detection: dict
    classification: dict
    localisation: dict
    curve: tuple[np.ndarray, np.ndarray, np.ndarray]          # precision, recall, thresholds
    matches: list[dict] = field(default_factory=list)          # matched detections at the threshold
    per_frame: list[dict] = field(default_factory=list)        # tp/fp/fn at the threshold, evaluated frames
    per_sequence: dict[str, dict] = field(default_factory=dict)

    def pr_curve_json(self, max_points: int = 200) -> dict:
        return downsample_curve(*self.curve, max_points=max_points)


def evaluate_detection(frames: Sequence[FrameData], threshold: float,
                       match_radius: float = MATCH_RADIUS_M) -> DetectionEvaluation:
    """Every detection figure over `frames` (all frames of the dataset together).

    At the threshold: detections scoring >= threshold are matched per frame (`match`);
    tp = pairs, fp = the others except "don't care", fn = visible faces left over.
    AP: over all scores, true positives from `score_order_matches`, so the curve's point
    at the threshold has exactly the tp and fp above."""
    all_scores, all_tp = [], []
    n_pos = n_eval = tp_t = fp_t = 0
    pos_err, yaw_err, matches, per_frame = [], [], [], []
    per_seq: dict[str, dict] = {}
    cls_n = cls_ok = with_p = without_p = p_hit = e_flag = 0
    for f in frames:
        above = f.scores >= threshold
        ignore = np.zeros(f.scores.size, bool)
        if f.truth is not None:
            xy = f.poses[:, :2]
            flags = score_order_matches(xy, f.scores, f.truth[:, :2], match_radius)
            if f.hidden is not None and f.hidden.size and f.scores.size:
                ignore = ~flags & (distances(xy, f.hidden).min(axis=1) <= match_radius)
        # a frame with no visible pallet, flagged only by detections on a present but
        # hidden face, is "don't care" for the frame test as those detections are for AP
        dont_care = f.has_pallet is False and bool(above.any()) and not (above & ~ignore).any()
        if f.has_pallet is not None and not dont_care:
            predicted = bool(above.any())
            cls_n += 1
            cls_ok += int(predicted == f.has_pallet)
            with_p += int(f.has_pallet)
            without_p += int(not f.has_pallet)
            p_hit += int(f.has_pallet and predicted)
            e_flag += int(not f.has_pallet and predicted)
        if f.truth is None:
            continue
        n_eval += 1
        k = f.truth.shape[0]
        n_pos += k
        all_scores.append(f.scores[~ignore])
        all_tp.append(flags[~ignore])
        tp = int(flags[above].sum())
        fp = int(above.sum()) - tp - int(ignore[above].sum())
        tp_t += tp
        fp_t += fp
        seq = per_seq.setdefault(f.sequence, {"tp": 0, "fp": 0, "fn": 0})
        seq["tp"] += tp
        seq["fp"] += fp
        seq["fn"] += k - tp
        per_frame.append({"sequence": f.sequence, "frame": f.frame, "tp": tp, "fp": fp, "fn": k - tp})
        sel = np.nonzero(above)[0]
        di, gi, dist = match(xy[sel], f.truth[:, :2], match_radius)
        for i, g, e in zip(sel[di], gi, dist):
            gt = f.truth[g]
            line_of_sight = np.arctan2(gt[1], gt[0])
            yaw = f.poses[i, 2]
            ye = float(np.degrees(wrap_angle(yaw - gt[2]))) if np.isfinite(yaw) else None
            pos_err.append(float(e))
            if ye is not None:
                yaw_err.append(abs(ye))
            matches.append({
                "sequence": f.sequence, "frame": f.frame,
                "range_m": round(float(np.hypot(gt[0], gt[1])), 4),
                "face_yaw_deg": round(float(np.degrees(wrap_angle(gt[2] - line_of_sight - np.pi))), 3),
                "position_error_m": round(float(e), 5),
                "yaw_error_deg": None if ye is None else round(ye, 4),
                "score": round(float(f.scores[i]), 6),
            })
    precision_c, recall_c, thr_c = pr_curve(
        np.concatenate(all_scores) if all_scores else np.zeros(0),
        np.concatenate(all_tp) if all_tp else np.zeros(0, bool), n_pos)
    known = n_eval > 0
    fn_t = n_pos - tp_t
    precision = _ratio(tp_t, tp_t + fp_t)
    recall = _ratio(tp_t, n_pos)
    # F1 = 2 tp / (2 tp + fp + fn) wherever there are pallets to find, also with no
    # detection at all (precision undefined: F1 = recall = 0); null on known negatives
    f1 = _ratio(2 * tp_t, 2 * tp_t + fp_t + fn_t) if known and n_pos else None
    detection = {
        "ap": average_precision(recall_c, precision_c) if n_pos else None,
        "precision": precision, "recall": recall, "f1": f1,
        "tp": tp_t if known else None, "fp": fp_t if known else None, "fn": fn_t if known else None,
        "match_radius_m": match_radius, "score_threshold": threshold,
        "frames_evaluated": n_eval, "pallets_visible": n_pos if known else None,
    }
    classification = {
        "accuracy": _ratio(cls_ok, cls_n),
        "frames_with_pallet": with_p, "frames_without": without_p,
        "detected_with_pallet": p_hit if with_p else None,
        "flagged_without": e_flag if without_p else None,
    }
    pe, ye_ = np.array(pos_err), np.array(yaw_err)
    localisation = {
        "position_rmse_m": _rmse(pe), "position_median_m": _median(pe),
        "yaw_rmse_deg": _rmse(ye_), "yaw_median_deg": _median(ye_),
        "matched": int(pe.size), "matched_with_yaw": int(ye_.size),
    }
    return DetectionEvaluation(detection, classification, localisation, (precision_c, recall_c, thr_c),
                               matches, per_frame, per_seq)
