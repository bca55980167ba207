"""`pallet-bench simulate --suite NAME --seed N --out DIR`: write a simulated suite as
one `.npz` per sequence (`DIR/<sequence name>.npz`), deterministic and atomic."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from ..errors import UserError


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help="write a simulated suite as .npz sequences")
    # the names are written out, not read from the package: that import costs every CLI
    # start ~26 ms (tests/test_sim_suites.py keeps the list complete)
    p.add_argument("--suite", required=True, metavar="NAME",
                   help="a built-in suite (hard, office, smoke, standard) or a path to a suite .toml file")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0); the same seed gives the same bytes")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write DIR/<sequence>.npz into")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..sim.suites import load_suite
    from ..sources.npz import write_sequence

    suite = load_suite(args.suite)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{out}: cannot create folder: {exc.strerror}") from None
    t0 = time.perf_counter()
    frames = 0
    for seq in suite.generate(args.seed):
        try:
            write_sequence(out / f"{seq.name}.npz", seq)
        except OSError as exc:
            raise UserError(f"{out / (seq.name + '.npz')}: cannot write: {exc.strerror}") from None
        frames += len(seq)
    dt = time.perf_counter() - t0
    names = suite.sequence_names()
    n = len(names)
    others = sorted(p.name for p in out.glob("*.npz") if p.stem not in set(names))
    if others:  # `npz:DIR` would read them too
        print(f"note: {out} also holds {len(others)} other .npz file(s), e.g. {others[0]}", file=sys.stderr)
    print(f"wrote {n} sequences, {frames} frames of suite '{suite.name}' (seed {args.seed}) to {out} "
          f"in {dt:.1f} s ({frames / dt:.0f} frames/s)")
    return 0
