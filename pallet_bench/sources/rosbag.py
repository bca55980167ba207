"""`rosbag:PATH[#TOPIC]`: ROS 1 `.bag` files and ROS 2 bag folders, through
`rosbags.highlevel.AnyReader` (pip install 'pallet-bench[ros]').

Every `sensor_msgs/LaserScan` topic is one sequence named ``BAGNAME/TOPIC`` (the topic
without its leading slash), or only TOPIC with ``#TOPIC``. Scans keep the geometry of
their message (any beam count, field of view, increment sign). Stamps are the message
header stamps, or the bag's receive time where a header stamp is zero; a scan whose stamp
is not later than the previous one is dropped and counted (`duplicates_dropped`). A
message that cannot be decoded (damaged bytes) is skipped and counted
(`corrupt_skipped`); a topic whose stream breaks off (a damaged chunk) keeps the scans
read before the break (`truncated_after`, the message count at the break). Both are
reported by `inspect` and warned about on stderr.

Odometry, where the bag has it, is interpolated to the scan stamps into `Scan.odom`:
the first `nav_msgs/Odometry` topic, else the moving tf transform from an odometry frame
(`odom`, `odom_combined`, ...) to the base (`rostf.TfTree.odometry_edge`); yaw from the
quaternion. `Scan.odom` is the laser's pose, so the base's pose is composed with the
laser's mount on the base, read from the bag's static transforms (`/tf_static`, or
unchanging ones on `/tf`); a laser mounted upside down has its scan mirrored back. A bag
with odometry but no such transforms gives the base's pose, with a warning.
Scans more than 0.2 s outside the odometry's time span get none.
Ground truth is "unknown": a bag says nothing about pallets.
"""
from __future__ import annotations

import logging
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import DatasetError, require
from ..scan import GroundTruth, Scan, ScanSequence
from .base import Source, span_problem
from .rostf import TF_TYPES, Mount, TfTree, frame_name, is_base_frame

LASER = "sensor_msgs/msg/LaserScan"
ODOM = "nav_msgs/msg/Odometry"
ODOM_SLACK_S = 0.2
log = logging.getLogger(__name__)


def _yaw(q) -> float:
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))


def _stamp(header, bag_ns: int) -> float:
    s = header.stamp.sec + header.stamp.nanosec * 1e-9
    return s if s > 0 else bag_ns * 1e-9


class _Damage:
    """What `_decoded` met: messages seen, damaged ones skipped, the error a stream broke off with."""

    def __init__(self):
        self.seen, self.corrupt, self.broken = 0, 0, None


def _decoded(r, conns, damage: _Damage):
    """(bag time ns, message) of the connections' messages in bag order. A message whose
    bytes cannot be decoded is skipped and counted; when the stream itself breaks off (a
    damaged chunk) the iteration ends there, so what was read before is kept."""
    messages = r.messages(connections=conns)
    while True:
        try:
            c, t, raw = next(messages)
        except StopIteration:
            return
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for damaged chunks
            damage.broken = exc
            return
        damage.seen += 1
        try:
            m = r.deserialize(raw, c.msgtype)
        except Exception:  # noqa: BLE001 - and several for damaged message bytes
            damage.corrupt += 1
            continue
        yield t, m


class RosbagSource(Source):
    kind = "rosbag"

    def __init__(self, spec: str, arg: str, seed: int = 0, **options):
        super().__init__(spec, arg, seed)
        # a ROS name cannot hold '#', so the last one separates the topic; a bag whose own
        # path holds one ('runs#3/x.bag') is read whole
        if Path(arg).exists() or "#" not in arg:
            path, topic = arg, ""
        else:
            path, _, topic = arg.rpartition("#")
            if not topic.strip("/"):   # else 'bag#' would quietly read every topic
                raise DatasetError(f"{path}: no topic after '#': name a LaserScan topic ('#/scan') "
                                   f"or leave the '#' out to read them all")
        self.path = Path(path)
        self.topic = ("/" + topic.lstrip("/")) if topic else None
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such bag file or folder")
        self.duplicates_dropped: dict[str, int] = {}
        self.corrupt_skipped: dict[str, int] = {}
        self.truncated_after: dict[str, int] = {}
        self.odometry_from: str | None = None
        self.mounts: dict[str, dict | None] = {}
        with self._reader() as r:
            lasers = sorted(c.topic for c in r.connections if c.msgtype == LASER)
            if not lasers:
                topics = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in r.connections})) or "none"
                raise DatasetError(f"{self.path}: no sensor_msgs/LaserScan topic; topics: {topics}")
            if self.topic and self.topic not in lasers:
                raise DatasetError(f"{self.path}: no LaserScan topic '{self.topic}'; LaserScan topics: {', '.join(lasers)}")
            self.topics = [self.topic] if self.topic else lasers

    @contextmanager
    def _reader(self):
        hl = require("rosbags.highlevel", "ros", "ROS bags")
        ts = require("rosbags.typesys", "ros", "ROS bags")
        try:
            # the message types for a bag that does not carry their definitions (ROS 2 bags before
            # Iron): ROS 1 and ROS 2 headers differ (ROS 1's has `seq`), so each kind needs its own
            store = ts.Stores.ROS1_NOETIC if self.path.suffix == ".bag" else ts.Stores.ROS2_HUMBLE
            reader = hl.AnyReader([self.path], default_typestore=ts.get_typestore(store))
            reader.open()
        except Exception as exc:  # rosbags raises several types for broken files; one line for the user
            raise DatasetError(f"{self.path}: not a readable ROS bag ({type(exc).__name__}: {exc})") from None
        try:
            yield reader
        finally:
            reader.close()

    @property
    def bag_name(self) -> str:
        return self.path.stem if self.path.is_file() else self.path.name

    def _tf_tree(self, r) -> TfTree:
        """The bag's tf tree, tf_static topics read first: where a broken tree gives a frame
        two parents, the fixed one wins, and the others are warned about."""
        tree = TfTree()
        conns = [(c.topic.rstrip("/").endswith("tf_static"), c) for c in r.connections if c.msgtype in TF_TYPES]
        for static, c in sorted(conns, key=lambda sc: not sc[0]):
            for t, m in _decoded(r, [c], _Damage()):      # damaged tf: fewer transforms
                for tr in m.transforms:
                    tree.add(tr, _stamp(tr.header, t), static)
        for child, others in sorted(tree.second_parents.items()):
            log.warning("%s: tf frame '%s' has the parent '%s' and also %s; the first is used", self.path, child,
                        tree.parent(child), ", ".join(f"'{p}'" for p in sorted(others)))
        return tree

    def _laser_frame(self, r, topic: str) -> str:
        conns = [c for c in r.connections if c.topic == topic and c.msgtype == LASER]
        for _, m in _decoded(r, conns, _Damage()):
            return frame_name(m.header.frame_id)
        return ""

    def _odometry(self, r, tree: TfTree, laser_frames: list[str]) -> tuple[np.ndarray | None, str | None]:
        """((K, 4) t, x, y, yaw of the base in the odometry frame, sorted by t, the base
        frame's name) or (None, None)."""
        rows, base = [], None
        odom = [c for c in r.connections if c.msgtype == ODOM]
        if odom:
            self.odometry_from = odom[0].topic
            for t, m in _decoded(r, odom[:1], _Damage()):   # damaged odometry: fewer samples to interpolate
                p = m.pose.pose
                base = base or frame_name(m.child_frame_id) or None
                rows.append((_stamp(m.header, t), p.position.x, p.position.y, _yaw(p.orientation)))
        elif (edge := tree.odometry_edge(laser_frames)) is not None:
            self.odometry_from = f"/tf {edge[0]} -> {edge[1]}"
            base = edge[1]
            rows = tree.series(base).tolist()
        if len(rows) < 2:
            return None, None
        a = np.array(rows, np.float64)
        return a[np.argsort(a[:, 0], kind="stable")], base

    @staticmethod
    def _mount(tree: TfTree, base: str | None, frame: str) -> Mount | None:
        """The laser's mount on the odometry's base, or (no odometry) on the base frame it hangs from."""
        if not frame:
            return None
        if base is None:
            base = next((a for a in tree.ancestors(frame) if is_base_frame(a)), None)
        return tree.mount(base, frame) if base else None

    def sequences(self) -> Iterator[ScanSequence]:
        with self._reader() as r:
            tree = self._tf_tree(r)
            frames = {topic: self._laser_frame(r, topic) for topic in self.topics}
            odom, base = self._odometry(r, tree, list(frames.values()))
            for topic in self.topics:
                mount = self._mount(tree, base, frames[topic])
                self.mounts[topic] = None if mount is None else mount.as_dict()
                flip = -1.0 if mount is not None and mount.mirrored else 1.0   # upside down: mirror back
                conns = [c for c in r.connections if c.topic == topic and c.msgtype == LASER]
                scans: list[Scan] = []
                dropped = 0
                last = -np.inf
                damage = _Damage()
                try:
                    for t, m in _decoded(r, conns, damage):
                        stamp = _stamp(m.header, t)
                        if stamp <= last:
                            dropped += 1
                            continue
                        last = stamp
                        ranges = np.asarray(m.ranges, np.float32)
                        if problem := span_problem(float(m.angle_increment), ranges.size):
                            raise DatasetError(problem)
                        inten = np.asarray(m.intensities, np.float32)
                        scans.append(Scan.create(
                            ranges, flip * float(m.angle_min), flip * float(m.angle_increment), stamp,
                            range_min=float(m.range_min), range_max=float(m.range_max),
                            intensities=inten if inten.size == ranges.size and ranges.size else None))
                except DatasetError as exc:
                    raise DatasetError(f"{self.path} {topic} message {damage.seen - 1}: {exc}") from None
                if not scans:
                    if damage.broken is not None or damage.corrupt:
                        why = (f"{type(damage.broken).__name__}: {damage.broken}" if damage.broken is not None
                               else "every message damaged")
                        raise DatasetError(f"{self.path}: cannot read {topic} ({damage.seen} messages read; {why})")
                    raise DatasetError(f"{self.path}: topic {topic} has no LaserScan message")
                if damage.corrupt:
                    self.corrupt_skipped[topic] = damage.corrupt
                    log.warning("%s %s: %d damaged message(s) skipped", self.path, topic, damage.corrupt)
                if damage.broken is not None:
                    self.truncated_after[topic] = damage.seen
                    log.warning("%s %s: the bag breaks off after %d messages (%s); the %d scans before it are kept",
                                self.path, topic, damage.seen, type(damage.broken).__name__, len(scans))
                if any(s.beams == 0 for s in scans):
                    i = next(i for i, s in enumerate(scans) if s.beams == 0)
                    raise DatasetError(f"{self.path} {topic}: scan {i} has 0 beams")
                if not any(np.isfinite(s.ranges).any() for s in scans):   # else a run of empty frames, silently
                    s = scans[0]
                    raise DatasetError(f"{self.path} {topic}: no valid return in any of {len(scans)} scans (all NaN, "
                                       f"inf or outside range_min={s.range_min:g}, range_max={s.range_max:g})")
                self.duplicates_dropped[topic] = dropped
                if odom is not None:
                    if mount is None:
                        log.warning("%s %s: no static tf from the odometry's base %s to the laser frame '%s': "
                                    "the odometry is the base's pose, and a laser off the base's centre sees "
                                    "static objects move when the vehicle turns", self.path, topic, base, frames[topic])
                    scans = self._with_odom(scans, odom, mount)
                yield ScanSequence(f"{self.bag_name}/{topic.lstrip('/')}", scans, GroundTruth.unknown(),
                                   {"file": str(self.path), "topic": topic, "odometry": self.odometry_from,
                                    "mount": self.mounts[topic]})

    @staticmethod
    def _with_odom(scans: list[Scan], odom: np.ndarray, mount: Mount | None) -> list[Scan]:
        """The scans with the base's pose interpolated to their stamps, composed with the mount."""
        t = np.array([s.stamp for s in scans])
        yaw = np.unwrap(odom[:, 3])
        x, y = np.interp(t, odom[:, 0], odom[:, 1]), np.interp(t, odom[:, 0], odom[:, 2])
        th = np.angle(np.exp(1j * np.interp(t, odom[:, 0], yaw)))
        poses = np.stack([x, y, th], axis=1)
        if mount is not None:
            poses = mount.sensor_poses(poses)
        inside = (t >= odom[0, 0] - ODOM_SLACK_S) & (t <= odom[-1, 0] + ODOM_SLACK_S)
        return [Scan(s.ranges, s.angle_min, s.angle_increment, s.stamp, s.range_min, s.range_max,
                     s.intensities, s.flags, poses[i].copy() if inside[i] else None)
                for i, s in enumerate(scans)]

    def extra_info(self) -> dict:
        return {"rosbag": {"topics": self.topics, "odometry": self.odometry_from, "laser_mounts": self.mounts,
                           "duplicates_dropped": self.duplicates_dropped, "corrupt_skipped": self.corrupt_skipped,
                           "truncated_after": self.truncated_after}}
