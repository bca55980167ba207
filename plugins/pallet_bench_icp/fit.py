"""Fit the `icp` score (a logistic of the residual's parts) on labelled splits:

    python -m pallet_bench_icp.fit --dataset "pdt:../shared/datasets/pdt#train" \\
        --dataset sim:standard --dataset sim:hard --shares 2,1,1 [--free w_wide]

For every frame it runs the detector up to its fitted faces (`ICPDetector._faces`, after
ICP, before suppression) and labels each face: a pallet when within `--near` of a
labelled face with the yaw within 15 deg; not a pallet on every frame known to have none
(PDT Class2), and, on frames with a label, when 0.25-0.6 m from it (the same pallet one
block off; PDT labels one pallet per scan and some scans show a second, so faces further
away are left out). The simulator labels every pallet: there every face > 0.25 m from one
is a negative. Datasets are pooled, each weighing its `--shares` in total.

The fit is P(pallet) = 1 / (1 + exp((residual - score_offset) / score_scale)) with
residual = sum(w_<part> * part), weights >= 0 (each part is a cost; a weight that comes
out negative is dropped and the rest refitted). `--free` fits only the listed weights and
the offset, the others stay at their settings (`--set`); with `--fit-scale` the held
weights keep their ratios but not their scale (`score_scale` is fitted too). The fit is
of faces, the detector's decision is of frames: `--offset accuracy` then sets
`score_offset` where the first dataset's frame-level pallet/no-pallet accuracy at 0.5
is best (the middle of the best offsets). `--cv` estimates how the fit generalises: the
first dataset's frames fall into folds by file (PDT: blocks of 10 file numbers, as the
project's split; else by sequence), each fold is scored by a fit (offset included) on
the other folds and every other dataset, and AP and frame accuracy over all held-out
frames are printed. It prints the settings to paste into `ICPConfig` and the pooled
log-loss. Fit on training splits only: `#test` is for reporting (docs/detectors.md).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from pallet_bench.scorefit import newton_logistic

# residual parts as the detector computes them (`ICPDetector._faces` terms) -> their weight
PARTS = ("block_miss", "missing", "open_miss", "front", "beyond", "view", "unfit", "rmse", "wide", "ahead",
         "inner_empty", "no_inner")
WEIGHTS = ("w_block", "w_missing", "w_open", "w_front", "w_beyond", "w_view", "w_fit", "w_rmse", "w_wide", "w_ahead",
           "w_inner_empty", "w_no_inner")


def parts(terms: dict, cfg) -> np.ndarray:
    """(P, len(PARTS)) residual parts of fitted faces, each in the unit its weight multiplies."""
    cols = [terms["block_miss"], terms["missing"], terms["open_miss"], terms["front"], terms["beyond"],
            np.maximum(terms["view"] - cfg.view_soft_deg, 0.0) / 10.0, 1.0 - terms["fitness"],
            terms["rmse"] / 0.01, terms["wide"], terms["ahead"], terms["inner_empty"], terms["no_inner"]]
    return np.stack([np.asarray(c, np.float64) for c in cols], axis=1)


@dataclass
class Frame:
    """One frame's fitted faces as the fit and the cross-validation need them: the parts of
    every judged face (ok and finite), their centres and directions, the frame's truth."""

    group: tuple
    parts: np.ndarray          # (F, len(PARTS))
    c: np.ndarray              # (F, 2)
    d: np.ndarray              # (F, 2)
    labels: list               # per face: 1, 0 or None (left out of the fit)
    truth: np.ndarray | None
    hidden: np.ndarray | None
    has_pallet: bool | None
    sequence: str
    index: int


def collect(dataset: str, settings: dict, near: float = 0.15) -> list[Frame]:
    """The detector's judged fitted faces on every frame of `dataset` with known poses."""
    from pallet_bench.evaluation.detection import hidden_faces
    from pallet_bench.evaluation.runner import frame_truth
    from pallet_bench.plugins import load_detector
    from pallet_bench.scorefit import face_label
    from pallet_bench.sources import open_dataset

    from .detector import _Beams

    _, det = load_detector("icp", settings)
    cfg = det.config
    far = np.inf if dataset.startswith("sim:") else 0.6
    out = []
    for seq in open_dataset(dataset).sequences():
        if not seq.truth.poses_known:
            continue
        number = seq.meta.get("number") if seq.meta else None
        group = (seq.meta["group"], (number - 1) // 10) if number is not None else (seq.name,)
        gt = seq.truth
        for k, scan in enumerate(seq.scans):
            truth, _, has = frame_truth(seq, k)
            hidden = hidden_faces(gt, k, partly=True)
            if hidden is not None:
                # a partly seen face is a pallet too (the simulator's `partly_visible`)
                truth = gt.in_sensor_frame(k, partly=True)
                has = bool(truth.shape[0])
            with np.errstate(all="ignore"):
                found = det._faces(_Beams(scan, cfg.max_range))
            P, c, d = np.zeros((0, len(PARTS))), np.zeros((0, 2)), np.zeros((0, 2))
            if found is not None:
                _, c, d, terms = found
                P = parts(terms, cfg)
                keep = np.asarray(terms["ok"], bool) & np.isfinite(P).all(axis=1)
                P, c, d = P[keep], c[keep], d[keep]
            labels = [face_label(ck, dk, truth, near, 0.25, far) for ck, dk in zip(c, d)]
            out.append(Frame(group, P, c, d, labels, truth, hidden, has, seq.name, k))
    return out


def training_rows(frames: list[Frame]) -> tuple[np.ndarray, np.ndarray]:
    """Parts (N, len(PARTS)) and labels (N,) of the labelled faces of `frames`."""
    X = [p for f in frames for p, lab in zip(f.parts, f.labels) if lab is not None]
    y = [lab for f in frames for lab in f.labels if lab is not None]
    return np.array(X).reshape(-1, len(PARTS)), np.array(y, np.float64)


def fit(X: np.ndarray, y: np.ndarray, sw: np.ndarray, cfg, free: list[str], l2: float = 1.0,
        fit_scale: bool = False):
    """Settings {score_offset, score_scale (with `fit_scale`), w_...} of the fitted logistic
    and its log-loss; weights not in `free` keep their value in `cfg` (with `fit_scale`,
    their ratios: one coefficient multiplies their sum)."""
    scale = cfg.score_scale
    fixed = np.array([getattr(cfg, w) for w in WEIGHTS])
    use = np.array([w in free for w in WEIGHTS])
    while True:
        held = X[:, ~use] @ fixed[~use]
        if fit_scale:
            A = np.hstack([np.ones((len(X), 1)), -held[:, None], -X[:, use]])
            beta, loss = newton_logistic(A, y, 0.0, l2, sw)
            scale = 1.0 / beta[1] if beta[1] > 0 else np.inf
            beta = np.concatenate([beta[:1], beta[2:]])
        else:
            beta, loss = newton_logistic(np.hstack([np.ones((len(X), 1)), -X[:, use]]), y, -held / scale, l2, sw)
        if not np.isfinite(scale):
            raise ValueError("the held weights came out as a gain: fit without --fit-scale")
        w = fixed.copy()
        w[use] = beta[1:] * scale
        if (w[use] >= 0).all():
            break
        use &= ~(w < 0)                     # a cost that came out as a gain: drop it, refit
        fixed[w < 0] = 0.0
    out = {"score_offset": float(beta[0] * scale)}
    if fit_scale:
        out["score_scale"] = float(scale)
    out.update({name: float(v) for name, v in zip(WEIGHTS, w)})
    return out, loss


def weights_of(settings: dict) -> np.ndarray:
    return np.array([settings[w] for w in WEIGHTS])


def accuracy_offset(frames: list[Frame], w: np.ndarray) -> float:
    """The `score_offset` at which the frame-level pallet/no-pallet accuracy of `frames` is
    best: a frame is called a pallet when its least residual is at most the offset; of the
    best offsets (midpoints between consecutive frames' least residuals), the middle one."""
    least = np.array([(f.parts @ w).min() if len(f.parts) else np.inf for f in frames if f.has_pallet is not None])
    has = np.array([bool(f.has_pallet) for f in frames if f.has_pallet is not None])
    v = np.unique(least[np.isfinite(least)])
    if len(v) == 0:
        raise ValueError("no frame with a judged face to place the offset on")
    cand = np.concatenate([[v[0] - 1.0], 0.5 * (v[:-1] + v[1:]), [v[-1] + 1.0]])
    acc = ((least[None, :] <= cand[:, None]) == has[None, :]).mean(axis=1)
    best = np.flatnonzero(acc == acc.max())
    return float(cand[best[len(best) // 2]])


def frame_data(frames: list[Frame], settings: dict, cfg) -> list:
    """`frames` scored with `settings` and suppressed by the detector's own rule
    (`ICPDetector._suppress`), as the evaluation's FrameData."""
    from pallet_bench.evaluation.detection import frame_data as as_frame_data

    from .detector import ICPDetector

    det = ICPDetector(cfg)
    w, offset = weights_of(settings), settings["score_offset"]
    scale = settings.get("score_scale", cfg.score_scale)
    out = []
    for f in frames:
        score = 1.0 / (1.0 + np.exp(np.minimum((f.parts @ w - offset) / scale, 700.0)))
        out.append(as_frame_data(f.sequence, f.index, det._suppress(score, f.c, f.d), f.truth, f.hidden,
                                 f.has_pallet))
    return out


def fit_all(got: list[list[Frame]], shares, cfg, free, l2, fit_scale, offset_by_accuracy):
    """`fit` on the labelled faces of all datasets pooled by `shares`, the offset then by
    the first dataset's frame accuracy if asked; (settings, log-loss)."""
    from pallet_bench.scorefit import pooled_weights

    sets = [training_rows(g) for g in got]
    X, y = np.vstack([s[0] for s in sets]), np.concatenate([s[1] for s in sets])
    if len(y) == 0 or y.min() == y.max():
        raise ValueError("the datasets gave no faces of both kinds to fit")
    out, loss = fit(X, y, pooled_weights([len(s[1]) for s in sets], shares), cfg, free, l2, fit_scale)
    if offset_by_accuracy:
        out["score_offset"] = accuracy_offset(got[0], weights_of(out))
    return out, loss


def cross_validate(got: list[list[Frame]], shares, cfg, free, l2, fit_scale, offset_by_accuracy):
    """The evaluation of every fold of the first dataset scored by a fit (and offset) on its
    other folds and the other datasets, all held-out frames together; and the fold count."""
    from pallet_bench.evaluation.detection import evaluate_detection

    groups = sorted({f.group for f in got[0]})
    data = []
    for g in groups:
        rest = [f for f in got[0] if f.group != g]
        try:
            out, _ = fit_all([rest] + got[1:], shares, cfg, free, l2, fit_scale, offset_by_accuracy)
        except ValueError as exc:
            raise ValueError(f"--cv: without the fold {'/'.join(map(str, g))}: {exc}") from None
        data += frame_data([f for f in got[0] if f.group == g], out, cfg)
    return evaluate_detection(data, 0.5), len(groups)


def _figures(ev) -> str:
    c = ev.classification
    f4 = lambda v: "n/a" if v is None else f"{v:.4f}"   # None: a figure the data cannot support
    return (f"AP {f4(ev.detection['ap'])}, frame accuracy {f4(c['accuracy'])} "
            f"({c['detected_with_pallet']}/{c['frames_with_pallet']} found, "
            f"{c['flagged_without']}/{c['frames_without']} flagged)")


def main(argv: list[str] | None = None) -> int:
    from pallet_bench.detection import make_config
    from pallet_bench.errors import UserError
    from pallet_bench.evaluation.runner import single_thread_env
    from pallet_bench.scorefit import parse_shares

    from .detector import ICPConfig

    p = argparse.ArgumentParser(prog="python -m pallet_bench_icp.fit", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", action="append", required=True,
                   help="a labelled split, e.g. pdt:DIR#train (repeatable: the faces are pooled)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="detector settings")
    p.add_argument("--shares", help="relative total weight of each --dataset, e.g. 2,1,1 (default equal)")
    p.add_argument("--free", default=",".join(WEIGHTS),
                   help="comma-separated weights to fit (default all); the rest keep their settings")
    p.add_argument("--l2", type=float, default=1.0, help="L2 penalty on the weights (logit units)")
    p.add_argument("--near", type=float, default=0.15, help="metres from a label that count as a hit")
    p.add_argument("--fit-scale", action="store_true",
                   help="fit score_scale too (the held weights keep their ratios)")
    p.add_argument("--offset", choices=("fit", "accuracy"), default="fit",
                   help="score_offset from the logistic fit, or where the first dataset's frame accuracy is best")
    p.add_argument("--cv", action="store_true",
                   help="also cross-validate by file on the first dataset (AP and frame accuracy of held-out folds)")
    args = p.parse_args(argv)
    single_thread_env()
    free = [w.strip() for w in args.free.split(",") if w.strip()]
    if unknown := sorted(set(free) - set(WEIGHTS)):
        print(f"error: --free: unknown weight(s) {', '.join(unknown)}; expected some of {', '.join(WEIGHTS)}",
              file=sys.stderr)
        return 2
    try:
        shares = parse_shares(args.shares, len(args.dataset))
    except ValueError:
        print("error: --shares needs one positive number per --dataset", file=sys.stderr)
        return 2
    try:
        settings = dict(kv.split("=", 1) for kv in args.set)
    except ValueError:
        print("error: --set takes KEY=VALUE", file=sys.stderr)
        return 2
    try:
        cfg = make_config(ICPConfig, settings)
        got = [collect(ds, settings, args.near) for ds in args.dataset]
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    by_accuracy = args.offset == "accuracy"
    try:
        out, loss = fit_all(got, shares, cfg, free, args.l2, args.fit_scale, by_accuracy)
        cv = cross_validate(got, shares, cfg, free, args.l2, args.fit_scale, by_accuracy) if args.cv else None
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for ds, g in zip(args.dataset, got):
        y = training_rows(g)[1]
        print(f"# {ds}: {len(y)} faces ({int(y.sum())} pallets)")
    print(f"# pooled log-loss {loss:.4f}")
    from pallet_bench.evaluation.detection import evaluate_detection
    current = {"score_offset": cfg.score_offset, **{w: getattr(cfg, w) for w in WEIGHTS}}
    for which, settings in (("current", current), ("fitted", out)):
        ev = evaluate_detection(frame_data(got[0], settings, cfg), 0.5)
        print(f"# {args.dataset[0]} with the {which} settings: {_figures(ev)}")
    if cv is not None:
        print(f"# {args.dataset[0]} cross-validated over {cv[1]} folds by file: {_figures(cv[0])}")
    for k, v in out.items():
        print(f"{k} = {v:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
