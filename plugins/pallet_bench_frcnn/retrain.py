"""Retrain only the classifier of a weights file, for scenes it has not seen (issue 6).

The region network of `--base` is kept fixed; a fresh classifier (same architecture, so
the detector loads it unchanged) is trained on region images mined with it from many
scenes (PDT #train and the simulator's cluttered suites), with augmentation of the
region images (flips, quarter turns, point dropout, stray points) and weight decay.
The epoch is chosen on a validation fold of PDT #train held out *by file blocks* (never
#test):

    python -m pallet_bench_frcnn.retrain --base plugins/pallet_bench_frcnn/weights/frcnn_fast.pt \\
        --dataset 'pdt:../shared/datasets/pdt#train,sim:standard,sim:hard' --out W.pt --seed 0

With `--members K` it trains K classifiers from seeds seed..seed+K-1 on the same region
images and stores their mean (members.py); with `--last` the final epoch is kept instead
of the best one, so the validation figure stays a held-out one; with `--no-validation` the
fold is trained on too (more real scenes) and the final epoch is kept.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

from .config import MAX_MEMBERS

_PDT_FILE = re.compile(r"Class([12])/Scan(\d+)$")


# what `is_validation` holds out, for messages and weights metadata
VALIDATION_FOLD = "PDT #train blocks b%4==2, (b//4)%2==0"


def no_validation_fold(dataset: str, purpose: str) -> str:
    """The error line of a tool whose `dataset` holds no file of the validation fold."""
    return (f"error: --dataset {dataset} holds no PDT #train file of the validation fold (blocks "
            f"b%4==2, (b//4)%2==0, e.g. Class1/Scan21-30) to {purpose}")


def is_validation(group: str) -> bool:
    """PDT #train files in every other third block of 10 (blocks b with b % 4 == 2 and
    (b // 4) % 2 == 0): whole scenes, like the #test split, about 1/6 of #train."""
    m = _PDT_FILE.search(group)
    if not m or not group.startswith("pdt:"):
        return False
    b = (int(m.group(2)) - 1) // 10
    return b % 4 == 2 and (b // 4) % 2 == 0


def augment_crops(x, g):
    """Region images (N, 1, c, c) in [0, 1]: mirror, the paper's quarter turns (30 %),
    dropout of 0..25 % of the occupied pixels, a few stray points."""
    import torch

    x = x.float().clone()
    n = x.shape[0]
    flip = torch.rand(n, generator=g) < 0.5
    x[flip] = x[flip].flip(-1)
    turn = torch.rand(n, generator=g)
    k1, k3 = turn < 0.15, (turn >= 0.15) & (turn < 0.3)
    x[k1] = x[k1].rot90(1, (-2, -1))
    x[k3] = x[k3].rot90(3, (-2, -1))
    keep = torch.rand(x.shape, generator=g) >= torch.rand(n, 1, 1, 1, generator=g) * 0.25
    x = x * keep
    stray = torch.rand(x.shape, generator=g) < 0.004
    return torch.where(stray, torch.ones_like(x), x)


def frame_scores(region, frames, arch):
    """Region images of the detector's regions of every frame (as FrcnnDetector) and their frame index."""
    import torch

    from .classifier import crop_regions

    crops, owner = [], []
    region.eval()
    with torch.inference_mode():
        for i, fr in enumerate(frames):
            img = torch.from_numpy(arch.grid_obj.render(fr.points, value=1, dtype=np.float32))[None]
            boxes = region([img])[0]["boxes"]
            crops.append(crop_regions(img, boxes, arch.crop))
            owner += [i] * boxes.shape[0]
    if not crops:
        return torch.zeros((0, 1, arch.crop, arch.crop)), np.zeros(0, np.int64)
    return torch.cat(crops), np.array(owner, np.int64)


def frame_accuracy(clf, crops, owner, frames) -> dict:
    import torch

    clf.eval()
    with torch.inference_mode():
        s = torch.softmax(clf(crops), 1)[:, 1].numpy() if len(owner) else np.zeros(0)
    best = np.zeros(len(frames))
    np.maximum.at(best, owner, s)
    pos = np.array([len(f.faces) > 0 for f in frames])
    flagged = best >= 0.5
    return {"accuracy": float((flagged == pos).mean()), "pos_found": int((flagged & pos).sum()),
            "pos": int(pos.sum()), "neg_flagged": int((flagged & ~pos).sum()), "neg": int((~pos).sum())}


def train_classifiers(arch, xs, ys, validate, *, seed: int, epochs: int, members: int = 1, last: bool = False,
                      neg_weight: float = 2.0, weight_decay: float = 1e-3, plain: bool = False):
    """Train `members` classifiers of `arch` on region images (xs, ys), member k from seed
    seed + k, side by side epoch by epoch; `validate(classifier) -> {"accuracy": ..}` scores
    them together (their mean, members.py) after every epoch. Returns (the state_dict of the
    best epoch, or of the last with `last`; the per-epoch log; that epoch's number)."""
    import torch

    from .classifier import build_classifier
    from .members import MeanOfMembers
    from .train import sample_epoch

    if members < 1 or epochs < 1:
        raise ValueError(f"need members >= 1 and epochs >= 1, not {members} and {epochs}")
    nets, opts, gens = [], [], []
    for k in range(members):
        if members > 1:
            # Each member from its own seed, so a run with --cache (no mining drew from torch's
            # generator) trains the same members. A single classifier keeps the generator as
            # mining left it: that is how the shipped single-classifier weights were made.
            torch.manual_seed(seed + k)
        nets.append(build_classifier(arch.classifier, arch.crop))
        opts.append(torch.optim.AdamW(nets[-1].parameters(), lr=2e-3, weight_decay=weight_decay))
        gens.append(torch.Generator().manual_seed((seed + k) * 1000 + 501))
    clf = nets[0] if members == 1 else MeanOfMembers(nets)
    # A wrongly flagged empty frame is the error that does not generalise: weight negatives up.
    w = torch.tensor([neg_weight, 1.0])
    log, best = [], None
    for epoch in range(epochs):
        losses = []
        for net, opt, g in zip(nets, opts, gens):
            for grp in opt.param_groups:
                grp["lr"] = 2e-3 * 0.5 * (1 + np.cos(np.pi * epoch / epochs))
            losses.append(sample_epoch(net, opt, xs, ys, g, augment=None if plain else augment_crops,
                                       weight=None if plain else w))
        v = validate(clf)
        log.append({"epoch": epoch + 1, "loss": round(float(np.mean(losses)), 5), **v})
        print(json.dumps(log[-1]), file=sys.stderr)
        if epoch == epochs - 1 if last else best is None or v["accuracy"] > best[0]:
            best = (v.get("accuracy"), epoch + 1, {k: t.clone() for k, t in clf.state_dict().items()})
    return best[2], log, best[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", required=True, help="weights file whose region network is kept")
    p.add_argument("--dataset", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=14)
    p.add_argument("--sim-stride", type=int, default=4, help="use every n-th simulated frame")
    p.add_argument("--copies", type=int, default=1, help="augmented copies of each frame to mine")
    p.add_argument("--cache", help="file to keep the mined region images in between runs")
    p.add_argument("--neg-weight", type=float, default=2.0, help="loss weight of the negatives")
    p.add_argument("--weight-decay", type=float, default=1e-3)
    p.add_argument("--plain", action="store_true",
                   help="the original recipe for comparison: no region-image augmentation, unweighted loss")
    p.add_argument("--members", type=int, default=1, help="classifiers from seeds seed..seed+K-1, averaged")
    p.add_argument("--last", action="store_true",
                   help="keep the final epoch (default: the best on the validation fold)")
    p.add_argument("--no-validation", action="store_true",
                   help="train on the validation fold too and keep the final epoch (implies --last)")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    if not 1 <= args.members <= MAX_MEMBERS or args.epochs < 1:
        p.error(f"--members must be 1..{MAX_MEMBERS} and --epochs >= 1")
    if args.no_validation:
        args.last = True   # nothing is held out to choose an epoch with

    import torch

    from . import weights as wfile
    from .config import Arch
    from .crops import build_crop_set
    from .data import load_frames
    from .detector import build_networks

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    t0 = time.perf_counter()
    base = wfile.load(Path(args.base))
    arch = Arch.from_meta(base["meta"]["arch"])
    # one classifier is built beside the region network whatever the base holds: building
    # draws from torch's generator, and the shipped weights were made after exactly this draw
    region, _ = build_networks(dataclasses.replace(arch, members=1))
    region.load_state_dict(base["region"])
    region.eval()
    frames, sensor = load_frames(args.dataset, seed=args.seed)
    frames = [f for i, f in enumerate(frames)
              if f.group.startswith("pdt:") or i % args.sim_stride == 0]
    held = (lambda g: False) if args.no_validation else is_validation
    val = [f for f in frames if held(f.group)]
    train = [f for f in frames if not held(f.group)]
    print(f"train {len(train)} frames ({sum(len(f.faces) > 0 for f in train)} with a pallet), "
          f"validation {len(val)} PDT frames", file=sys.stderr)
    if not val and not args.no_validation:
        print(no_validation_fold(args.dataset, "choose the epoch on; add them or use --no-validation"), file=sys.stderr)
        return 2
    cache = Path(args.cache) if args.cache else None
    if cache is not None and cache.is_file():
        saved = torch.load(cache, weights_only=True)
        # a cache mined without the fold holds other training images: never mix the two
        if bool(saved.get("no_validation", False)) != args.no_validation:
            print(f"error: --cache {cache} was mined {'with' if args.no_validation else 'without'} a validation "
                  f"fold held out; use another --cache file", file=sys.stderr)
            return 2
        xs, ys, vcrops, vowner = (saved[k] for k in ("xs", "ys", "vcrops", "vowner"))
        vowner = vowner.numpy()
    else:
        # Real scenes get augmented copies (more varied PDT negatives); the simulator is varied already.
        real = [f for f in train if f.group.startswith("pdt:")]
        sim = [f for f in train if not f.group.startswith("pdt:")]
        parts = [build_crop_set(real, arch, args.seed, region, augmented_copies=args.copies)]
        if sim:
            parts.append(build_crop_set(sim, arch, args.seed + 1, region, augmented_copies=0))
        xs, ys = torch.cat([q[0] for q in parts]), torch.cat([q[1] for q in parts])
        vcrops, vowner = frame_scores(region, val, arch)
        if cache is not None:
            torch.save({"xs": xs, "ys": ys, "vcrops": vcrops, "vowner": torch.from_numpy(vowner),
                        "no_validation": torch.tensor(args.no_validation)}, cache)
    print(f"{len(ys)} region images ({int(ys.sum())} positive), mined in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr)

    state, log, chosen = train_classifiers(
        arch, xs, ys, (lambda clf: frame_accuracy(clf, vcrops, vowner, val)) if val else (lambda clf: {}),
        seed=args.seed, epochs=args.epochs,
        members=args.members, last=args.last, neg_weight=args.neg_weight, weight_decay=args.weight_decay,
        plain=args.plain)

    meta = dict(base["meta"])
    meta["arch"] = dict(meta["arch"], members=args.members)
    meta.update({
        "dataset": args.dataset, "seed": args.seed,
        "command": "python -m pallet_bench_frcnn.retrain " + " ".join(
            f"{a}" if a.startswith("--") else repr(a) for a in (argv if argv is not None else sys.argv[1:])),
        "trained_for": dict(sensor, note=f"region network: {base['meta'].get('dataset')}; classifier: {args.dataset}"),
        "classifier_retrain": {"base": str(args.base), "base_sha256": wfile.sha256(Path(args.base)),
                               "chosen_epoch": chosen, "members": args.members,
                               "epoch_rule": "last" if args.last else "best on the validation fold",
                               "validation": "none (trained on)" if args.no_validation
                               else VALIDATION_FOLD,
                               "log": log, "samples": int(len(ys)), "positives": int(ys.sum()),
                               "seconds": round(time.perf_counter() - t0, 1)},
    })
    # The region network's face range is PDT's; the detector's range warning uses it.
    meta["trained_for"]["face_range_m"] = base["meta"]["trained_for"].get("face_range_m")
    # a base's fine stage (fine.py) rescores the fitted faces, not the classifier's output: kept
    digest = wfile.save(Path(args.out), meta, base["region"], state, base.get("fine"))
    print(json.dumps({"weights": args.out, "sha256": digest, "chosen_epoch": chosen,
                      "validation": log[chosen - 1] if val else "none (trained on)"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
