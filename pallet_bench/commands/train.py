"""`pallet-bench train --detector NAME --dataset SPEC --out WEIGHTS.pt`: train a learned
detector with its plugin's trainer (`DetectorSpec.trainer`)."""
from __future__ import annotations

from ..errors import ConfigError, PluginError
from .common import add_dataset, add_detector_settings


def add_parser(sub) -> None:
    p = sub.add_parser("train", help="train a learned detector (e.g. frcnn)")
    p.add_argument("--detector", required=True, metavar="NAME", help="a registered learned detector")
    add_dataset(p)
    p.add_argument("--out", required=True, metavar="WEIGHTS.pt", help="where to write the weights")
    p.add_argument("--epochs", type=int, metavar="N", help="training epochs (default: the detector's)")
    p.add_argument("--threads", type=int, default=2, metavar="N", help="CPU threads (default 2)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint next to --out")
    add_detector_settings(p)
    p.set_defaults(func=main)


def main(args) -> int:
    from ..plugins import registry

    for flag, v in (("--epochs", args.epochs), ("--threads", args.threads)):
        if v is not None and v < 1:   # 0 was taken as "the default" and -1 trained nothing
            raise ConfigError(f"{flag} {v}: expected an integer >= 1")
    spec = registry().get(args.detector)
    if spec.trainer is None:
        raise PluginError(f"detector '{spec.name}' ({spec.kind}) has no trainer: it cannot be trained")
    return int(spec.trainer(args) or 0)
