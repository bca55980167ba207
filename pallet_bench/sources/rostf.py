"""A bag's tf tree, reduced to what planar tracking needs: where a laser sits on the
vehicle (its *mount*, from transforms that never change) and the vehicle base's pose in
the odometry frame over time.

ROS keeps a laser's place on the vehicle in tf: on `/tf_static`, or on `/tf` repeated
with unchanging values (tf1's static_transform_publisher). `Scan.odom` is the *sensor's*
pose, so the base's odometry pose is composed with the laser's mount. Without it, a
laser mounted 0.3 m ahead of the base would see a static pallet swing 0.3 m x the turn
angle whenever the vehicle turns, and a rear laser (mounted facing back) would see the
world drive the wrong way. A laser mounted upside down (its z axis pointing down) sees
the world mirrored: its scan is mirrored back (`Mount.mirrored`).

Only the planar part is kept: x, y and the yaw of the laser's x axis in the base's
x-y plane; height, small tilts and the base's roll and pitch are dropped.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..pallet import compose

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
BASE_FRAMES = ("base_footprint", "base_link")
MAX_CHAIN = 32            # frames between a laser and the base; more means a loop in a broken tree


def frame_name(name: str) -> str:
    """tf frame ids without the leading slash ROS 1 allowed ("/base_link" is "base_link")."""
    return name.lstrip("/")


def unprefixed(name: str) -> str:
    """A frame id without its tf_prefix ("robot1/base_link" is "base_link")."""
    return name.rsplit("/", 1)[-1]


def is_base_frame(name: str) -> bool:
    """The vehicle's base frame (`base_footprint`, `base_link`), under any tf_prefix."""
    return unprefixed(name) in BASE_FRAMES


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The 3 x 3 rotation of the quaternion (x, y, z, w), normalised here."""
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def planar_yaw(R: np.ndarray) -> float:
    """The yaw of a rotation's x axis projected on the parent's x-y plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


@dataclass(frozen=True)
class Mount:
    """A laser's planar pose in the base frame, and whether it is mounted upside down."""

    base: str
    frame: str
    x: float
    y: float
    yaw: float
    mirrored: bool

    def sensor_poses(self, base_poses: np.ndarray) -> np.ndarray:
        """(K, 3) x, y, yaw of the laser in the odometry frame from the base's (K, 3)."""
        return compose(np.asarray(base_poses, np.float64).reshape(-1, 3), np.array([self.x, self.y, self.yaw]))

    def as_dict(self) -> dict:
        return {"base": self.base, "frame": self.frame, "x": round(self.x, 4), "y": round(self.y, 4),
                "yaw_deg": round(float(np.degrees(self.yaw)), 3), "mirrored": self.mirrored}


class TfTree:
    """A bag's tf topics, by child frame (tf gives each frame one parent). Memory stays
    bounded on long bags: per frame its first and last transform and whether it ever
    changed; the full (planar) series only for links under an odometry frame."""

    def __init__(self):
        self._parent: dict[str, str] = {}
        self._first: dict[str, tuple] = {}        # the first sample's 7 numbers (t xyz, q xyzw)
        self._last: dict[str, tuple] = {}         # the last sample's 7 numbers
        self._changed: set[str] = set()           # children whose value ever changed
        self._latched: set[str] = set()           # children published on a tf_static topic
        # (t, x, y, yaw) of every link under an odometry frame: the odometry's candidates
        self._series: dict[str, list[tuple[float, float, float, float]]] = {}
        self.second_parents: dict[str, set[str]] = {}   # a broken tree: parents ignored, by child

    def add(self, transform, stamp: float, static: bool) -> None:
        """One `geometry_msgs/TransformStamped`; a child claimed by a second parent is ignored."""
        child, parent = frame_name(transform.child_frame_id), frame_name(transform.header.frame_id)
        v = transform.transform
        q = v.rotation
        raw = (v.translation.x, v.translation.y, v.translation.z, q.x, q.y, q.z, q.w)
        if not all(map(math.isfinite, raw)):
            return                    # a damaged transform: a NaN mount would make every pose NaN
        if not child or not parent:
            return
        if self._parent.setdefault(child, parent) != parent:
            self.second_parents.setdefault(child, set()).add(parent)
            return
        first = self._first.setdefault(child, raw)
        if child not in self._changed and max(abs(a - b) for a, b in zip(raw, first)) > 1e-9:
            self._changed.add(child)
        self._last[child] = raw
        if static:
            self._latched.add(child)
        if "odom" in unprefixed(parent):
            self._series.setdefault(child, []).append((stamp, raw[0], raw[1], planar_yaw(quaternion_matrix(*raw[3:]))))

    def parent(self, child: str) -> str | None:
        return self._parent.get(frame_name(child))

    def is_static(self, child: str) -> bool:
        """Published on tf_static, or on tf with the same value every time."""
        return child in self._latched or (child in self._first and child not in self._changed)

    def mount(self, base: str, frame: str) -> Mount | None:
        """The laser `frame`'s mount on `base`, through static transforms: up the tree to
        `base`, or to a frame both hang from (a laser on `base_footprint` while the odometry
        follows its child `base_link`); None when no such chain is in the bag or it moves
        (a pan unit, say)."""
        base, frame = self.resolve(base), self.resolve(frame)
        above_laser, above_base = self._static_chain(frame), self._static_chain(base)
        common = next((f for f in above_laser if f in above_base), None)
        if common is None:
            return None
        (Rl, tl), (Rb, tb) = above_laser[common], above_base[common]
        R, t = Rb.T @ Rl, Rb.T @ (tl - tb)        # base <- common <- laser
        return Mount(base, frame, float(t[0]), float(t[1]), planar_yaw(R), bool(R[2, 2] < 0))

    def resolve(self, name: str) -> str:
        """A frame name as the tree spells it: itself if known, else the one known frame with
        the same last part (an Odometry `child_frame_id` of `base_link` while tf, with a
        tf_prefix, says `robot1/base_link`); several such frames (a multi-robot bag) or none:
        the name as given."""
        name = frame_name(name)
        known = self._parent.keys() | set(self._parent.values())
        if name in known:
            return name
        tail = unprefixed(name)
        same = [f for f in known if unprefixed(f) == tail]
        return same[0] if len(same) == 1 else name

    def _static_chain(self, frame: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The frame's pose (R, t) in itself and in each ancestor it reaches through static
        transforms, nearest first."""
        R, t, cur, out = np.eye(3), np.zeros(3), frame, {}
        while len(out) < MAX_CHAIN and cur not in out:      # a loop in a broken tree ends the chain
            out[cur] = (R, t)
            parent = self._parent.get(cur)
            if parent is None or not self.is_static(cur):
                break
            last = self._last[cur]
            Re, te = quaternion_matrix(*last[3:]), np.array(last[:3], np.float64)
            R, t = Re @ R, Re @ t + te
            cur = parent
        return out

    def ancestors(self, frame: str) -> list[str]:
        """The frame's parents, nearest first, as far as the tree goes."""
        out, cur = [], frame_name(frame)
        while (cur := self._parent.get(cur)) is not None and len(out) < MAX_CHAIN and cur not in out:
            out.append(cur)
        return out

    def odometry_edge(self, laser_frames: list[str]) -> tuple[str, str] | None:
        """(odometry frame, base frame) of the transform the odometry is read from, published
        on /tf at least twice: a parent whose name holds "odom" (`odom`, `odom_combined`,
        `robot/odom`), over a child that a laser hangs from, else over `base_footprint`/
        `base_link`. Its values may all be equal: a vehicle that stood still has odometry."""
        moving = [(self._parent[c], c) for c, rows in self._series.items() if c not in self._latched and len(rows) >= 2]
        above = {a for f in laser_frames for a in [frame_name(f), *self.ancestors(f)]}
        for pick in ([e for e in moving if e[1] in above],
                     [e for e in moving if is_base_frame(e[1])]):
            if pick:
                return pick[0]
        return None

    def series(self, child: str) -> np.ndarray:
        """(K, 4) t, x, y, yaw of `child` in its parent frame, in the order published."""
        return np.array(self._series.get(frame_name(child), []), np.float64).reshape(-1, 4)
