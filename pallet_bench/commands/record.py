"""`pallet-bench record --dataset SPEC --out F.npz [--raw F.bin] [--frames N]`: any
source to the .npz format. Ctrl-C or SIGTERM ends it; what was read until then is
written (atomically)."""
from __future__ import annotations

import sys

from .common import add_dataset, check_distinct, check_writable


def add_parser(sub) -> None:
    p = sub.add_parser("record", help="record a dataset (e.g. a live S3000) to .npz",
                       description="Record scans from any source to the .npz format. One sequence goes "
                                   "to OUT; several go to OUT-<name>.npz each. Ctrl-C or SIGTERM stops "
                                   "the recording and keeps everything read so far.")
    add_dataset(p)
    p.add_argument("--out", required=True, metavar="FILE.npz", help="output file")
    p.add_argument("--raw", metavar="FILE.bin", help="also keep the raw serial bytes (s3000 devices; "
                                                       "with FILE.bin.times, the receive times)")
    p.add_argument("--frames", type=int, metavar="N", help="stop after N scans")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..errors import ConfigError, UserError
    from ..recording import Recorder, shielded, stop_on_signals
    from ..sources import open_dataset, split_spec

    if args.frames is not None and args.frames < 1:
        raise ConfigError(f"--frames {args.frames}: expected a positive number")
    check_distinct({"--out": args.out, "--raw": args.raw}, args.dataset)
    out = check_writable(args.out)
    if out.suffix != ".npz":   # `npz:` reads only .npz names: x.txt would hide an archive
        raise ConfigError(f"--out {args.out}: expected a .npz file name (e.g. {args.out}.npz)")
    options = {}
    if args.raw:
        if split_spec(args.dataset)[0] != "s3000":
            raise ConfigError(f"--raw {args.raw}: raw bytes exist only for s3000: sources")
        check_writable(args.raw)
        options["raw"] = args.raw
    if split_spec(args.dataset)[0] == "s3000" and args.frames:
        options["frames"] = args.frames
    rec = Recorder(out)
    interrupted = False
    with stop_on_signals():
        source = open_dataset(args.dataset, seed=args.seed, **options)
        try:
            if source.finite:
                left = args.frames
                for seq in source.sequences():
                    left_now = rec.add_sequence(seq, left)
                    if left is not None:
                        left -= left_now
                        if left <= 0:
                            break
            else:
                for name, scan in source.stream():
                    rec.add(name, scan)
                    if args.frames is not None and rec.frames >= args.frames:
                        break
        except KeyboardInterrupt:
            interrupted = True
        except UserError:
            if rec.frames:             # keep what was read before the source failed, then report
                with shielded():
                    rec.close()
            raise
        with shielded():
            paths = rec.close()
    info = source.extra_info()
    counters = ""
    if "s3000" in info:
        c = info["s3000"]
        counters = (f"; {c['crc_errors']} CRC errors, {c['bytes_skipped']} bytes skipped, "
                    f"{c['truncated']} truncated, {c['disconnects']} disconnects")
    skipped = f"; {rec.geometry_skipped} scans of another geometry not written" if rec.geometry_skipped else ""
    print(f"recorded {rec.frames} frames to {', '.join(map(str, paths))}"
          f"{' (stopped)' if interrupted else ''}{counters}{skipped}", file=sys.stderr)
    return 0
