"""Region network backbones: a single feature map with `out_channels` (what FasterRCNN needs)."""
from __future__ import annotations


def build_backbone(kind: str):
    from torch import nn

    if kind in ("paper", "paper32"):
        # Mohamed et al.: two 3x3 conv layers of 40 filters with ReLU, 3x3 max-pool stride 1.
        # "paper32" first reduces the bitmap (250 px, padded to 256 by torchvision) to the
        # paper's 32 x 32 region network input, an 8 x 8 max-pool (a cell is occupied where
        # any of its pixels is): the layers then see 7 x 7 cells, ~1.6 m, a whole face, where
        # on the full bitmap ("paper", kept for weights trained as it) they see 7 x 7 pixels,
        # a quarter of one (docs/frcnn.md).
        head = [nn.MaxPool2d(8, stride=8)] if kind == "paper32" else []
        body = nn.Sequential(
            *head,
            nn.Conv2d(1, 40, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(40, 40, 3, padding=1), nn.ReLU(inplace=True),
            nn.MaxPool2d(3, stride=1, padding=1))
        body.out_channels = 40
    elif kind == "tiny":
        # Stride 4 on a 128 px bitmap: a 32 x 32 map, a few MFLOPs per frame.
        body = nn.Sequential(
            nn.Conv2d(1, 16, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(32, 32, 3, padding=1), nn.ReLU(inplace=True))
        body.out_channels = 32
    else:
        raise ValueError(f"unknown backbone '{kind}'")
    return body
