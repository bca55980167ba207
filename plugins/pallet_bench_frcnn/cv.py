"""`pallet-bench cv --detector frcnn`: the paper's k-fold cross-validation of the
classifier. Folds are split by sequence (for PDT: one file, its 4 scans), so no scan of
a sequence is ever both trained on and tested. Per fold a fresh classifier is trained on
the region images of the other folds and tested on the held-out fold:

- `region_accuracy`: the share of held-out region images classified right (positives:
  the labelled face boxes and region proposals overlapping them; negatives: proposals
  elsewhere and random boxes around scan points; the same definitions as training);
- `frame_accuracy`: the paper's Class1/Class2 test on held-out frames: a frame is
  "pallet" when any of the detector's regions scores >= 0.5.

Both are also recorded after every epoch (`curve`), to show how many epochs suffice.
Region images are mined once and shared by the folds.

Region proposals come from the region network of the weights (`--set weights=`, default
the shipped ones of `--set config=`), which is held fixed: only the classifier is
cross-validated."""
from __future__ import annotations

import json
import sys
import time

import numpy as np

from pallet_bench.detection import make_config, parse_settings
from pallet_bench.errors import require

from .config import FrcnnConfig


def _frame_regions(region, frames, arch):
    """Per frame: the crops of the detector's own regions (what it classifies at run time)."""
    import torch

    from .classifier import crop_regions

    out = []
    region.eval()
    with torch.inference_mode():
        for fr in frames:
            img = torch.from_numpy(arch.grid_obj.render(fr.points, 1, np.float32))[None]
            boxes = region([img])[0]["boxes"]
            out.append(crop_regions(img, boxes, arch.crop).half())
    return out


def main(args) -> int:
    torch = require("torch", "frcnn", "cross-validating the frcnn detector")
    from pallet_bench.commands.common import check_writable, write_json

    from .classifier import build_classifier
    from .crops import build_crop_set
    from .data import fold_of_groups, load_frames
    from .detector import FrcnnDetector
    from .train import EPOCHS, classifier_epoch, lr_at, make_optimizer, progress_bar, seed_everything

    cfg = make_config(FrcnnConfig, parse_settings(getattr(args, "settings", []), getattr(args, "config", None)))
    if args.json:
        check_writable(args.json)
    torch.set_num_threads(max(1, int(getattr(args, "threads", 0) or 2)))
    det = FrcnnDetector(cfg)
    arch = det.arch
    frames, _ = load_frames(args.dataset, seed=args.seed)
    fold = fold_of_groups([f.group for f in frames], args.folds, args.seed)
    frame_fold = np.array([fold[f.group] for f in frames])
    epochs = int(args.epochs) if getattr(args, "epochs", None) else EPOCHS.get(arch.name, (1, 6))[1]
    t0 = time.perf_counter()
    # Region images of every frame, once: unaugmented copies (tested) and augmented ones (trained on only).
    xs_all, ys_all, src_frame, src_copy = build_crop_set(frames, arch, args.seed, det.region, augmented_copies=1)
    in_fold = frame_fold[src_frame]
    plain = src_copy == 0
    regions = _frame_regions(det.region, frames, arch)
    has_pallet = np.array([len(f.faces) > 0 for f in frames])
    t_mined = time.perf_counter() - t0
    idx_of = [np.flatnonzero(frame_fold == k) for k in range(args.folds)]
    # One tensor of every frame's run-time regions and their owner, so a fold's frame test is one forward pass.
    owner = np.concatenate([[i] * len(r) for i, r in enumerate(regions)]).astype(np.int64)
    region_x = torch.cat(regions) if regions else torch.zeros((0, 1, arch.crop, arch.crop))

    def held_out(clf, k):
        """(region accuracy, frame accuracy) of fold k's held-out images and frames."""
        clf.eval()
        te = torch.from_numpy((in_fold == k) & plain)
        with torch.inference_mode():
            x_te, y_te = xs_all[te], ys_all[te]
            pred = torch.cat([clf(x_te[i:i + 1024].float()).argmax(1) for i in range(0, len(y_te), 1024)] or [y_te])
            sel = torch.from_numpy(frame_fold[owner] == k)
            best = np.zeros(len(frames))
            if int(sel.sum()):
                np.maximum.at(best, owner[sel.numpy()], torch.softmax(clf(region_x[sel].float()), 1)[:, 1].numpy())
        flagged = best[idx_of[k]] >= 0.5
        return float((pred == y_te).float().mean()), float((flagged == has_pallet[idx_of[k]]).mean()), len(y_te)

    results = []
    with progress_bar(True) as bar:
        task = bar.add_task(f"{args.folds}-fold cross-validation", total=args.folds, loss="-")
        for k in range(args.folds):
            seed_everything(args.seed + k)
            clf = build_classifier(arch.classifier, arch.crop)
            opt = make_optimizer(clf.parameters(), 2e-3)
            train_sel = torch.from_numpy(in_fold != k)
            xs, ys = xs_all[train_sel], ys_all[train_sel]
            curve = []
            for e in range(epochs):
                for g in opt.param_groups:
                    g["lr"] = lr_at(e, epochs, 2e-3)
                loss = classifier_epoch(clf, opt, xs, ys, args.seed + k, e)
                # The held-out figures after every epoch: the accuracy curve that says how many epochs suffice.
                region_acc, frame_acc, n_te = held_out(clf, k)
                curve.append({"epoch": e + 1, "loss": round(loss, 5), "region_accuracy": round(region_acc, 5),
                              "frame_accuracy": round(frame_acc, 5)})
            idx = idx_of[k]
            results.append({"fold": k, "sequences": int(len({frames[i].group for i in idx})), "frames": int(idx.size),
                            "region_images": n_te, "region_accuracy": round(region_acc, 5),
                            "frame_accuracy": round(frame_acc, 5), "final_loss": round(loss, 5), "curve": curve})
            print(f"fold {k}: frame accuracy {100 * frame_acc:.2f} %, region accuracy {100 * region_acc:.2f} % "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
            bar.update(task, advance=1, loss=f"{loss:.4f}")
    ra = np.array([r["region_accuracy"] for r in results])
    fa = np.array([r["frame_accuracy"] for r in results])
    out = {"detector": "frcnn", "config": arch.name, "dataset": args.dataset, "folds": args.folds, "seed": args.seed,
           "split": "by sequence (a PDT file's 4 scans stay in one fold)", "classifier_epochs": epochs,
           "region_network_weights_sha256": det.weights_sha256,
           "region_accuracy_mean": round(float(ra.mean()), 5), "region_accuracy_std": round(float(ra.std(ddof=1)), 5),
           "frame_accuracy_mean": round(float(fa.mean()), 5), "frame_accuracy_std": round(float(fa.std(ddof=1)), 5),
           "frame_accuracy_mean_by_epoch": [round(float(np.mean([r["curve"][e]["frame_accuracy"] for r in results])), 5)
                                            for e in range(epochs)],
           "region_images": int(len(ys_all)), "seconds_mining": round(t_mined, 1),
           "seconds": round(time.perf_counter() - t0, 1), "per_fold": results}
    print(json.dumps(out, indent=2))
    if args.json:
        write_json(args.json, out)
    print(f"frame accuracy {100 * fa.mean():.2f} +- {100 * fa.std(ddof=1):.2f} %, region accuracy "
          f"{100 * ra.mean():.2f} +- {100 * ra.std(ddof=1):.2f} % over {args.folds} folds", file=sys.stderr)
    return 0
