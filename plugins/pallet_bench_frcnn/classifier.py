"""The second stage: a CNN that classifies each region's image (pallet face or not),
and the crop that turns a region box into that image."""
from __future__ import annotations


def build_classifier(kind: str, crop: int, members: int = 1):
    """The classifier network; with `members` > 1 that many of it, averaged (MeanOfMembers)."""
    from torch import nn

    if members > 1:
        from .members import MeanOfMembers

        return MeanOfMembers([build_classifier(kind, crop) for _ in range(members)])

    if kind == "paper":
        # Mohamed et al.: one 20x20 conv layer of depth 25, 5x5 max-pool stride 2, FC, softmax.
        side = ((crop - 20 + 1) - 5) // 2 + 1
        return nn.Sequential(
            nn.Conv2d(1, 25, 20), nn.ReLU(inplace=True), nn.MaxPool2d(5, stride=2),
            nn.Flatten(), nn.Linear(25 * side * side, 2))
    if kind == "tiny":
        # Runs on <= 5 regions a frame, so it can afford more filters than the backbone.
        return nn.Sequential(
            nn.Conv2d(1, 16, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(2),
            nn.Conv2d(16, 32, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(2),
            nn.Conv2d(32, 32, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(2),
            nn.Flatten(), nn.Linear(32 * (crop // 8) ** 2, 64), nn.ReLU(inplace=True), nn.Linear(64, 2))
    raise ValueError(f"unknown classifier '{kind}'")


def context_boxes(boxes, scale: float = 1.4):
    """Square boxes (K, 4) around region boxes: the classifier sees the face and the
    blocks behind it, everything outside is masked off."""
    import torch

    cx, cy = (boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2
    half = torch.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) * scale / 2 + 2.0
    return torch.stack([cx - half, cy - half, cx + half, cy + half], dim=1)


def crop_regions(image, boxes, crop: int):
    """image (1, H, W) float, boxes (K, 4) pixels -> (K, 1, crop, crop) region images."""
    from torchvision.ops import roi_align

    if boxes.shape[0] == 0:
        return image.new_zeros((0, 1, crop, crop))
    sq = context_boxes(boxes)
    return roi_align(image[None], [sq], output_size=crop, spatial_scale=1.0, sampling_ratio=2, aligned=True)
