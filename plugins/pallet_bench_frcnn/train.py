"""Training: the region network first (Faster R-CNN losses), then the classifier on
region images mined with it. Deterministic for a seed: every epoch draws its order and
augmentation from (seed, stage, epoch), so a resumed run equals an uninterrupted one.
A checkpoint with optimizer state is written next to --out after every epoch."""
from __future__ import annotations

import json
import shlex
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from pallet_bench.detection import make_config, parse_settings
from pallet_bench.errors import ConfigError, require

from . import weights as wfile
from .augment import training_image
from .config import ARCHS, Arch, FrcnnConfig

EPOCHS = {"fast": (5, 8), "paper": (5, 5)}   # (region network, classifier): one entry per ARCHS key
BATCH_REGION, BATCH_CLASSIFIER = 8, 128


def seed_everything(seed: int) -> None:
    import torch

    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


@contextmanager
def progress_bar(enabled: bool = True):
    """A rich progress bar with a loss column (silent when disabled)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    if not enabled:
        class _Quiet:
            def add_task(self, *a, **k): return 0
            def update(self, *a, **k): pass
            def advance(self, *a, **k): pass
        yield _Quiet()
        return
    from rich.console import Console

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("loss {task.fields[loss]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=Console(stderr=True), transient=False) as bar:
        yield bar


def region_epoch(region, optim, frames, arch: Arch, seed: int, epoch: int, bar=None, task=None) -> float:
    import torch

    rng = np.random.default_rng([seed, 1, epoch])
    torch.manual_seed(seed * 1000 + epoch)
    region.train()
    grid, losses = arch.grid_obj, []
    order = rng.permutation(len(frames))
    for start in range(0, len(order), BATCH_REGION):
        imgs, targets = [], []
        for i in order[start:start + BATCH_REGION]:
            img, boxes = training_image(frames[i].points, frames[i].faces, grid, arch.box_margin_m, rng)
            imgs.append(torch.from_numpy(img)[None])
            targets.append({"boxes": torch.from_numpy(boxes), "labels": torch.ones(len(boxes), dtype=torch.int64)})
        loss = sum(region(imgs, targets).values())
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(float(loss.detach()))
        if bar is not None:
            bar.update(task, advance=len(imgs), loss=f"{np.mean(losses[-20:]):.4f}")
    return float(np.mean(losses))


def classifier_epoch(clf, optim, xs, ys, seed: int, epoch: int, bar=None, task=None) -> float:
    import torch

    g = torch.Generator().manual_seed(seed * 1000 + 500 + epoch)
    return sample_epoch(clf, optim, xs, ys, g, bar=bar, task=task)


def sample_epoch(net, optim, xs, ys, g, augment=None, weight=None, bar=None, task=None) -> float:
    """One pass of a classifier over its samples (xs, ys) in batches of BATCH_CLASSIFIER, in
    an order drawn from the torch generator `g`; `augment(batch, g)` makes the network's
    float input (default: the batch as floats), `weight` the cross-entropy's class weights.
    Returns the mean loss. (`train`, `retrain` and `fine_train` all train this way.)"""
    import torch

    net.train()
    order = torch.randperm(len(ys), generator=g)
    losses = []
    for start in range(0, len(order), BATCH_CLASSIFIER):
        idx = order[start:start + BATCH_CLASSIFIER]
        x = xs[idx].float() if augment is None else augment(xs[idx], g)
        loss = torch.nn.functional.cross_entropy(net(x), ys[idx], weight=weight)
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(float(loss.detach()))
        if bar is not None:
            bar.update(task, advance=len(idx), loss=f"{np.mean(losses[-20:]):.4f}")
    return float(np.mean(losses))


def classifier_accuracy(clf, xs, ys) -> float:
    import torch

    clf.eval()
    with torch.inference_mode():
        pred = torch.cat([clf(xs[i:i + 512].float()).argmax(1) for i in range(0, len(ys), 512)])
    return float((pred == ys).float().mean())


def make_optimizer(params, lr: float):
    import torch

    return torch.optim.Adam(params, lr=lr, weight_decay=1e-4)


def lr_at(epoch: int, epochs: int, base: float) -> float:
    """Constant, then a tenth for the last quarter."""
    return base * (0.1 if epoch >= max(1, int(0.75 * epochs)) else 1.0)


def _set_lr(optim, lr):
    for g in optim.param_groups:
        g["lr"] = lr


def train(frames, arch: Arch, seed: int, epochs: tuple[int, int], checkpoint: Path | None = None,
          resume: bool = False, show: bool = True, run_id: str = ""):
    """Train both networks; returns (region, classifier, info). `run_id` guards --resume
    against a checkpoint of another run."""
    import torch

    from .crops import build_crop_set
    from .detector import build_networks
    from .weights import flush_subnormals

    seed_everything(seed)
    region, clf = build_networks(arch)
    opt_r = make_optimizer(region.parameters(), 2e-3)
    opt_c = make_optimizer(clf.parameters(), 2e-3)
    done = {"region": 0, "classifier": 0}
    history: dict[str, list] = {"region_loss": [], "classifier_loss": []}
    if resume and checkpoint is not None and checkpoint.is_file():
        ck = torch.load(checkpoint, map_location="cpu", weights_only=True)
        if ck.get("run_id") != run_id:
            raise ConfigError(f"{checkpoint}: checkpoint of another run (other data, config, seed or epochs); "
                              "delete it or drop --resume")
        region.load_state_dict(ck["region"])
        clf.load_state_dict(ck["classifier"])
        opt_r.load_state_dict(ck["opt_region"])
        opt_c.load_state_dict(ck["opt_classifier"])
        done, history = ck["done"], ck["history"]

    def save_checkpoint():
        if checkpoint is not None:
            tmp = checkpoint.with_name(f".{checkpoint.name}.tmp")
            torch.save({"run_id": run_id, "region": region.state_dict(), "classifier": clf.state_dict(),
                        "opt_region": opt_r.state_dict(), "opt_classifier": opt_c.state_dict(),
                        "done": done, "history": history}, tmp)
            tmp.replace(checkpoint)

    t0 = time.perf_counter()
    with progress_bar(show) as bar:
        for epoch in range(done["region"], epochs[0]):
            task = bar.add_task(f"region network  epoch {epoch + 1}/{epochs[0]}", total=len(frames), loss="-")
            _set_lr(opt_r, lr_at(epoch, epochs[0], 2e-3))
            history["region_loss"].append(region_epoch(region, opt_r, frames, arch, seed, epoch, bar, task))
            done["region"] = epoch + 1
            save_checkpoint()
        t_region = time.perf_counter() - t0
        # subnormal weights (18 % of them after 5 epochs on PDT + the sims) put every product
        # with them, and so the mining below, on the CPU's slow path (`weights.flush_subnormals`)
        flush_subnormals(region.state_dict())
        task = bar.add_task("mining region images", total=len(frames), loss="-")
        xs, ys, _, _ = build_crop_set(frames, arch, seed, region, progress=lambda: bar.advance(task))
        for epoch in range(done["classifier"], epochs[1]):
            task = bar.add_task(f"classifier      epoch {epoch + 1}/{epochs[1]}", total=len(ys), loss="-")
            _set_lr(opt_c, lr_at(epoch, epochs[1], 2e-3))
            history["classifier_loss"].append(classifier_epoch(clf, opt_c, xs, ys, seed, epoch, bar, task))
            done["classifier"] = epoch + 1
            save_checkpoint()
    info = {"seconds_region": round(t_region, 1), "seconds_total": round(time.perf_counter() - t0, 1),
            "classifier_train_accuracy": round(classifier_accuracy(clf, xs, ys), 5),
            "classifier_samples": int(len(ys)), "classifier_positives": int(ys.sum()),
            "region_loss": [round(v, 5) for v in history["region_loss"]],
            "classifier_loss": [round(v, 5) for v in history["classifier_loss"]]}
    region.eval()
    clf.eval()
    return region, clf, info


def main(args) -> int:
    """`pallet-bench train --detector frcnn ...`"""
    torch = require("torch", "frcnn", "training the frcnn detector")
    from pallet_bench.commands.common import check_writable

    from .data import load_frames

    cfg = make_config(FrcnnConfig, parse_settings(getattr(args, "settings", []), getattr(args, "config", None)))
    arch = ARCHS[cfg.config]
    out = check_writable(args.out)
    torch.set_num_threads(max(1, int(getattr(args, "threads", 0) or 2)))
    epochs = EPOCHS[cfg.config]
    if getattr(args, "epochs", None):
        epochs = (int(args.epochs), max(1, int(args.epochs)))
    frames, sensor = load_frames(args.dataset, seed=args.seed)
    run_id = json.dumps([args.dataset, args.seed, cfg.config, list(epochs), len(frames)])
    ckpt = out.with_name(out.name + ".ckpt")
    print(f"frcnn/{cfg.config}: {len(frames)} frames ({sensor['frames_with_pallet']} with a pallet) "
          f"from {sensor['groups']} sequences; epochs {epochs[0]} + {epochs[1]}; checkpoint {ckpt}", file=sys.stderr)
    region, clf, info = train(frames, arch, args.seed, epochs, ckpt, bool(getattr(args, "resume", False)), run_id=run_id)
    meta = {
        "arch": arch.to_meta(), "dataset": args.dataset, "seed": int(args.seed), "epochs": list(epochs),
        "command": ("pallet-bench " + shlex.join(sys.argv[1:])) if sys.argv[1:2] == ["train"] else
        "pallet-bench train " + shlex.join(["--detector", "frcnn", "--dataset", args.dataset, "--out", str(args.out),
                                            "--seed", str(args.seed), "--set", f"config={cfg.config}"]),
        "torch": torch.__version__,
        "trained_for": dict(sensor, note=f"trained on {args.dataset}"),
        "training": info,
    }
    digest = wfile.save(out, meta, region.state_dict(), clf.state_dict())
    ckpt.unlink(missing_ok=True)
    print(json.dumps({"weights": str(out), "sha256": digest, "bytes": out.stat().st_size, **info}, indent=2))
    return 0
