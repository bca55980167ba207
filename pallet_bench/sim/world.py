"""The 2D world at scan height: walls, racks, boxes, cylinders, walking people, and EUR
pallets as their nine blocks, so every face of every pallet exists physically.

Everything is line segments (S, 4) and circles (C, 3) in one world frame. A pallet's
front (800) face is tagged on its segments, which is how visibility is counted from the
beams that actually hit it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..pallet import block_rectangles, pallet_body_frame, transform_points

LEG_RADIUS = 0.055


def rectangle_segments(corners_local: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Axis-aligned local rectangles [x0, y0, x1, y1] (K, 4) placed by `frame` -> (4K, 4) segments."""
    r = np.asarray(corners_local, float).reshape(-1, 4)
    c = np.stack([r[:, [0, 1]], r[:, [2, 1]], r[:, [2, 3]], r[:, [0, 3]]], axis=1)   # (K, 4, 2)
    w = transform_points(frame, c.reshape(-1, 2)).reshape(-1, 4, 2)
    return np.concatenate([w, np.roll(w, -1, axis=1)], axis=2).reshape(-1, 4)


def box_segments(cx: float, cy: float, length: float, width: float, yaw: float) -> np.ndarray:
    return rectangle_segments([[-length / 2, -width / 2, length / 2, width / 2]], np.array([cx, cy, yaw]))


@dataclass
class Person:
    """A person as two legs; walks from `start` with `velocity` (m/s), legs swinging."""

    start: np.ndarray
    velocity: np.ndarray
    stride_hz: float = 0.9
    swing_m: float = 0.15
    stance_m: float = 0.11          # half the distance between the legs
    phase: float = 0.0

    def legs(self, t: float) -> np.ndarray:
        """(2, 3) leg circles at time t."""
        body = self.start + self.velocity * t
        speed = float(np.hypot(*self.velocity))
        heading = np.arctan2(self.velocity[1], self.velocity[0]) if speed > 1e-6 else self.phase
        fwd = np.array([np.cos(heading), np.sin(heading)])
        side = np.array([-fwd[1], fwd[0]])
        swing = self.swing_m * min(speed, 1.0) * np.sin(2 * np.pi * self.stride_hz * t + self.phase)
        left = body + side * self.stance_m + fwd * swing
        right = body - side * self.stance_m - fwd * swing
        return np.array([[*left, LEG_RADIUS], [*right, LEG_RADIUS]])


@dataclass
class World:
    segments: list = field(default_factory=list)       # arrays (k, 4)
    seg_front: list = field(default_factory=list)      # arrays (k,) pallet index of a front-face segment, else -1
    seg_block: list = field(default_factory=list)      # arrays (k,) which front block (0..2) a front-face segment is, else -1
    seg_kind: list = field(default_factory=list)       # one kind name per added array
    circles: list = field(default_factory=list)        # (x, y, r)
    people: list = field(default_factory=list)
    pallets: list = field(default_factory=list)        # front face poses of true pallets
    objects: dict = field(default_factory=dict)        # kind -> count, for meta

    def _add(self, kind: str, segs: np.ndarray, front: np.ndarray | None = None,
             block: np.ndarray | None = None) -> None:
        segs = np.asarray(segs, float).reshape(-1, 4)
        self.segments.append(segs)
        self.seg_front.append(np.full(len(segs), -1, np.int64) if front is None else front)
        self.seg_block.append(np.full(len(segs), -1, np.int64) if block is None else block)
        self.seg_kind.append(kind)
        self.objects[kind] = self.objects.get(kind, 0) + 1

    def add_wall(self, p0, p1) -> None:
        self._add("wall", [[*p0, *p1]])

    def add_box(self, cx, cy, length, width, yaw, kind: str = "box") -> None:
        self._add(kind, box_segments(cx, cy, length, width, yaw))

    def add_cylinder(self, cx, cy, r, kind: str = "cylinder") -> None:
        self.circles.append((cx, cy, r))
        self.objects[kind] = self.objects.get(kind, 0) + 1

    def add_person(self, person: Person) -> None:
        self.people.append(person)
        self.objects["person"] = self.objects.get("person", 0) + 1

    def add_pallet(self, face_pose, *, truth: bool = True, keep_blocks=None, kind: str = "pallet") -> int:
        """A EUR pallet whose front face has `face_pose`. `truth=False` makes a distractor
        (not in the ground truth), e.g. a broken pallet with only `keep_blocks` of its nine."""
        face_pose = np.asarray(face_pose, float)
        rects = block_rectangles()
        idx = np.arange(9) if keep_blocks is None else np.asarray(keep_blocks)
        segs = rectangle_segments(rects[idx], pallet_body_frame(face_pose))
        front = np.full(len(segs), -1, np.int64)
        block = np.full(len(segs), -1, np.int64)
        p = -1
        if truth:
            p = len(self.pallets)
            self.pallets.append(face_pose)
            # the first edge of each front-row block (blocks 0..2) lies on the face line x = 0
            for k, b in enumerate(idx):
                if b < 3:
                    front[4 * k + 3] = p       # edge from (x0, y1) back to (x0, y0)
                    block[4 * k + 3] = b
        self._add(kind, segs, front, block)
        return p

    def add_rack(self, p0, p1, upright_spacing: float, *, upright=(0.10, 0.08), beam: bool = False,
                 depth: float = 1.1) -> None:
        """A rack row from p0 to p1: pairs of uprights (front and back frame) every
        `upright_spacing`; `beam` adds the bottom beam at scan height along the front."""
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        length = float(np.hypot(*(p1 - p0)))
        yaw = float(np.arctan2(*(p1 - p0)[::-1]))
        frame = np.array([p0[0], p0[1], yaw])
        n = max(int(length // upright_spacing), 1)
        xs = np.linspace(0.0, length, n + 1)
        ux, uy = upright
        rects = [[x - ux / 2, yy - uy / 2, x + ux / 2, yy + uy / 2] for x in xs for yy in (0.0, depth)]
        if beam:
            rects.append([0.0, -uy / 2, length, -uy / 2 + 0.05])
        self._add("rack", rectangle_segments(rects, frame))

    def at(self, t: float):
        """The scene at time t: (segments (S, 4), front tag (S,), circles (C, 3))."""
        segs = np.concatenate(self.segments) if self.segments else np.zeros((0, 4))
        front = np.concatenate(self.seg_front) if self.seg_front else np.zeros(0, np.int64)
        circ = [np.asarray(self.circles, float).reshape(-1, 3)] + [p.legs(t) for p in self.people]
        return segs, front, np.concatenate(circ)

    @property
    def front_blocks(self) -> np.ndarray:
        """(S,) for each segment of `at()`: which front block (0..2) of its pallet's face it
        is, else -1."""
        return np.concatenate(self.seg_block) if self.seg_block else np.zeros(0, np.int64)

    @property
    def pallet_poses(self) -> np.ndarray:
        return np.asarray(self.pallets, float).reshape(-1, 3)
