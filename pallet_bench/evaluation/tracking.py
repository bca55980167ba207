"""Tracking metrics from what a run recorded (`SequenceLog`s): pallets confirmed, false
confirmations, time to confirm, and CLEAR-MOT MOTA and IDF1 on 2D points with a metric
gate. A pure function on the records; the definitions are in docs/tracking.md.

Everything works per frame in that frame's sensor frame: `FrameRecord.truth` /
`truth_ids` (the visible ground-truth faces) against `FrameRecord.tracks` (the tracker's
snapshots). Only *confirmed* tracks are hypotheses for MOTA and IDF1: a candidate is the
tracker saying "not yet", which is what the sequential decision is for.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import ConfigError
from .matching import back_faces_facing
from .records import SequenceLog

MAX_RADIUS_M = 5.0  # a larger gate is a unit mistake (millimetres?) rather than a choice


@dataclass
class TrackingResult:
    summary: dict
    per_sequence: list[dict] = field(default_factory=list)
    tracks: list[dict] = field(default_factory=list)


@dataclass
class _Counts:
    """CLEAR-MOT and identity counts of one sequence (summed for the total)."""

    gt: int = 0          # ground-truth objects over all frames
    hyp: int = 0         # confirmed-track points over all frames
    matches: int = 0
    fn: int = 0
    fp: int = 0
    idsw: int = 0
    idtp: int = 0
    hidden_ignored: int = 0  # confirmed-track points on a known pallet hidden in that frame (neither FP nor match)

    def add(self, o: "_Counts") -> None:
        for k in self.__dataclass_fields__:
            setattr(self, k, getattr(self, k) + getattr(o, k))

    @property
    def mota(self) -> float | None:
        return None if self.gt == 0 else 1.0 - (self.fn + self.fp + self.idsw) / self.gt

    @property
    def idf1(self) -> float | None:
        return None if self.gt + self.hyp == 0 else 2.0 * self.idtp / (self.gt + self.hyp)

    def to_json(self) -> dict:
        return {"gt": self.gt, "hyp": self.hyp, "matches": self.matches, "fn": self.fn, "fp": self.fp,
                "id_switches": self.idsw, "idtp": self.idtp, "hidden_ignored": self.hidden_ignored}


def _truth_kind(log: SequenceLog) -> str:
    t = log.truth
    if t.pallets is not None:
        return "poses" if t.pallets.shape[0] else "negative"
    if t.pallet_count is not None:
        return "count" if t.pallet_count > 0 else "negative"
    return "unknown"


def _frame_truth(frame) -> tuple[np.ndarray, np.ndarray]:
    """(positions (K, 2), ids (K,)) of a frame's visible ground truth."""
    if frame.truth is None:
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    pos = np.asarray(frame.truth, float).reshape(-1, 3)[:, :2]
    ids = (np.arange(pos.shape[0]) if frame.truth_ids is None
           else np.asarray(frame.truth_ids, np.int64).reshape(-1))
    return pos, ids


def _confirmed(frame) -> tuple[np.ndarray, np.ndarray]:
    """(positions (H, 2), ids (H,)) of the confirmed tracks in a frame."""
    hs = [t for t in frame.tracks if t.state == "confirmed"]
    if not hs:
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    return np.array([(t.x, t.y) for t in hs], float), np.array([t.id for t in hs], np.int64)


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))


def clear_mot(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], radius: float) -> _Counts:
    """CLEAR-MOT (Bernardin & Stiefelhagen 2008) and identity (Ristani et al. 2016) counts
    over frames of (gt_pos (K, 2), gt_ids (K,), hyp_pos (H, 2), hyp_ids (H,)).

    Per frame: a correspondence of the previous frames (ground truth g last matched to
    hypothesis h) is kept when both are present and within `radius`; the remaining
    ground truth and hypotheses are matched by minimum total distance (Hungarian) among
    pairs within `radius`. A match of g to another hypothesis than the one g was last
    matched to (in any earlier frame) is an identity switch. Unmatched ground truth are
    misses (FN), unmatched hypotheses false positives (FP).
    MOTA = 1 - (FN + FP + IDSW) / GT. IDF1 = 2 IDTP / (GT + HYP), where IDTP is the
    number of frames in which each ground-truth trajectory and the hypothesis trajectory
    it is assigned to (one-to-one over the whole sequence, maximising IDTP) are within
    `radius` of each other."""
    c = _Counts()
    last: dict[int, int] = {}                    # gt id -> hypothesis it was last matched to
    co: dict[tuple[int, int], int] = {}          # (gt id, hyp id) -> frames within radius
    for gp, gi, hp, hi in frames:
        c.gt += gi.size
        c.hyp += hi.size
        if gi.size == 0 or hi.size == 0:
            c.fn += gi.size
            c.fp += hi.size
            continue
        d = _distances(gp, hp)
        ok = d <= radius
        for a, b in zip(*np.nonzero(ok)):
            key = (int(gi[a]), int(hi[b]))
            co[key] = co.get(key, 0) + 1
        gi_l, hi_l = gi.tolist(), hi.tolist()
        hcol = {h: j for j, h in enumerate(hi_l)}
        matched_g, matched_h = set(), set()
        for a, g in enumerate(gi_l):             # keep the correspondences that still hold
            h = last.get(g)
            j = hcol.get(h) if h is not None else None
            if j is not None and ok[a, j] and j not in matched_h:
                matched_g.add(a)
                matched_h.add(j)
        rest_g = [a for a in range(gi.size) if a not in matched_g]
        rest_h = [j for j in range(hi.size) if j not in matched_h]
        new_pairs = []
        if rest_g and rest_h:
            sub = d[np.ix_(rest_g, rest_h)]
            allowed = sub <= radius
            if allowed.any():
                big = 1.0 + 2.0 * min(sub.shape) * float(sub[allowed].max())
                r, k = linear_sum_assignment(np.where(allowed, sub, big))
                new_pairs = [(rest_g[a], rest_h[b]) for a, b in zip(r, k) if allowed[a, b]]
        for a, j in new_pairs:
            g, h = gi_l[a], hi_l[j]
            if g in last and last[g] != h:
                c.idsw += 1
            last[g] = h
            matched_g.add(a)
            matched_h.add(j)
        c.matches += len(matched_g)
        c.fn += gi.size - len(matched_g)
        c.fp += hi.size - len(matched_h)
    if co:
        gids = sorted({g for g, _ in co})
        hids = sorted({h for _, h in co})
        w = np.zeros((len(gids), len(hids)))
        gx = {g: i for i, g in enumerate(gids)}
        hx = {h: j for j, h in enumerate(hids)}
        for (g, h), v in co.items():
            w[gx[g], hx[h]] = v
        r, k = linear_sum_assignment(-w)
        c.idtp = int(w[r, k].sum())
    return c


def _all_pallets_in_frames(log: SequenceLog) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
    """Every pallet (visible or not) per frame in that frame's sensor frame, (pos, ids,
    back faces seen from behind (Q, 2)), when the log's ground truth can give it
    consistently with the recorded visible truth; None otherwise (then the recorded
    visible truth is used)."""
    t = log.truth
    if t.pallets is None or t.pallets.shape[0] == 0:
        return None
    n_rows = None if t.sensor_poses is None else t.sensor_poses.shape[0]
    out = []
    for f in log.frames:
        if n_rows is not None and not (0 <= f.index < n_rows):
            return None
        allp = t.in_sensor_frame(f.index, visible_only=False)
        pos, ids = _frame_truth(f)
        if ids.size and (ids.max() >= allp.shape[0] or not np.allclose(allp[ids, :2], pos, atol=1e-6)):
            return None
        out.append((allp[:, :2], np.arange(allp.shape[0]), back_faces_facing(allp)))
    return out


def _without_hidden(frames, everywhere, radius: float) -> tuple[list, int]:
    """CLEAR-MOT frames (gt_pos, gt_ids, hyp_pos, hyp_ids) with the confirmed tracks that
    sit on a known pallet not visible in that frame (occluded, out of the field of view)
    or on the back face of one seen from behind, and on no visible one, left out, and
    how many were: remembering a pallet the sensor cannot see is neither a false positive
    nor a match (as MOTChallenge ignores hypotheses on occluded ground truth), and
    neither is finding a pallet by its other end; `everywhere` None: nothing is left out."""
    out, hidden = [], 0
    for k, f in enumerate(frames):
        gp, gi = _frame_truth(f)
        hp, hi = _confirmed(f)
        if everywhere is not None and hi.size:
            allp, aid, backs = everywhere[k]
            unseen = np.concatenate([allp[~np.isin(aid, gi)], backs])
            if unseen.shape[0]:
                drop = (_distances(hp, unseen) <= radius).any(axis=1)
                if gi.size:
                    drop &= ~(_distances(hp, gp) <= radius).any(axis=1)
                n = int(np.count_nonzero(drop))
                if n:
                    hidden += n
                    hp, hi = hp[~drop], hi[~drop]
        out.append((gp, gi, hp, hi))
    return out, hidden


def _sequence(log: SequenceLog, radius: float) -> tuple[dict, list[dict], _Counts | None, list[float]]:
    kind = _truth_kind(log)
    frames = log.frames
    start = frames[0].stamp if frames else None
    # track traces from the per-frame snapshots
    traces: dict[int, list] = {}
    for k, f in enumerate(frames):
        for t in f.tracks:
            traces.setdefault(int(t.id), []).append((k, f.stamp, t.state, float(t.x), float(t.y)))
    final_states = {}
    for d in log.meta.get("tracks", []) or []:
        if isinstance(d, dict) and "id" in d and "state" in d:
            final_states[int(d["id"])] = str(d["state"])
    last_k = len(frames) - 1
    tracks = []
    for tid in sorted(traces):
        tr = traces[tid]
        conf = [e for e in tr if e[2] == "confirmed"]
        if tid in final_states:
            final = final_states[tid]
        elif tr[-1][0] == last_k:
            final = tr[-1][2]
        else:
            final = "expired" if conf else "ended"
        tracks.append({"sequence": log.name, "id": tid, "first_stamp": tr[0][1], "last_stamp": tr[-1][1],
                       "confirmed_at": conf[0][1] if conf else None, "final_state": final, "true": None, "other_face": False,
                       "_confirmed": conf})
    confirmed = [t for t in tracks if t["confirmed_at"] is not None]

    # pallets and when each was first visible
    first_seen: dict[int, float] = {}
    if kind == "poses":
        for f in frames:
            _, ids = _frame_truth(f)
            for g in ids.tolist():
                first_seen.setdefault(int(g), f.stamp)
        pallets: int | None = len(first_seen)
    elif kind == "count":
        pallets = int(log.truth.pallet_count)
    elif kind == "negative":
        pallets = 0
    else:
        pallets = None

    # which confirmed tracks are true
    confirm_times: list[float] = []
    matched: dict[int, float] = {}               # pallet id -> first true confirmation
    everywhere = None
    if kind == "poses":
        everywhere = _all_pallets_in_frames(log)
        for t in confirmed:
            votes: dict[int, int] = {}
            on_back = 0                          # confirmed points on a back face seen from behind
            for k, _, _, x, y in t["_confirmed"]:
                if everywhere is not None:
                    pos, ids, backs = everywhere[k]
                else:
                    (pos, ids), backs = _frame_truth(frames[k]), np.zeros((0, 2))
                near = np.hypot(pos[:, 0] - x, pos[:, 1] - y) <= radius
                for g in ids[near].tolist():
                    votes[g] = votes.get(g, 0) + 1
                if not near.any() and backs.shape[0] and (np.hypot(backs[:, 0] - x, backs[:, 1] - y) <= radius).any():
                    on_back += 1
            best = max(votes.items(), key=lambda kv: (kv[1], -kv[0]), default=None)
            half = len(t["_confirmed"]) / 2
            t["true"] = bool(best is not None and best[1] > half)
            if not t["true"] and on_back > half:
                t["true"] = None                 # a pallet, by the other end than the truth names
                t["other_face"] = True
            if t["true"]:
                g = best[0]
                matched[g] = min(matched.get(g, np.inf), t["confirmed_at"])
        for g, at in matched.items():
            confirm_times.append(max(0.0, at - first_seen.get(g, start)))
    elif kind == "count":  # poses unknown: the first `pallets` confirmations are true
        for i, t in enumerate(sorted(confirmed, key=lambda t: (t["confirmed_at"], t["id"]))):
            t["true"] = i < pallets
            if t["true"]:
                matched[i] = t["confirmed_at"]
                confirm_times.append(max(0.0, t["confirmed_at"] - start))
    elif kind == "negative":
        for t in confirmed:
            t["true"] = False

    counts = None
    if kind in ("poses", "negative") and all(f.truth is not None for f in frames):
        mot_frames, hidden = _without_hidden(frames, everywhere if kind == "poses" else None, radius)
        counts = clear_mot(mot_frames, radius)
        counts.hidden_ignored = hidden
    known = kind != "unknown"
    seq = {
        "name": log.name, "frames": len(frames), "truth": kind, "pallets": pallets,
        "confirmed_tracks": len(confirmed),
        "confirmed_true": len(matched) if known else None,
        "false_confirmations": sum(1 for t in confirmed if t["true"] is False) if known else None,
        "other_face_confirmations": sum(1 for t in confirmed if t.get("other_face")) if kind == "poses" else None,
        "mean_time_to_confirm_s": float(np.mean(confirm_times)) if confirm_times else None,
        "mota": None if counts is None else counts.mota,
        "idf1": None if counts is None else counts.idf1,
    }
    if counts is not None:
        seq["mot"] = counts.to_json()
    for t in tracks:
        del t["_confirmed"]
    return seq, tracks, counts, confirm_times


def evaluate_tracking(logs: list[SequenceLog], match_radius: float = 0.3) -> TrackingResult:
    """Tracking metrics of a run: per sequence and in total (see docs/tracking.md).

    `summary` keys: pallets, confirmed_true, false_confirmations, confirmed_tracks,
    mean_time_to_confirm_s, mota, idf1 (None where the data cannot support them), plus
    match_radius_m and the raw CLEAR-MOT counts under "mot"."""
    r = float(match_radius)
    if not (np.isfinite(r) and 0 < r <= MAX_RADIUS_M):
        raise ConfigError(f"match radius {match_radius!r}: expected metres in (0, {MAX_RADIUS_M:g}] "
                          "(millimetres by mistake?)")
    per_seq, tracks, times = [], [], []
    total = _Counts()
    any_mot = False
    for log in logs:
        seq, trk, counts, ct = _sequence(log, r)
        per_seq.append(seq)
        tracks.extend(trk)
        times.extend(ct)
        if counts is not None:
            total.add(counts)
            any_mot = True

    def total_of(key):
        vals = [s[key] for s in per_seq if s[key] is not None]
        return int(sum(vals)) if vals else None

    summary = {
        "pallets": total_of("pallets"),
        "confirmed_true": total_of("confirmed_true"),
        "false_confirmations": total_of("false_confirmations"),
        "other_face_confirmations": total_of("other_face_confirmations"),
        "confirmed_tracks": sum(s["confirmed_tracks"] for s in per_seq),
        "mean_time_to_confirm_s": float(np.mean(times)) if times else None,
        "mota": total.mota if any_mot else None,
        "idf1": total.idf1 if any_mot else None,
        "match_radius_m": r,
    }
    if any_mot:
        summary["mot"] = total.to_json()
    return TrackingResult(summary, per_seq, tracks)
