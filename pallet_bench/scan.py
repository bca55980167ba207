"""Scans and sequences, with the one preprocessing rule every source, detector and
training run shares.

A `Scan` follows `sensor_msgs/LaserScan`: beam i points at ``angle_min + i *
angle_increment`` in the sensor frame (x forward, y left, counter-clockwise), ranges in
metres, NaN where the beam has no valid return.

The preprocessing rule (`clean_ranges`, applied by `Scan.create`): NaN, +-inf, ranges
<= range_min and ranges >= range_max become NaN ("no return"); a negative
angle_increment is turned positive by reversing the beams, so beam order is always
counter-clockwise. Any scanner fits: the beam count, field of view and resolution are
whatever the scan says.
"""
from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

from .errors import DatasetError
from .pallet import relative


def clean_ranges(ranges, range_min: float = 0.0, range_max: float = np.inf) -> np.ndarray:
    """The preprocessing rule: invalid readings -> NaN. Returns float32 (N,)."""
    r = np.array(ranges, dtype=np.float32, copy=True).reshape(-1)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(r) | (r <= range_min) | (r >= range_max)
    r[bad] = np.nan
    return r


@dataclass(frozen=True, eq=False)
class Scan:
    """One 2D laser scan. Build it with `Scan.create`, which applies the preprocessing rule."""

    ranges: np.ndarray            # float32 (N,), metres, NaN = no return
    angle_min: float              # radians, first beam
    angle_increment: float        # radians, > 0 (counter-clockwise)
    stamp: float                  # seconds
    range_min: float = 0.0
    range_max: float = float("inf")
    intensities: np.ndarray | None = None   # float32 (N,)
    flags: np.ndarray | None = None         # uint8 (N,), sensor-specific per-beam bits (S3000)
    odom: np.ndarray | None = None          # (3,) x, y, yaw of the sensor in the odometry frame

    @classmethod
    def create(cls, ranges, angle_min: float, angle_increment: float, stamp: float = 0.0, *,
               range_min: float = 0.0, range_max: float = float("inf"), intensities=None,
               flags=None, odom=None) -> "Scan":
        r = clean_ranges(ranges, range_min, range_max)
        if not np.isfinite(angle_min) or not np.isfinite(angle_increment) or angle_increment == 0:
            raise DatasetError(f"bad scan geometry: angle_min={angle_min}, angle_increment={angle_increment}")
        inten = None if intensities is None else np.asarray(intensities, np.float32).reshape(-1)
        fl = None if flags is None else np.asarray(flags, np.uint8).reshape(-1)
        for name, arr in (("intensities", inten), ("flags", fl)):
            if arr is not None and arr.shape != r.shape:
                raise DatasetError(f"{name} has {arr.shape[0]} values for {r.shape[0]} beams")
        if angle_increment < 0:  # reverse so beams run counter-clockwise
            angle_min = angle_min + angle_increment * (r.size - 1)
            angle_increment = -angle_increment
            r = r[::-1].copy()
            inten = None if inten is None else inten[::-1].copy()
            fl = None if fl is None else fl[::-1].copy()
        od = None if odom is None else np.asarray(odom, np.float64).reshape(3)
        return cls(r, float(angle_min), float(angle_increment), float(stamp), float(range_min),
                   float(range_max), inten, fl, od)

    @property
    def beams(self) -> int:
        return int(self.ranges.size)

    @property
    def angle_max(self) -> float:
        return self.angle_min + self.angle_increment * (self.beams - 1)

    @property
    def fov(self) -> float:
        return self.angle_increment * max(self.beams - 1, 0)

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.beams)

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.ranges)

    def xy(self) -> np.ndarray:
        """(N, 2) Cartesian points in the sensor frame, NaN rows for no return."""
        return polar_to_cartesian(self.ranges, self.angles())

    def points(self) -> np.ndarray:
        """(M, 2) Cartesian points of the valid returns only, in beam order."""
        return self.xy()[self.valid]

    def with_ranges(self, ranges) -> "Scan":
        """The same scan with other ranges (e.g. an average), preprocessed again."""
        return Scan.create(ranges, self.angle_min, self.angle_increment, self.stamp,
                           range_min=self.range_min, range_max=self.range_max,
                           intensities=self.intensities, flags=self.flags, odom=self.odom)


def polar_to_cartesian(ranges, angles) -> np.ndarray:
    r = np.asarray(ranges, np.float64)
    a = np.asarray(angles, np.float64)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def cartesian_to_polar(points) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, np.float64)
    return np.hypot(p[..., 0], p[..., 1]), np.arctan2(p[..., 1], p[..., 0])


@dataclass
class GroundTruth:
    """What is known about the pallets of one sequence.

    - `pallets` (P, 3): front-face poses in one world frame; ``(0, 3)`` means "known: no
      pallet" (real negatives); None means the poses are unknown.
    - `sensor_poses` (T, 3): the sensor pose in that world frame per frame (None: unknown;
      for single-pose data such as PDT Class1 the world frame *is* the sensor frame).
    - `visible` (T, P) bool: the face was visible in that frame (what evaluation requires).
    - `partly_visible` (T, P) bool: some of the face was seen (the simulator: 5 or more
      beams on it, a block possibly hidden); a superset of `visible`. Training takes these
      faces as pallets (`in_sensor_frame(t, partly=True)`); None: the same as `visible`.
    - `pallet_count`: how many pallets there are when their poses are unknown (the PDT
      trajectories: 1); None when not even that is known.
    """

    pallets: np.ndarray | None = None
    sensor_poses: np.ndarray | None = None
    visible: np.ndarray | None = None
    pallet_count: int | None = None
    partly_visible: np.ndarray | None = None

    @classmethod
    def unknown(cls) -> "GroundTruth":
        return cls()

    @classmethod
    def no_pallet(cls) -> "GroundTruth":
        return cls(pallets=np.zeros((0, 3)), pallet_count=0)

    @classmethod
    def count_only(cls, n: int) -> "GroundTruth":
        return cls(pallet_count=n)

    @property
    def poses_known(self) -> bool:
        return self.pallets is not None

    @property
    def count(self) -> int | None:
        return int(self.pallets.shape[0]) if self.pallets is not None else self.pallet_count

    def at_frames(self, idx) -> "GroundTruth":
        """The truth of frames `idx` (an index array or a slice): the per-frame arrays taken
        at them (fancy indices copy, slices view), the rest as it is."""
        pick = (lambda a: None if a is None else a[idx])
        return dataclasses.replace(self, sensor_poses=pick(self.sensor_poses), visible=pick(self.visible),
                                   partly_visible=pick(self.partly_visible))

    def seen(self, t: int) -> np.ndarray | None:
        """(P,) bool: the faces visible or partly visible in frame t (None: no visibility)."""
        if self.visible is None:
            return None
        if self.partly_visible is None:
            return np.asarray(self.visible[t], bool)
        return np.asarray(self.visible[t], bool) | np.asarray(self.partly_visible[t], bool)

    def in_sensor_frame(self, t: int, visible_only: bool = True, partly: bool = False) -> np.ndarray | None:
        """(K, 3) pallet face poses in the sensor frame of frame t (visible ones by default;
        `partly`: the partly visible ones too); None when poses are unknown."""
        if self.pallets is None:
            return None
        pallets = self.pallets
        if visible_only and self.visible is not None:
            pallets = pallets[self.seen(t) if partly else self.visible[t]]
        if self.sensor_poses is None:
            return pallets.copy()
        return relative(np.broadcast_to(self.sensor_poses[t], pallets.shape), pallets)


@dataclass
class ScanSequence:
    """The scans of one scanner over one recording, with what is known of its ground truth."""

    name: str
    scans: list[Scan]
    truth: GroundTruth = field(default_factory=GroundTruth)
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.scans)

    def __iter__(self) -> Iterator[Scan]:
        return iter(self.scans)

    @property
    def stamps(self) -> np.ndarray:
        return np.array([s.stamp for s in self.scans])

    @property
    def has_odometry(self) -> bool:
        return bool(self.scans) and all(s.odom is not None for s in self.scans)


def frames_hash(sequences: Iterable[ScanSequence]) -> str:
    """A short hash of every frame's geometry, ranges and stamp: two runs that print the
    same hash were fed the very same frames."""
    h = hashlib.sha256()
    for seq in sequences:
        h.update(seq.name.encode())
        for s in seq.scans:
            h.update(np.float64([s.angle_min, s.angle_increment, s.stamp]).tobytes())
            h.update(np.nan_to_num(s.ranges, nan=-1.0).astype(np.float32).tobytes())
    return h.hexdigest()[:16]


def average_frames(seq: ScanSequence, k: int) -> ScanSequence:
    """The paper's frame averaging: every k consecutive scans -> one scan (the mean of the
    valid returns per beam, NaN where none), stamped at the last scan of the group.
    Ground truth rows follow the last scan of each group. A trailing partial group is dropped."""
    if k <= 1:
        return seq
    n = len(seq.scans) // k
    out = []
    for g in range(n):
        group = seq.scans[g * k:(g + 1) * k]
        if len({s.beams for s in group}) != 1:
            raise DatasetError(f"{seq.name}: cannot average scans of different beam counts")
        stack = np.stack([s.ranges for s in group])
        valid = np.isfinite(stack)
        count = valid.sum(axis=0)
        mean = np.where(count > 0, np.where(valid, stack, 0).sum(axis=0) / np.maximum(count, 1), np.nan)
        last = group[-1]
        out.append(last.with_ranges(mean))
    idx = np.arange(n) * k + (k - 1)
    return ScanSequence(seq.name, out, seq.truth.at_frames(idx), dict(seq.meta, averaged=k))
