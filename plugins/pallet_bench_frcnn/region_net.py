"""The region network: torchvision's FasterRCNN composed from the small parts above,
with its input transform pinned to the bitmap's size (no resizing to 800 px)."""
from __future__ import annotations

from .anchors import anchor_generator
from .backbone import build_backbone
from .config import Arch
from .heads import build_box_head, build_box_predictor, build_roi_pool, build_rpn_head


def _keep_size(image, target=None):
    """The bitmap already has the network's input size: skip torchvision's resize (an
    interpolation at scale 1 per image, ~2 ms wasted per frame)."""
    return image, target


def build_region_network(arch: Arch):
    from torchvision.models.detection import FasterRCNN

    grid = arch.grid_obj
    backbone = build_backbone(arch.backbone)
    anchors = anchor_generator(grid, arch.box_margin_m)
    size = max(grid.height, grid.width)
    model = FasterRCNN(
        backbone, num_classes=None,
        min_size=min(grid.height, grid.width), max_size=size,
        image_mean=[0.0], image_std=[1.0],   # the bitmap is already 0/1
        rpn_anchor_generator=anchors,
        rpn_head=build_rpn_head(backbone.out_channels, anchors.num_anchors_per_location()[0]),
        rpn_pre_nms_top_n_train=arch.rpn_pre_nms_train, rpn_post_nms_top_n_train=arch.rpn_post_nms_train,
        rpn_pre_nms_top_n_test=arch.rpn_pre_nms_test, rpn_post_nms_top_n_test=arch.rpn_post_nms_test,
        # Small samples per image: on CPU, RoIAlign's backward dominates a training step.
        rpn_batch_size_per_image=64, box_batch_size_per_image=32,
        box_roi_pool=build_roi_pool(arch.roi_size),
        box_head=build_box_head(backbone.out_channels, arch.roi_size, arch.box_fc),
        box_predictor=build_box_predictor(arch.box_fc),
        box_score_thresh=0.01, box_nms_thresh=arch.nms, box_detections_per_img=arch.max_regions)
    model.transform.resize = _keep_size
    return model
