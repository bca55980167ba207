"""`pallet-bench inspect DATASET [--json FILE]`."""
from __future__ import annotations

import json

from .common import check_distinct, write_json


def add_parser(sub) -> None:
    p = sub.add_parser("inspect", help="summarise a dataset (sequences, frames, beams, rate, labels)")
    p.add_argument("dataset", metavar="DATASET", help="a dataset spec, e.g. pdt:../shared/datasets/pdt")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="FILE", help="also write the summary to FILE")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..sources import open_dataset, summarize

    check_distinct({"--json": args.json}, args.dataset)
    summary = summarize(open_dataset(args.dataset, seed=args.seed))
    print(json.dumps(summary, indent=2))
    if args.json:
        write_json(args.json, summary)
    return 0
