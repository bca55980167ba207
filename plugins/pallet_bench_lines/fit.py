"""Fit the `lines` score (a logistic of the check's features) on a labelled split:

    python -m pallet_bench_lines.fit --dataset "pdt:../shared/datasets/pdt#train"

For every frame it collects the detector's refined face hypotheses (`_candidates`) and
labels them: a pallet when within `--near` of a labelled face with the yaw within 15 deg;
not a pallet on every frame known to have none (PDT Class2), and, on frames with a label,
when 0.2-0.6 m from it (the same pallet's blocks taken one block off). Hypotheses further
from a label are left out: PDT labels one pallet per scan and some scans show a second.
Several `--dataset`s are pooled, each weighing its `--shares` in total. A logistic regression (L2, `--l2`, Newton steps) gives P(pallet) = 1 / (1 + exp(residual -
score_offset)) with residual = sum(w_<feature> * feature), weights >= 0; it prints the settings
(paste them into `LinesConfig`) and the fitted split's log-loss.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from .detector import FEATURES


def collect(dataset: str, settings: dict, near: float = 0.1):
    """Features (N, F) and labels (N,) of the detector's refined hypotheses on `dataset`.
    Simulated suites label every pallet, so there every hypothesis away from one is a
    negative; on real data only those 0.2-0.6 m from a label are (see the module doc)."""
    from pallet_bench.plugins import load_detector
    from pallet_bench.scorefit import face_label
    from pallet_bench.sources import open_dataset

    from .detector import _Beams

    _, det = load_detector("lines", settings)
    cfg = det.config
    far = np.inf if dataset.startswith("sim:") else 0.6
    X, y = [], []
    for seq in open_dataset(dataset).sequences():
        if not seq.truth.poses_known:
            continue
        for k, scan in enumerate(seq.scans):
            gt = seq.truth.in_sensor_frame(k, partly=True)     # a partly seen face is a pallet too
            with np.errstate(all="ignore"):
                beams = _Beams(scan, cfg.max_range).cluster(cfg.jump_min, cfg.jump_ratio)
                for model in det._models:
                    c, d, feats, ok = det._candidates(beams, model)
                    for ck, dk, f in zip(c[ok], d[ok], feats[ok]):
                        label = face_label(ck, dk, gt, near, 0.2, far)
                        if label is not None:
                            X.append(f), y.append(label)
    return np.array(X).reshape(-1, len(FEATURES)), np.array(y)


def logistic_fit(X: np.ndarray, y: np.ndarray, l2: float = 1.0, iterations: int = 50,
                 sample_weight: np.ndarray | None = None):
    """Weights w and intercept b of P(y=1) = sigmoid(b - X @ w), by Newton's method;
    returns (w, b, the weighted mean log-loss)."""
    from pallet_bench.scorefit import newton_logistic

    A = np.hstack([np.ones((len(X), 1)), -X])
    beta, loss = newton_logistic(A, y, l2=l2, sample_weight=sample_weight, iterations=iterations)
    return beta[1:], float(beta[0]), loss


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pallet_bench_lines.fit", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", action="append", required=True,
                   help="a labelled split, e.g. pdt:DIR#train (repeatable: the hypotheses are pooled)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="detector settings")
    p.add_argument("--shares", help="relative total weight of each --dataset, e.g. 3,1 (default equal)")
    p.add_argument("--l2", type=float, default=1.0, help="L2 penalty on the weights")
    p.add_argument("--near", type=float, default=0.1, help="metres from a label that count as a hit")
    args = p.parse_args(argv)
    from pallet_bench.scorefit import parse_shares, pooled_weights

    settings = dict(kv.split("=", 1) for kv in args.set)
    try:
        shares = parse_shares(args.shares, len(args.dataset))
    except ValueError:
        print("error: --shares needs one positive number per --dataset", file=sys.stderr)
        return 2
    parts = [collect(ds, settings, args.near) for ds in args.dataset]
    X, y = np.vstack([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    sw = pooled_weights([len(p[1]) for p in parts], shares)
    if len(y) == 0 or y.min() == y.max():
        print("error: the dataset gave no hypotheses of both kinds to fit", file=sys.stderr)
        return 2
    # every feature is a cost by construction: a weight that comes out negative (features
    # overlap) is dropped and the rest refitted, so each weight keeps its meaning
    use = np.ones(X.shape[1], bool)
    while True:
        wu, b, loss = logistic_fit(X[:, use], y, args.l2, sample_weight=sw)
        w = np.zeros(X.shape[1])
        w[use] = wu
        if (w >= 0).all():
            break
        use &= w > 0
    print(f"# {len(y)} hypotheses ({int(y.sum())} pallets), log-loss {loss:.4f}")
    print(f"score_offset = {b:.3f}")
    for name, wk in zip(FEATURES, w):
        print(f"w_{name} = {wk:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
