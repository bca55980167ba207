"""Region images for the classifier: positives (ground-truth boxes, jittered, and region
network proposals that overlap them) and negatives (proposals elsewhere, random boxes
around scan points). One definition for training and cross-validation."""
from __future__ import annotations

import numpy as np

from .anchors import fitted_anchors
from .augment import training_image
from .config import Arch

POS_IOU, NEG_IOU = 0.5, 0.3


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, 4) x (B, 4) -> (A, B) intersection over union."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area = lambda x: (x[:, 2] - x[:, 0]) * (x[:, 3] - x[:, 1])  # noqa: E731
    return inter / np.maximum(area(a)[:, None] + area(b)[None, :] - inter, 1e-9)


def jitter(boxes: np.ndarray, rng, n: int, amount: float = 0.12) -> np.ndarray:
    if len(boxes) == 0:
        return boxes.reshape(0, 4)
    b = np.repeat(boxes, n, axis=0)
    w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    d = rng.uniform(-amount, amount, (len(b), 4)) * np.stack([w, h, w, h], 1)
    return (b + d).astype(np.float32)


def random_boxes(img: np.ndarray, gt: np.ndarray, arch: Arch, rng, n: int) -> np.ndarray:
    """Anchor-sized boxes centred on occupied pixels, away from the faces."""
    rows, cols = np.nonzero(img)
    if rows.size == 0 or n == 0:
        return np.zeros((0, 4), np.float32)
    sizes, ratios = fitted_anchors(arch.grid_obj, arch.box_margin_m)
    k = rng.integers(0, rows.size, 3 * n)
    s = rng.choice(sizes, 3 * n) * rng.uniform(0.8, 1.2, 3 * n)
    r = rng.choice(ratios, 3 * n)
    w, h = s / np.sqrt(r), s * np.sqrt(r)
    b = np.stack([cols[k] - w / 2, rows[k] - h / 2, cols[k] + w / 2, rows[k] + h / 2], 1).astype(np.float32)
    if len(gt):
        b = b[iou(b, gt).max(1) < NEG_IOU]
    return b[:n]


def label_proposals(props: np.ndarray, gt: np.ndarray):
    """(positives, negatives) among proposals by IoU with the ground-truth boxes."""
    if len(gt) == 0:
        return props[:0], props
    m = iou(props, gt).max(1)
    return props[m >= POS_IOU], props[m < NEG_IOU]


def frame_crops(img, gt, arch: Arch, rng, proposals: np.ndarray | None = None,
                n_jitter: int = 3, n_random: int = 4, n_hard: int = 12):
    """(boxes (K, 4), labels (K,)) of one frame's classifier samples."""
    pos = [gt, jitter(gt, rng, n_jitter)]
    neg = [random_boxes(img, gt, arch, rng, n_random)]
    if proposals is not None and len(proposals):
        p, n = label_proposals(proposals, gt)
        pos.append(p)
        neg.append(n[:n_hard])   # proposals come sorted by score: the hardest first
    pos, neg = np.concatenate(pos).reshape(-1, 4), np.concatenate(neg).reshape(-1, 4)
    return np.concatenate([pos, neg]).astype(np.float32), np.r_[np.ones(len(pos)), np.zeros(len(neg))].astype(np.int64)


def build_crop_set(frames, arch: Arch, seed: int, region=None, augmented_copies: int = 1, progress=None):
    """Classifier training set over `frames`: (crops (N, 1, c, c) float16, labels (N,),
    frame (N,) and copy (N,) each crop came from; copy 0 is the unaugmented frame)."""
    import torch

    from .classifier import crop_regions

    rng = np.random.default_rng([seed, 7])
    grid = arch.grid_obj
    xs, ys, src = [], [], []
    if region is not None:
        region.eval()
        keep = region.roi_heads.detections_per_img, region.roi_heads.score_thresh
        region.roi_heads.detections_per_img, region.roi_heads.score_thresh = 20, 0.0
    try:
        for fi, fr in enumerate(frames):
            for copy in range(1 + augmented_copies):
                img, gt = training_image(fr.points, fr.faces, grid, arch.box_margin_m, rng if copy else None)
                t = torch.from_numpy(img)[None]
                props = None
                if region is not None:
                    with torch.inference_mode():
                        props = region([t])[0]["boxes"].numpy()
                boxes, labels = frame_crops(img, gt, arch, rng, props)
                with torch.inference_mode():
                    xs.append(crop_regions(t, torch.from_numpy(boxes), arch.crop).half())
                ys.append(torch.from_numpy(labels))
                src.append(np.array([[fi, copy]] * len(labels), np.int64).reshape(-1, 2))
            if progress is not None:
                progress()
    finally:
        if region is not None:
            region.roi_heads.detections_per_img, region.roi_heads.score_thresh = keep
    src = np.concatenate(src) if src else np.zeros((0, 2), np.int64)
    return torch.cat(xs), torch.cat(ys), src[:, 0], src[:, 1]
