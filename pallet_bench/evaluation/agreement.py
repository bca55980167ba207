"""How far apart are the labels and the detectors, and whose error is it?
``python -m pallet_bench.evaluation.agreement --dataset SPEC --detections NAME=F.jsonl
--detections NAME=F.jsonl [...] [--threshold 0.5] [--json OUT]``

Each `F.jsonl` is what ``pallet-bench run --detections`` wrote on SPEC (same seed and
`--average-frames`). On the frames with one labelled face where every detector's best
detection (score >= its threshold) lies within the match radius of the label, this
prints, for every pair of sources (the label is one), the median position and yaw
difference, and the label's mean offset in its own face frame (along its normal, along
its face line) from each detector.

It then splits the pairwise figures into one error per source (the "three-cornered hat"
of clock metrology): if the sources' errors are independent, zero-mean and Gaussian,
the squared median difference of a pair is the sum of the two sources' squared median
errors (positions: Rayleigh medians, yaw: half-normal medians, both scale with sigma),
so least squares over all pairs gives each source's median error against a perfect
truth. Sources that share their pose fit (e.g. `frcnn`, whose pose comes from the same
segment fit as `lines`) are not independent: pass one of them. A negative variance
(reported as 0) means the data do not support the split.

Why this exists: on PDT the labels were clicked on 250 x 250 px images of 3.1 x 2.5 cm
pixels (pdt.md); when independent detectors agree with each other far better than with
the labels, a median error against the labels measures the labels."""
from __future__ import annotations

import argparse
import itertools
import json
import sys

import numpy as np

from ..errors import UserError
from ..pallet import wrap_angle
from .records import read_detections

LABEL = "label"


def best_matches(truth: np.ndarray, detections: dict[str, list[np.ndarray]], radius: float) -> dict[str, np.ndarray]:
    """Per source (the label first), (F, 3) poses on the frames where every detector's
    best detection lies within `radius` of the label. `truth` (N, 3): the one labelled
    face of each frame; `detections[name][i]` (k, 4) rows score, x, y, yaw of frame i,
    already cut at the detector's threshold."""
    keep = np.ones(truth.shape[0], bool)
    best = {}
    for name, frames in detections.items():
        poses = np.full((truth.shape[0], 3), np.nan)
        for i, d in enumerate(frames):
            if d.shape[0]:
                poses[i] = d[np.argmax(d[:, 0]), 1:4]
        near = np.hypot(poses[:, 0] - truth[:, 0], poses[:, 1] - truth[:, 1]) <= radius
        keep &= near & np.isfinite(poses[:, 2])
        best[name] = poses
    return {LABEL: truth[keep], **{n: p[keep] for n, p in best.items()}}


def pairwise(poses: dict[str, np.ndarray]) -> list[dict]:
    """Median position (m) and yaw (deg) differences of every pair of sources, and for
    pairs with the label the mean offset of the detector in the label's face frame."""
    out = []
    for a, b in itertools.combinations(poses, 2):
        pa, pb = poses[a], poses[b]
        d = pb[:, :2] - pa[:, :2]
        row = {"a": a, "b": b, "frames": int(pa.shape[0]),
               "median_position_m": float(np.median(np.hypot(d[:, 0], d[:, 1]))) if pa.size else None,
               "median_yaw_deg": float(np.degrees(np.median(np.abs(wrap_angle(pb[:, 2] - pa[:, 2]))))) if pa.size else None}
        if a == LABEL and pa.size:
            c, s = np.cos(pa[:, 2]), np.sin(pa[:, 2])
            row["mean_offset_normal_m"] = float(np.mean(c * d[:, 0] + s * d[:, 1]))
            row["mean_offset_along_m"] = float(np.mean(-s * d[:, 0] + c * d[:, 1]))
        out.append(row)
    return out


def split_errors(names: list[str], pairs: list[dict], key: str) -> dict[str, float | None]:
    """Each source's median error from the pairwise medians `key` (the three-cornered
    hat): least squares of m_ab^2 = v_a + v_b over the pairs; sqrt(max(v, 0))."""
    if len(names) < 3:
        return {n: None for n in names}
    idx = {n: i for i, n in enumerate(names)}
    rows = [p for p in pairs if p[key] is not None]
    if len(rows) < len(names):
        return {n: None for n in names}
    a = np.zeros((len(rows), len(names)))
    for r, p in enumerate(rows):
        a[r, idx[p["a"]]] = a[r, idx[p["b"]]] = 1.0
    v = np.linalg.lstsq(a, np.array([p[key] ** 2 for p in rows]), rcond=None)[0]
    return {n: float(np.sqrt(max(v[idx[n]], 0.0))) for n in names}


def agreement(truth: np.ndarray, detections: dict[str, list[np.ndarray]], radius: float = 0.3) -> dict:
    """The whole analysis as a JSON-able dict (see the module docstring)."""
    poses = best_matches(truth, detections, radius)
    pairs = pairwise(poses)
    names = list(poses)
    return {"frames_labelled": int(truth.shape[0]), "frames_all_matched": int(poses[LABEL].shape[0]),
            "match_radius_m": radius, "pairs": pairs,
            "median_error_m": split_errors(names, pairs, "median_position_m"),
            "median_error_deg": split_errors(names, pairs, "median_yaw_deg")}


def _above(detections: list, threshold: float) -> np.ndarray:
    """(k, 4) rows score, x, y, yaw (NaN: none) of one frame's detections scoring >= threshold."""
    return np.array([(d.score, d.x, d.y, np.nan if d.yaw is None else d.yaw)
                     for d in detections if d.score >= threshold], float).reshape(-1, 4)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pallet_bench.evaluation.agreement",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--detections", action="append", required=True, metavar="NAME=FILE.jsonl")
    ap.add_argument("--threshold", type=float, default=0.5, help="score a detection needs (default 0.5)")
    ap.add_argument("--radius", type=float, default=0.3, help="match radius, m (default 0.3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--average-frames", type=int, default=1)
    ap.add_argument("--json", help="write the analysis here")
    a = ap.parse_args(argv)
    try:
        files = {}
        for kv in a.detections:
            name, sep, path = kv.partition("=")
            if not sep or not name or name == LABEL or name in files:
                raise UserError(f"--detections {kv}: expected NAME=FILE.jsonl with a new name other than '{LABEL}'")
            files[name] = read_detections(path)
        from .runner import frame_truth, load_sequences

        sequences, _ = load_sequences(a.dataset, a.seed, a.average_frames)
        truth, keys = [], []
        for seq in sequences:
            for i in range(len(seq.scans)):
                t, _, _ = frame_truth(seq, i)
                if t is not None and t.shape[0] == 1:
                    truth.append(t[0])
                    keys.append((seq.name, i))
        for name, recs in files.items():
            missing = [(s, i) for s, i in keys if i >= len(recs.get(s, ()))]
            if missing:
                raise UserError(f"{name}: no record of {missing[0][0]} frame {missing[0][1]} "
                                f"(recorded on another dataset, seed or --average-frames?)")
        if not truth:
            raise UserError(f"{a.dataset}: no frame with exactly one labelled face")
        res = agreement(np.array(truth, float),
                        {n: [_above(r[s][i], a.threshold) for s, i in keys] for n, r in files.items()}, a.radius)
    except UserError as exc:
        print(f"agreement: error: {exc}", file=sys.stderr)
        return 2
    f = lambda v, k=1.0, nd=2: "-" if v is None else f"{v * k:.{nd}f}"  # noqa: E731 (a local format)
    print(f"{res['frames_all_matched']} of {res['frames_labelled']} labelled frames matched by every detector")
    for p in res["pairs"]:
        extra = (f"  (detector - label: {f(p['mean_offset_normal_m'], 100)} cm along the face normal, "
                 f"{f(p['mean_offset_along_m'], 100)} cm along the face)" if "mean_offset_normal_m" in p else "")
        print(f"{p['a']:>8s} vs {p['b']:<8s} median {f(p['median_position_m'], 100)} cm, "
              f"{f(p['median_yaw_deg'])} deg{extra}")
    print("median error of each source if the errors are independent (three-cornered hat):")
    for n in res["median_error_m"]:
        print(f"{n:>8s}: {f(res['median_error_m'][n], 100)} cm, {f(res['median_error_deg'][n])} deg")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
