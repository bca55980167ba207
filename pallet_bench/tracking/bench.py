"""Tracker speed: ``python -m pallet_bench.tracking.bench [--tracks 20] [--frames 2000] [--ego]
[--decision sprt|paper]`` (the tracker's defaults otherwise).

Steps a tracker through a synthetic stream with `--tracks` static pallets, each detected
in every frame with position noise, so that that many tracks are alive (confirmed) in
every measured frame; prints milliseconds per `Tracker.step` (median and mean over the
frames after a warm-up; wall clock, and the thread's CPU time, which a busy machine
inflates less) and the machine it ran on. A benchmark, not a test.

``--replay DATASET [--detector lines] [--sequences 8]`` times the step on a real stream
instead: a detector's detections on the dataset's first sequences (tracks born and
dying), replayed alone, and with the detector run between two steps as `pallet-bench run`
does (which leaves the tracker's code and arrays out of the CPU caches)."""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import timeit

import numpy as np

from ..detection import Detection
from .tracker import Tracker


def yardstick_us() -> float:
    """A yardstick of the machine's state: one NumPy add of two 20-element arrays, in us
    (about 0.4 on an idle desktop CPU; a shared machine's slow phases double it)."""
    probe = np.ones(20)
    return round(min(timeit.repeat(lambda: probe + probe, number=20000, repeat=5)) / 20000 * 1e6, 3)


def run(tracks: int = 20, frames: int = 2000, rate_hz: float = 4.0, ego: bool = False,
        decision: str = "paper", seed: int = 0, track: dict | None = None) -> dict:
    rng = np.random.default_rng(seed)
    truth = np.column_stack([rng.uniform(1, 15, tracks), np.arange(tracks) * 1.5 - tracks * 0.75,
                             rng.uniform(-np.pi, np.pi, tracks)])
    warmup = 20
    streams = []
    for _ in range(frames + warmup):
        noise = rng.normal(0, [0.02, 0.02, 0.03], truth.shape)
        z = truth + noise
        streams.append([Detection(float(s), float(x), float(y), float(a))
                        for s, (x, y, a) in zip(rng.uniform(0.7, 0.95, tracks), z)])
    from ..evaluation.runner import make_tracker_config

    tr = Tracker(make_tracker_config({**(track or {}), "decision": decision}))
    pose = np.zeros(3) if ego else None
    wall, cpu, alive = [], [], []
    for k, dets in enumerate(streams):
        t0, c0 = time.perf_counter(), time.thread_time()
        out = tr.step(dets, k / rate_hz, pose)
        c1, t1 = time.thread_time(), time.perf_counter()
        if k >= warmup:
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
            alive.append(len(out))
    ms, cms = np.array(wall) * 1e3, np.array(cpu) * 1e3
    return {"tracks_alive_mean": float(np.mean(alive)), "frames": frames,
            "ms_per_frame_median": round(float(np.median(ms)), 4),
            "ms_per_frame_mean": round(float(np.mean(ms)), 4),
            "ms_per_frame_p95": round(float(np.percentile(ms, 95)), 4),
            "cpu_ms_per_frame_median": round(float(np.median(cms)), 4),
            "numpy_add_us": yardstick_us(),
            "load_average_1min": round(os.getloadavg()[0], 2),
            "decision": decision, "sensor_pose_given": ego, "track": track or {},
            "machine": f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, "
                       f"NumPy {np.__version__}"}


def replay(dataset: str, detector: str = "lines", sequences: int = 8, decision: str = "paper",
           track: dict | None = None, seed: int = 0) -> dict:
    """Median ms per step on `detector`'s detections of the dataset's first `sequences`,
    replayed alone and interleaved with the detector; ego-motion from odometry where every
    frame of a sequence has it."""
    from ..egomotion import make_egomotion
    from ..evaluation.runner import load_sequences, make_tracker_config
    from ..plugins import load_detector

    seqs = load_sequences(dataset, seed)[0][:sequences]
    _, det = load_detector(detector, {})
    dets = [[det.detect(scan) for scan in seq.scans] for seq in seqs]
    config = make_tracker_config({**(track or {}), "decision": decision})

    def timed(interleave: bool) -> tuple[list[float], list[int]]:
        ms, alive = [], []
        for seq, frames in zip(seqs, dets):
            tr, ego = Tracker(config), make_egomotion("odometry" if seq.has_odometry else "none")
            ego.reset(seq.name)
            for scan, d in zip(seq.scans, frames):
                if interleave:
                    det.detect(scan)
                pose = ego.update(scan)
                t0 = time.perf_counter()
                out = tr.step(d, scan.stamp, pose)
                ms.append((time.perf_counter() - t0) * 1e3)
                alive.append(len(out))
        return ms, alive

    alone, alive = timed(False)
    between, _ = timed(True)
    return {"dataset": dataset, "detector": detector, "sequences": len(seqs), "frames": len(alone),
            "tracks_alive_mean": round(float(np.mean(alive)), 2), "decision": decision,
            "ms_per_step_median_replayed": round(float(np.median(alone)), 4),
            "ms_per_step_median_between_detections": round(float(np.median(between)), 4),
            "numpy_add_us": yardstick_us(),
            "load_average_1min": round(os.getloadavg()[0], 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pallet_bench.tracking.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", type=int, default=20)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--ego", action="store_true", help="pass a sensor pose (fixed-frame tracking)")
    ap.add_argument("--decision", choices=("paper", "sprt"), default="paper")
    ap.add_argument("--track", action="append", default=[], metavar="KEY=VALUE", help="a tracker setting")
    ap.add_argument("--replay", metavar="DATASET", help="time the step on a detector's detections of DATASET")
    ap.add_argument("--detector", default="lines", help="with --replay: the detector (default lines)")
    ap.add_argument("--sequences", type=int, default=8, help="with --replay: how many sequences (default 8)")
    args = ap.parse_args(argv)
    track = dict(kv.partition("=")[::2] for kv in args.track)
    if args.replay:
        from ..errors import UserError

        try:
            out = replay(args.replay, args.detector, args.sequences, args.decision, track)
        except UserError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    else:
        out = run(args.tracks, args.frames, ego=args.ego, decision=args.decision, track=track)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
