"""Tracker settings compared on identical detections: ``python -m pallet_bench.tracking.replay
--dataset sim:standard --detections F.jsonl [--egomotion none|odometry|kiss-icp]
[--decision paper|sprt] [--track key=value ...] [--json OUT]``.

`F.jsonl` is what ``pallet-bench run --detections F.jsonl`` wrote on the same dataset
(same seed and `--average-frames`). Every frame's recorded detections are fed through a
fresh tracker with the given ego-motion and settings, and the tracking metrics are
computed exactly as `pallet-bench run` computes them (`evaluate_tracking` on the same
per-frame records), so a tracker ablation is not confounded by a detector that changes
between runs, and costs no detector time. The ego-motion is recomputed from the scans
(kiss-icp runs again)."""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np

from ..detection import Detection
from ..errors import DatasetError, UserError
from ..evaluation.records import read_detections


def replay(dataset: str, detections: dict[str, list[list[Detection]]], egomotion: str = "auto",
           tracker: dict | None = None, seed: int = 0, average_frames: int = 1):
    """(TrackingResult, per-frame tracker milliseconds, ego-motion name) of recorded
    detections run through a tracker configured by the `--track`-style dict `tracker`."""
    from ..egomotion import make_egomotion
    from ..evaluation.records import FrameRecord, SequenceLog
    from ..evaluation.runner import frame_truth, load_sequences, make_tracker_config, resolve_egomotion
    from ..evaluation.tracking import evaluate_tracking
    from .tracker import Tracker

    config = make_tracker_config(tracker or {})
    sequences, _ = load_sequences(dataset, seed, average_frames)
    ego_name, _, _ = resolve_egomotion(egomotion, sequences)
    ego = make_egomotion(ego_name)
    logs, ms = [], []
    for seq in sequences:
        dets = detections.get(seq.name)
        if dets is None or len(dets) != len(seq.scans):
            got = "no frames" if dets is None else f"{len(dets)} frames"
            raise DatasetError(f"sequence {seq.name}: the detections have {got}, the dataset {len(seq.scans)} "
                               f"(recorded on another dataset, seed or --average-frames?)")
        tr = Tracker(config)
        ego.reset(seq.name)
        log = SequenceLog(seq.name, seq.truth, meta=dict(seq.meta))
        for i, (scan, d) in enumerate(zip(seq.scans, dets)):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # kiss-icp's degenerate-motion warning: run reports it
                pose = ego.update(scan)
            t0 = time.perf_counter()
            tr.step(d, scan.stamp, sensor_pose=pose)
            ms.append((time.perf_counter() - t0) * 1e3)
            truth, ids, has_pallet = frame_truth(seq, i)
            log.frames.append(FrameRecord(i, float(scan.stamp), truth, ids, has_pallet, d, tr.snapshots()))
        log.meta["tracks"] = [t.to_json() for t in tr.all_tracks()]
        logs.append(log)
    return evaluate_tracking(logs), ms, ego_name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pallet_bench.tracking.replay", description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--detections", required=True, metavar="FILE.jsonl")
    ap.add_argument("--egomotion", default="auto", choices=["auto", "none", "odometry", "kiss-icp"])
    ap.add_argument("--decision", choices=["paper", "sprt"])
    ap.add_argument("--track", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--average-frames", type=int, default=1)
    ap.add_argument("--json", help="write the tracking summary, per-sequence results and tracks here")
    a = ap.parse_args(argv)
    over = {}
    for kv in a.track:
        key, sep, value = kv.partition("=")
        if not sep:
            print(f"replay: error: --track {kv}: expected KEY=VALUE", file=sys.stderr)
            return 2
        over[key] = value
    if a.decision:
        over["decision"] = a.decision
    try:
        res, ms, ego = replay(a.dataset, read_detections(a.detections), a.egomotion, over, a.seed, a.average_frames)
    except UserError as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        return 2
    s = res.summary
    f = lambda v, nd=3: "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))  # noqa: E731
    from .tracker import TrackerConfig

    decision = over.get("decision", TrackerConfig.decision)
    print(f"egomotion {ego}, decision {decision}: confirmed_true {f(s['confirmed_true'])}/"
          f"{f(s['pallets'])}, false_confirmations {f(s['false_confirmations'])}, MOTA {f(s['mota'])}, "
          f"IDF1 {f(s['idf1'])}, mean time to confirm {f(s['mean_time_to_confirm_s'], 2)} s, "
          f"tracker {np.median(ms) if ms else float('nan'):.3f} ms/frame (median)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"summary": s, "per_sequence": res.per_sequence, "tracks": res.tracks,
                       "tracker_ms_median": float(np.median(ms)) if ms else None, "egomotion": ego,
                       "tracker": over}, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
