"""`pallet-bench live --dataset s3000:DEVICE --detector NAME`: detector and tracker on
the live stream, printing each pallet as it is confirmed."""
from __future__ import annotations

import sys
import threading

from .common import add_dataset, add_detector_settings, check_distinct, check_writable, write_json


def add_parser(sub) -> None:
    p = sub.add_parser("live", help="detect and track pallets on a live scanner (or any dataset)",
                       description="Run a detector and the shared tracker on a live stream at the sensor's "
                                   "rate and print every confirmed pallet (one line: time, id, x, y in metres "
                                   "and yaw in degrees, in the sensor frame). Scans the detector cannot keep up "
                                   "with are dropped and counted. Works on any dataset; --realtime paces a "
                                   "recording at its stamps. Ctrl-C ends it (exit 0).")
    add_dataset(p)
    p.add_argument("--detector", required=True, metavar="NAME")
    add_detector_settings(p)
    p.add_argument("--egomotion", default="none", choices=["none", "odometry", "kiss-icp"])
    p.add_argument("--realtime", action="store_true", help="pace a recording at its stamps (drop like live)")
    p.add_argument("--frames", type=int, metavar="N", help="stop after N scans arrived")
    p.add_argument("--json", metavar="FILE", help="write the counters and latency summary to FILE")
    p.add_argument("--trace", metavar="FILE.csv", help="per processed scan: sensor scan number, arrival and "
                                                       "done times (host monotonic s), detections")
    p.set_defaults(func=main)


def _report_first_error():
    seen = []

    def report(scan, exc):
        if not seen:
            seen.append(exc)
            print(f"live: warning: detector failed on the scan at t={scan.stamp:.3f}: {type(exc).__name__}: "
                  f"{exc} (such scans are skipped and counted)", file=sys.stderr, flush=True)
    return report


def _write_trace(path: str, rows) -> None:
    import os

    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        fh.write("scan_number,arrival_s,done_s,detections\n")
        for number, arrival, done, n in rows:
            fh.write(f"{'' if number is None else number},{arrival:.6f},{done:.6f},{n}\n")
    os.replace(tmp, path)


def _egomotion(name: str):
    if name == "none":
        return None
    from ..errors import ConfigError
    try:
        from ..egomotion import make_egomotion
    except ImportError:
        raise ConfigError(f"--egomotion {name}: ego-motion is not part of this build") from None
    return make_egomotion(name)


# An endless stream must not grow the tracker's memory: keep 10 s of history at 16 Hz
# and the last few hundred dead tracks.
LIVE_TRACKER_LIMITS = {"history_frames": 160, "dead_tracks_kept": 256}


def main(args) -> int:
    try:
        return _main(args)
    except KeyboardInterrupt:        # Ctrl-C during start-up: nothing ran, nothing to report
        print("live: stopped before the first scan", file=sys.stderr)
        return 0


def _main(args) -> int:
    from ..detection import parse_settings
    from ..errors import ConfigError
    from ..live import LivePipeline
    from ..plugins import load_detector
    from ..recording import stop_on_signals
    from ..sources import open_dataset
    from ..tracking import Tracker, TrackerConfig

    if args.frames is not None and args.frames < 1:
        raise ConfigError(f"--frames {args.frames}: expected a positive number")
    check_distinct({"--json": args.json, "--trace": args.trace}, args.dataset)
    _, detector = load_detector(args.detector, parse_settings(args.settings, args.config))
    tracker_config = TrackerConfig(**LIVE_TRACKER_LIMITS)
    ego = _egomotion(args.egomotion)
    source = open_dataset(args.dataset, seed=args.seed)
    stop = threading.Event()

    def confirmed(c) -> None:
        print(c.line(), flush=True)
        # the CLI's stdout outlives its reader (`| head`) so that files are not lost; the
        # confirmations are this command's output, so a stdout gone ends the stream as Ctrl-C does
        if getattr(sys.stdout, "failed", None) is not None:
            stop.set()

    pipe = LivePipeline(
        detector, lambda: Tracker(tracker_config), ego, on_confirm=confirmed, on_start=lambda scan: print(
            f"live: receiving {scan.beams}-beam scans from {args.dataset}; confirmed pallets below "
            f"(t, id, x, y in m, yaw in deg, sensor frame); Ctrl-C ends", file=sys.stderr, flush=True),
        on_error=_report_first_error())
    if args.json:   # before the run: a live session may last hours and its summary comes at the end
        check_writable(args.json, stream_ok=True)
    if args.trace:
        check_writable(args.trace)
        pipe.trace = []
    with stop_on_signals():
        try:
            pipe.run(source, realtime=args.realtime, max_frames=args.frames, stop=stop)
        except KeyboardInterrupt:
            pass
    if args.trace:
        _write_trace(args.trace, pipe.trace)
    summary = pipe.stats.summary()
    extra = source.extra_info().get("s3000")
    if extra:
        summary["s3000"] = extra
    crc = f", {extra['crc_errors']} CRC errors, {extra['disconnects']} disconnects" if extra else ""
    lat = summary["latency_ms"]
    errors = f", {summary['detector_errors']} detector errors" if summary["detector_errors"] else ""
    print(f"frames {summary['frames']}, processed {summary['processed']}, dropped {summary['dropped']}, "
          f"confirmed {summary['confirmed']}{errors}{crc}; latency median {lat['median']} ms, p95 {lat['p95']} ms",
          file=sys.stderr)
    if args.json:
        write_json(args.json, summary)
    return 0
