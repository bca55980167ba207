"""Train the fine stage (fine.py) on top of a weights file whose region network and
classifier are kept (issue 6):

    python -m pallet_bench_frcnn.fine_train --base plugins/pallet_bench_frcnn/weights/frcnn_fast.pt \\
        --dataset 'pdt:../shared/datasets/pdt#train,sim:standard,sim:hard' --out W.pt --seed 0

Samples are the detector's own regions: each frame (PDT frames also as `--copies`
augmented copies, every `--sim-stride`-th simulated frame once) goes through the region
network (12 regions, not the run time's 5, whatever the classifier scores); every region
gets its face pose fitted as at run time, and the 1 cm face-frame image at that pose is a positive when the pose lies
within 10 cm and 15 deg of a labelled face, a negative when it is more than 0.3 m (the
evaluation's matching distance) from every face, and left out in between. Labelled
faces at slightly jittered poses add positives. The epoch is chosen by frame accuracy
on PDT #train files held out by blocks (`retrain.is_validation`, never #test), where
the shipped classifier was not trained either.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

POS_M, POS_DEG, NEG_M = 0.10, 15.0, 0.30


def _label(face, truth) -> int:
    """1 positive, 0 negative, -1 left out."""
    if len(truth) == 0:
        return 0
    d = np.hypot(truth[:, 0] - face[0], truth[:, 1] - face[1])
    k = int(np.argmin(d))
    dyaw = abs(np.degrees(np.angle(np.exp(1j * (truth[k, 2] - face[2])))))
    if d[k] <= POS_M and dyaw <= POS_DEG:
        return 1
    return 0 if d[k] > NEG_M else -1


def mine(det, frames, seed: int, copies: int, jitter_pos: int = 1, n_regions: int = 12):
    """(images uint8 (N, 1, H, W), labels (N,)) of the fine stage's training samples."""
    from .augment import augment_points
    from .fine import face_images
    from .pose import fit_face, points_in_box

    rng = np.random.default_rng([seed, 11])
    xs, ys = [], []
    heads = det.region.roi_heads
    keep = heads.detections_per_img, heads.score_thresh
    # More regions than at run time, whatever the classifier says: negatives from every kind of clutter.
    heads.detections_per_img, heads.score_thresh = n_regions, 0.0
    try:
        for fr in frames:
            for copy in range(1 + copies):
                pts, truth = (fr.points, fr.faces) if copy == 0 else augment_points(fr.points, fr.faces, rng)
                boxes, _ = det.regions(det.bitmap(pts))
                faces, labels = [], []
                for box in boxes:
                    f = fit_face(points_in_box(pts, det.grid, box))
                    if f is not None and (lab := _label(f, truth)) >= 0:
                        faces.append(f)
                        labels.append(lab)
                for f in truth:
                    for _ in range(jitter_pos):
                        a = rng.uniform(-0.03, 0.03, 2)
                        faces.append((f[0] + a[0], f[1] + a[1], f[2] + np.radians(rng.uniform(-3, 3))))
                        labels.append(1)
                if faces:
                    xs.append(face_images(pts, faces).astype(np.uint8))
                    ys.append(np.array(labels, np.int64))
    finally:
        heads.detections_per_img, heads.score_thresh = keep
    return np.concatenate(xs), np.concatenate(ys)


def validation_set(det, frames):
    """Per validation frame the detector's regions as at run time: (images of the fitted
    ones, their frame, the classifier score of each region and whether it was fitted)."""
    from .fine import face_images
    from .pose import fit_face, points_in_box

    imgs, owner, coarse = [], [], []
    for i, fr in enumerate(frames):
        boxes, scores = det.regions(det.bitmap(fr.points))
        keep = scores >= det.config.score_min
        for box, s in zip(boxes[keep], scores[keep]):
            f = fit_face(points_in_box(fr.points, det.grid, box))
            coarse.append((i, float(s), f is not None))
            if f is not None:
                imgs.append(face_images(fr.points, [f]))
                owner.append(i)
    x = np.concatenate(imgs) if imgs else np.zeros((0, 1, 1, 1), np.float32)
    return x, np.array(owner, np.int64), coarse


def frame_accuracy(frames, coarse, fine_scores=None) -> dict:
    """Frame test at 0.5 with the classifier's scores, or the fine stage's where fitted."""
    best = np.zeros(len(frames))
    it = iter(fine_scores) if fine_scores is not None else None
    for i, s, fitted in coarse:
        if it is not None and fitted:
            s = float(next(it))
        best[i] = max(best[i], s)
    pos = np.array([len(f.faces) > 0 for f in frames])
    flagged = best >= 0.5
    return {"accuracy": round(float((flagged == pos).mean()), 5), "pos_found": int((flagged & pos).sum()),
            "pos": int(pos.sum()), "neg_flagged": int((flagged & ~pos).sum()), "neg": int((~pos).sum())}


def augment(x, g):
    """Fine images (N, 1, H, W): mirror along the face, dropout of 0..20 % of the occupied pixels."""
    import torch

    x = x.float()
    flip = torch.rand(x.shape[0], generator=g) < 0.5
    x[flip] = x[flip].flip(-1)
    keep = torch.rand(x.shape, generator=g) >= torch.rand(x.shape[0], 1, 1, 1, generator=g) * 0.2
    return x * keep


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", required=True, help="weights file whose region network and classifier are kept")
    p.add_argument("--dataset", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--sim-stride", type=int, default=6, help="use every n-th simulated frame")
    p.add_argument("--copies", type=int, default=2, help="augmented copies of each PDT frame")
    p.add_argument("--neg-weight", type=float, default=2.0, help="loss weight of the negatives")
    p.add_argument("--kind", default="fine1")
    p.add_argument("--cache", help="file to keep the mined samples in between runs")
    p.add_argument("--last", action="store_true",
                   help="keep the final epoch (default: the best on the validation fold)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)

    import dataclasses

    import torch

    from . import weights as wfile
    from .config import FrcnnConfig
    from .data import load_frames
    from .detector import FrcnnDetector
    from .fine import build_fine
    from .retrain import VALIDATION_FOLD, is_validation, no_validation_fold
    from .train import sample_epoch

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    t0 = time.perf_counter()
    det = FrcnnDetector(FrcnnConfig(weights=args.base))
    frames, sensor = load_frames(args.dataset, seed=args.seed)
    frames = [f for i, f in enumerate(frames) if f.group.startswith("pdt:") or i % args.sim_stride == 0]
    val = [f for f in frames if is_validation(f.group)]
    train = [f for f in frames if not is_validation(f.group)]
    if not val:
        print(no_validation_fold(args.dataset, "measure the epochs on; add them"), file=sys.stderr)
        return 2
    real = [f for f in train if f.group.startswith("pdt:")]
    sim = [f for f in train if not f.group.startswith("pdt:")]
    cache = Path(args.cache) if args.cache else None
    if cache is not None and cache.is_file():
        c = torch.load(cache, weights_only=True)
        xs, ys, vx, vowner = c["xs"], c["ys"], c["vx"], c["vowner"].numpy()
        vcoarse = [tuple(r) for r in c["vcoarse"]]
    else:
        parts = [mine(det, real, args.seed, args.copies)] + ([mine(det, sim, args.seed + 1, 0)] if sim else [])
        xs = torch.from_numpy(np.concatenate([q[0] for q in parts]))
        ys = torch.from_numpy(np.concatenate([q[1] for q in parts]))
        vx, vowner, vcoarse = validation_set(det, val)
        vx = torch.from_numpy(vx)
        if cache is not None:
            torch.save({"xs": xs, "ys": ys, "vx": vx, "vowner": torch.from_numpy(vowner),
                        "vcoarse": [list(r) for r in vcoarse]}, cache)
    t_mined = time.perf_counter() - t0
    base_val = frame_accuracy(val, vcoarse)
    print(f"train {len(train)} frames -> {len(ys)} samples ({int(ys.sum())} positive); validation {len(val)} "
          f"PDT frames, classifier alone {json.dumps(base_val)}; mined in {t_mined:.0f} s", file=sys.stderr)

    net = build_fine(args.kind)
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3, weight_decay=1e-3)
    w = torch.tensor([args.neg_weight, 1.0])
    g = torch.Generator().manual_seed(args.seed * 1000 + 777)
    log, best = [], None
    for epoch in range(args.epochs):
        for grp in opt.param_groups:
            grp["lr"] = 2e-3 * 0.5 * (1 + np.cos(np.pi * epoch / args.epochs))
        loss = sample_epoch(net, opt, xs, ys, g, augment=augment, weight=w)
        net.eval()
        with torch.inference_mode():
            s = torch.softmax(net(vx.float()), 1)[:, 1].numpy() if len(vx) else np.zeros(0)
        v = frame_accuracy(val, vcoarse, s)
        log.append({"epoch": epoch + 1, "loss": round(loss, 5), **v})
        print(json.dumps(log[-1]), file=sys.stderr)
        # ties: the later (lower learning rate) epoch
        if epoch == args.epochs - 1 if args.last else best is None or v["accuracy"] >= best[0]:
            best = (v["accuracy"], epoch + 1, {k: t.clone() for k, t in net.state_dict().items()})

    base = wfile.load(Path(args.base))
    meta = dict(base["meta"])
    meta["arch"] = dataclasses.replace(det.arch, fine=args.kind).to_meta()
    meta["fine_training"] = {
        "command": "python -m pallet_bench_frcnn.fine_train " + " ".join(
            a if a.startswith("--") else repr(a) for a in (argv if argv is not None else sys.argv[1:])),
        "dataset": args.dataset, "seed": args.seed, "base": str(args.base), "base_sha256": det.weights_sha256,
        "chosen_epoch": best[1], "epoch_rule": "last" if args.last else "best on the validation fold",
        "validation": VALIDATION_FOLD,
        "validation_classifier_alone": base_val, "log": log, "samples": int(len(ys)), "positives": int(ys.sum()),
        "seconds_mining": round(t_mined, 1), "seconds": round(time.perf_counter() - t0, 1), "torch": torch.__version__}
    digest = wfile.save(Path(args.out), meta, base["region"], base["classifier"], best[2])
    print(json.dumps({"weights": args.out, "sha256": digest, "chosen_epoch": best[1],
                      "validation": log[best[1] - 1], "classifier_alone": base_val}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
