"""Matching detections to ground-truth pallets in one frame, by face-centre distance.

Two matchings, both exact and both deterministic:

- `match`: the Hungarian assignment (scipy `linear_sum_assignment`) that first
  maximises the number of pairs within the radius and then minimises their total
  distance. Used at the detector's threshold (precision/recall/F1 counts and the
  localisation errors).
- `score_order_matches`: which detections are true positives when detections are
  admitted in descending score order. Admitting one more detection raises the size of
  the maximum matching by 0 or 1 (an augmenting path from it exists or not); that 0/1 is
  its flag. Summing the flags of the detections scoring >= s therefore gives exactly the
  size of the maximum matching among those detections, for *every* s at once: the
  precision-recall curve is the Hungarian count at each threshold, computed in one pass.

A pair matches when the distance is <= `radius` (inclusive).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..pallet import back_faces


def distances(det_xy: np.ndarray, gt_xy: np.ndarray) -> np.ndarray:
    """(D, G) Euclidean distances between det_xy (D, 2) and gt_xy (G, 2)."""
    a = np.asarray(det_xy, np.float64).reshape(-1, 2)
    b = np.asarray(gt_xy, np.float64).reshape(-1, 2)
    return np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])


def match(det_xy: np.ndarray, gt_xy: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hungarian matching within `radius`.

    det_xy (D, 2), gt_xy (G, 2) -> (det_idx (M,), gt_idx (M,), dist (M,)), sorted by
    det_idx. M is the largest number of pairs with distance <= radius; among matchings
    of that size, the total distance is the smallest."""
    d = distances(det_xy, gt_xy)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64))
    if d.size == 0:
        return empty
    feasible = d <= radius
    if not feasible.any():
        return empty
    # Any infeasible pair costs more than all feasible pairs together, so the assignment
    # never trades a pair within the radius for a shorter total distance.
    big = radius * min(d.shape) + 1.0
    cost = np.where(feasible, d, big)
    rows, cols = linear_sum_assignment(cost)
    keep = feasible[rows, cols]
    rows, cols = rows[keep], cols[keep]
    order = np.argsort(rows, kind="stable")
    rows, cols = rows[order].astype(np.int64), cols[order].astype(np.int64)
    return rows, cols, d[rows, cols]


def score_order(scores: np.ndarray) -> np.ndarray:
    """Indices of `scores` (D,) in descending order; ties keep their input order."""
    return np.argsort(-np.asarray(scores, np.float64), kind="stable")


def score_order_matches(det_xy: np.ndarray, scores: np.ndarray, gt_xy: np.ndarray,
                        radius: float) -> np.ndarray:
    """(D,) bool: detection i is a true positive when detections are admitted in
    descending score order (see the module docstring). det_xy (D, 2), scores (D,),
    gt_xy (G, 2). For any threshold s, ``flags[scores >= s].sum()`` equals the number
    of pairs `match` finds among the detections scoring >= s."""
    d = distances(det_xy, gt_xy)
    n_det = d.shape[0]
    flags = np.zeros(n_det, bool)
    if d.size == 0:
        return flags
    adj = [np.nonzero(row <= radius)[0] for row in d]
    owner = np.full(d.shape[1], -1, np.int64)   # gt -> the detection it is matched to

    def augment(i: int, seen: np.ndarray) -> bool:  # Kuhn's augmenting path from detection i
        for g in adj[i]:
            if not seen[g]:
                seen[g] = True
                if owner[g] < 0 or augment(int(owner[g]), seen):
                    owner[g] = i
                    return True
        return False

    for i in score_order(scores):
        if adj[i].size and augment(int(i), np.zeros(d.shape[1], bool)):
            flags[i] = True
    return flags


def back_faces_facing(faces: np.ndarray) -> np.ndarray:
    """(Q, 2) centres of the back 800 faces that show the sensor their outer side, of the
    pallets whose named faces are `faces` (P, 3) in the sensor frame: a pallet seen from
    behind shows the same block pattern on its other end, and a detection there is
    "don't care" (the pallet, but not the face the truth names). From the front, the
    back face's place holds the back block row seen through the openings, a mistake."""
    b = back_faces(faces)
    toward = -(b[:, 0] * np.cos(b[:, 2]) + b[:, 1] * np.sin(b[:, 2])) > 0   # sensor at the origin
    return b[toward, :2]
