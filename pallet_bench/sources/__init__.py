"""Sources: one module per input, behind one factory keyed by the dataset spec
(``KIND:ARG``, see docs/interfaces.md). Sources know nothing of detectors."""
from __future__ import annotations

import importlib
import os

from ..errors import DatasetError
from .base import Source, summarize

# kind -> "module:class"; modules are imported only when their kind is used, so a
# missing extra (rosbags, pyserial) only matters to the user of that kind.
SOURCES = {
    "sim": "pallet_bench.sources.sim:SimSource",
    "pdt": "pallet_bench.sources.pdt:PDTSource",
    "npz": "pallet_bench.sources.npz:NpzSource",
    "rosbag": "pallet_bench.sources.rosbag:RosbagSource",
    "s3000": "pallet_bench.sources.s3000:S3000Source",
}


def split_spec(spec: str) -> tuple[str, str]:
    kind, sep, arg = spec.partition(":")
    if not sep or not kind:
        raise DatasetError(f"dataset spec '{spec}': expected KIND:ARG with KIND one of {', '.join(SOURCES)}")
    if kind not in SOURCES:
        raise DatasetError(f"dataset spec '{spec}': unknown kind '{kind}'; known: {', '.join(SOURCES)}")
    if not arg:
        raise DatasetError(f"dataset spec '{spec}': nothing after '{kind}:'")
    return kind, arg


def open_dataset(spec: str, *, seed: int = 0, **options) -> Source:
    """The source for a dataset spec, e.g. ``open_dataset("pdt:../shared/datasets/pdt")``."""
    kind, arg = split_spec(spec)
    module_name, cls_name = SOURCES[kind].split(":")
    cls = getattr(importlib.import_module(module_name), cls_name)
    # the shell leaves a '~' after 'KIND:' alone (it is not at the start of a word)
    return cls(spec=spec, arg=os.path.expanduser(arg), seed=seed, **options)


def dataset_seed(spec: str, seed: int = 0) -> int:
    """The seed a dataset is generated from: a `sim:SUITE#seed=N` spec's N, else `seed`."""
    kind, arg = split_spec(spec)
    if kind != "sim":
        return seed
    from .sim import parse_sim_arg

    spec_seed = parse_sim_arg(arg)[1]
    return seed if spec_seed is None else spec_seed


__all__ = ["SOURCES", "Source", "dataset_seed", "open_dataset", "split_spec", "summarize"]
