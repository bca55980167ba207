"""`pallet-bench cv --detector NAME --dataset SPEC --folds K [--json FILE]`: k-fold
cross-validation with the plugin's `DetectorSpec.cross_validator`."""
from __future__ import annotations

from ..errors import ConfigError, PluginError
from .common import add_dataset, add_detector_settings


def add_parser(sub) -> None:
    p = sub.add_parser("cv", help="k-fold cross-validation of a learned detector (folds split by sequence)")
    p.add_argument("--detector", required=True, metavar="NAME", help="a registered learned detector")
    add_dataset(p)
    p.add_argument("--folds", type=int, default=10, metavar="K", help="number of folds (default 10)")
    p.add_argument("--epochs", type=int, metavar="N", help="training epochs per fold (default: the detector's)")
    p.add_argument("--threads", type=int, default=2, metavar="N", help="CPU threads (default 2)")
    p.add_argument("--json", metavar="FILE", help="also write the per-fold results as JSON")
    add_detector_settings(p)
    p.set_defaults(func=main)


def main(args) -> int:
    from ..plugins import registry

    for flag, v in (("--epochs", args.epochs), ("--threads", args.threads)):
        if v is not None and v < 1:   # 0 was taken as "the default" and -1 trained nothing
            raise ConfigError(f"{flag} {v}: expected an integer >= 1")
    spec = registry().get(args.detector)
    if spec.cross_validator is None:
        raise PluginError(f"detector '{spec.name}' ({spec.kind}) has no cross-validator: it cannot be cross-validated")
    return int(spec.cross_validator(args) or 0)
