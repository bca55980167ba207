"""The detector's settings (`--set key=value`) and the two architectures.

`config` picks the architecture and its shipped weights: `fast` (the default, the
cheapest design measured to reach the accuracy targets) or `paper` (the layer sizes of
Mohamed et al. 2019). An architecture is plain data so it travels inside the weights'
metadata and a weights file rebuilds exactly the network it was trained as.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from pallet_bench.errors import ConfigError
from pallet_bench.raster import PDT_GRID, Grid


@dataclass
class FrcnnConfig:
    config: str = "fast"            # "fast" | "paper": architecture and shipped weights
    weights: str | None = None      # a weights file; None = the shipped weights of `config`
    score_min: float = 0.05         # detections below this classifier score are dropped
    threads: int = 0                # torch threads for inference; 0 = leave torch's setting
    # a fitted face with a row of blocks 0.53 m in front of >= 2 of its 3 blocks is a pallet's
    # inner 800 row (a pallet showing its 1200 side: most of PDT's Class2 look-alikes), not a
    # front face: dropped. A geometric check after the networks, not learned (docs/frcnn.md).
    ahead_veto: bool = True
    # a fitted face with nothing behind it where a pallet's inner blocks must show (an inner
    # row's place seen empty, or no return at any place of the inner and back rows:
    # `segments.behind_costs`) is most likely a row of three things, not a pallet: its score
    # is multiplied by behind_scale (0: dropped). The same kind of check as ahead_veto,
    # after the networks; 0.1 ranks such faces below the rest and keeps them for AP and the
    # tracker's evidence (PDT #train AP 0.9795 -> 0.981 where 0 gives 0.9794; docs/frcnn.md).
    behind_veto: bool = True
    behind_scale: float = 0.1
    # the face pose of a region: "lines", the best `lines` face hypothesis (its check of the
    # block/opening pattern on the beams) scoring >= pose_min_score inside the region, else
    # the line fit of the region's points; "icp": the same with the `icp` detector's
    # hypotheses (and their score); "fit": always that fit. The fit alone slides a
    # face by a block when the region holds another block-like return on the face line
    # (PDT #train AP 0.930 -> 0.954 with "lines", sim:standard 0.642 -> 0.643; docs/frcnn.md).
    pose: str = "lines"
    pose_min_score: float = 0.3
    pose_box_pad_px: float = 3.0    # a hypothesis this far outside the region's box still counts
    # a `pose` hypothesis (>= pose_min_score) that lies in none of the region network's boxes
    # becomes a region of its own, which the classifier scores like the others: regions the
    # region network missed (no effect with pose=fit; docs/frcnn.md)
    line_regions: bool = True
    # with line_regions: of the regions one hypothesis poses, the best-scored stays, with the
    # higher of its classifier score and that of the hypothesis' own box (a region box off
    # the face's centre can score a pallet low; docs/frcnn.md)
    line_rescore: bool = True

    def __post_init__(self):
        if self.config not in ARCHS:
            raise ValueError(f"config must be one of {', '.join(ARCHS)}, not '{self.config}'")
        if self.pose not in ("lines", "icp", "fit"):
            raise ValueError(f"pose must be 'lines', 'icp' or 'fit', not '{self.pose}'")
        if not 0.0 <= self.pose_min_score <= 1.0 or self.pose_box_pad_px < 0:
            raise ValueError("pose_min_score must lie in [0, 1] and pose_box_pad_px be >= 0")
        if not 0.0 <= self.score_min <= 1.0:
            raise ValueError("score_min must lie in [0, 1]")
        if not 0.0 <= self.behind_scale <= 1.0:
            raise ValueError("behind_scale must lie in [0, 1]")
        if self.threads < 0:   # torch.set_num_threads raised on it in the first frame's setup
            raise ValueError(f"threads must be >= 0 (0 = torch's own setting), not {self.threads}")


MAX_MEMBERS = 32   # classifiers one weights file may ask for (each is built before its weights load)


@dataclass(frozen=True)
class Arch:
    """Everything that shapes the two networks and their input."""

    name: str
    grid: tuple                     # Grid fields (height, width, r0, rx, c0, cy)
    backbone: str                   # "paper32" | "paper" (full-size input, older weights) | "tiny"
    classifier: str                 # "paper" | "tiny"
    roi_size: int                   # RoIAlign output of the region network
    box_fc: int                     # the region network's FC layer
    rpn_pre_nms_test: int
    rpn_post_nms_test: int
    rpn_pre_nms_train: int
    rpn_post_nms_train: int
    crop: int = 32                  # the classifier's input, pixels
    box_margin_m: float = 0.12      # ground-truth box: the face line's end points +- this
    nms: float = 0.3
    max_regions: int = 5
    fine: str = ""                  # "" | "fine1": the 1 cm face-frame stage that rescores regions (fine.py)
    members: int = 1                # classifiers averaged (members.py), from `retrain --members`

    def __post_init__(self):
        # bool is an int to Python: a JSON `true` would otherwise load as one member
        if not isinstance(self.members, int) or isinstance(self.members, bool) or not 1 <= self.members <= MAX_MEMBERS:
            raise ValueError(f"members must be a whole number from 1 to {MAX_MEMBERS}, not {self.members!r}")

    @property
    def grid_obj(self) -> Grid:
        return Grid(*self.grid)

    def to_meta(self) -> dict:
        d = asdict(self)
        d["grid"] = list(self.grid)
        return d

    @classmethod
    def from_meta(cls, d: dict) -> "Arch":
        try:
            d = dict(d)
            d["grid"] = tuple(float(v) if i > 1 else int(v) for i, v in enumerate(d["grid"]))
            return cls(**d)
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"weights metadata describes no known architecture: {exc}") from None


def _grid_fields(g: Grid) -> tuple:
    return (g.height, g.width, g.r0, g.rx, g.c0, g.cy)


# 128 x 128 px over 0..6 m ahead and +-3 m lateral: 4.7 cm square pixels, 17 px per 800 face.
FAST_GRID = Grid.square(128, x_range=(0.0, 6.0), y_half=3.0)

ARCHS = {
    "paper": Arch("paper", _grid_fields(PDT_GRID), backbone="paper32", classifier="paper", roi_size=7,
                  box_fc=64, rpn_pre_nms_test=300, rpn_post_nms_test=50, rpn_pre_nms_train=600,
                  rpn_post_nms_train=100),
    "fast": Arch("fast", _grid_fields(FAST_GRID), backbone="tiny", classifier="tiny", roi_size=5,
                 box_fc=64, rpn_pre_nms_test=60, rpn_post_nms_test=12, rpn_pre_nms_train=300,
                 rpn_post_nms_train=60),
}
