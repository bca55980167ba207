"""EUR/EPAL pallet geometry, 2D poses and frames.

Frames follow ROS REP 103: x forward, y left, yaw counter-clockwise. A 2D pose is an
array ``[x, y, yaw]`` (metres, radians). A pallet's pose is the centre of its front
face and the yaw of the face normal pointing *out of* the face, towards where a fork
would come from: a pallet straight ahead of the sensor, facing it, has yaw = pi.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# EUR/EPAL pallet, EN 13698-1: 1200 x 800 mm, nine blocks at scan height.
PALLET_LENGTH = 1.200  # along the 800 faces (the side the 1200 face spans)
PALLET_WIDTH = 0.800   # the 800 face, the one forks usually enter
BLOCK_DEPTH = 0.145    # every block is 145 mm deep along the 1200 side
FACE_800_BLOCKS = (0.100, 0.145, 0.100)   # block widths along the 800 face
FACE_800_OPENING = 0.2275
FACE_1200_BLOCKS = (0.145, 0.145, 0.145)  # block widths along the 1200 face
FACE_1200_OPENING = 0.3825


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def pose(x: float, y: float, yaw: float) -> np.ndarray:
    return np.array([x, y, yaw], dtype=np.float64)


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊕ b: pose b, given in frame a, expressed in a's parent frame. Broadcasts over (..., 3)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a: np.ndarray) -> np.ndarray:
    """The pose of the parent frame seen from frame a."""
    a = np.asarray(a, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -(c * a[..., 0] + s * a[..., 1])
    y = -(-s * a[..., 0] + c * a[..., 1])
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose b (in the parent frame) seen from frame a: inverse(a) ⊕ b."""
    return compose(inverse(a), b)


def transform_points(p: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 2) given in frame p, expressed in p's parent frame."""
    p = np.asarray(p, float)
    c, s = np.cos(p[2]), np.sin(p[2])
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(points, float) @ rot.T + p[:2]


def yaw_difference(a, b):
    """Smallest signed difference a - b of two angles."""
    return wrap_angle(np.asarray(a) - np.asarray(b))


@dataclass(frozen=True)
class FaceModel:
    """Blocks along one face at scan height: widths and openings, left to right."""

    name: str
    blocks: tuple[float, ...]
    opening: float
    row_spacing: float = 0.0    # from this face's row of blocks to the next row behind it (centres)

    @property
    def width(self) -> float:
        return sum(self.blocks) + self.opening * (len(self.blocks) - 1)

    def block_intervals(self) -> np.ndarray:
        """(B, 2) start/end of each block along the face, centred on the face centre."""
        out, s = [], -self.width / 2
        for w in self.blocks:
            out.append((s, s + w))
            s += w + self.opening
        return np.array(out)


# behind an 800 face the rows are one block spacing of the 1200 side apart, and vice versa
FACE_800 = FaceModel("800", FACE_800_BLOCKS, FACE_800_OPENING, (PALLET_LENGTH - BLOCK_DEPTH) / 2)
FACE_1200 = FaceModel("1200", FACE_1200_BLOCKS, FACE_1200_OPENING, (PALLET_WIDTH - FACE_800_BLOCKS[0]) / 2)


def block_rectangles() -> np.ndarray:
    """The nine blocks of a EUR pallet at scan height, (9, 4) as [x0, y0, x1, y1], in the
    pallet frame: origin at the centre of the front 800 face, x pointing *into* the
    pallet (away from the fork), y along the face. The pallet pose's yaw is that frame's
    x axis + pi."""
    rects = []
    along_1200 = [(0.0, BLOCK_DEPTH), ((PALLET_LENGTH - BLOCK_DEPTH) / 2, (PALLET_LENGTH + BLOCK_DEPTH) / 2),
                  (PALLET_LENGTH - BLOCK_DEPTH, PALLET_LENGTH)]
    for x0, x1 in along_1200:
        for y0, y1 in FACE_800.block_intervals():
            rects.append((x0, y0, x1, y1))
    return np.array(rects)


def pallet_body_frame(face_pose: np.ndarray) -> np.ndarray:
    """The frame of `block_rectangles` for a pallet whose front face has `face_pose`
    (3,), or for each of many (..., 3)."""
    face_pose = np.asarray(face_pose, float)
    return np.concatenate([face_pose[..., :2], wrap_angle(face_pose[..., 2:] + np.pi)], axis=-1)


# the four faces of a pallet in its body frame (`block_rectangles`' frame): front 800,
# back 800, the two 1200 sides, each with its normal pointing out of the pallet
_FACES_IN_BODY = np.array([
    [0.0, 0.0, np.pi],
    [PALLET_LENGTH, 0.0, 0.0],
    [PALLET_LENGTH / 2, PALLET_WIDTH / 2, np.pi / 2],
    [PALLET_LENGTH / 2, -PALLET_WIDTH / 2, -np.pi / 2],
])
_FACES_IN_BODY.flags.writeable = False


def back_faces(face_poses: np.ndarray) -> np.ndarray:
    """(P, 3) poses of the other 800 face of each pallet whose front faces are `face_poses`
    (P, 3): `other_faces`' second row for many pallets at once. A EUR pallet has two alike
    800 faces; ground truth names one of them."""
    return compose(pallet_body_frame(np.asarray(face_poses, float).reshape(-1, 3)), _FACES_IN_BODY[1])


def other_faces(face_pose: np.ndarray) -> np.ndarray:
    """(4, 3) poses of all four faces of the pallet whose front face is `face_pose`:
    front 800, back 800, and the two 1200 sides (a pallet can be approached from any
    side; the 1200 faces are a different `FaceModel`)."""
    return compose(np.broadcast_to(pallet_body_frame(face_pose), _FACES_IN_BODY.shape), _FACES_IN_BODY)
