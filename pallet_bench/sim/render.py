"""World + sensor poses + sensor model -> a ScanSequence with exact ground truth."""
from __future__ import annotations

import numpy as np

from ..pallet import relative
from ..scan import GroundTruth, Scan, ScanSequence
from .raycast import cast
from .sensor import SensorModel
from .trajectory import OdometryModel
from .world import World

# A front face counts as visible when each of its three blocks has at least this many
# first geometric hits (before dropouts), with the face centre in the field of view and in
# range: the whole block/opening/block/opening/block pattern is in the scan, and 3 returns
# are the fewest that show a block as a surface (a line with a residual) rather than a
# point. A face with a block hidden, or seen so obliquely or far that a block gets 1-2
# beams, is "present, not visible": neither required of a detector or tracker nor held
# against it (docs/simulator.md). Head-on at 0.25 deg the 100 mm outer block gets ~7
# beams at 3 m and ~4 at 6 m.
MIN_BLOCK_BEAMS = 3
# ... and partly visible from this many beams on it in all (a block may be hidden): what
# training takes as a pallet (the visibility rule before the seventh stop, so the shipped
# fits and weights reproduce), never what evaluation requires.
MIN_FACE_BEAMS = 5

# Poses and odometry are rounded to 1e-9 (m, rad): libm's last bit may differ between
# CPUs, and rounding keeps that from reaching the bytes of a written suite.
DECIMALS = 9


def face_in_view(sensor_pose: np.ndarray, pallets: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """(P,) the face centre lies within the field of view and the range."""
    if pallets.shape[0] == 0:
        return np.zeros(0, bool)
    rel = relative(np.broadcast_to(sensor_pose, pallets.shape), pallets)
    rng_ = np.hypot(rel[:, 0], rel[:, 1])
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    half = 0.5 * sensor.angle_increment
    lo, hi = sensor.angle_min - half, sensor.angle_min + sensor.angle_increment * (sensor.beams - 1) + half
    inside = (bearing >= lo) & (bearing <= hi)
    if lo < -np.pi or hi > np.pi:   # a field of view past +-180 deg: the bearing one turn on or back too
        inside |= (bearing + 2 * np.pi <= hi) | (bearing - 2 * np.pi >= lo)
    return (rng_ <= sensor.range_max) & inside


def cast_frame(world: World, sensor_pose: np.ndarray, t: float, sensor: SensorModel):
    """Perfect ranges, incidence, the beams on each front block of each pallet (P, 3) and
    the primitive hit (-1 for none; segments first, then circles) for one frame."""
    segs, front, circles = world.at(t)
    dist, hit, cosi = cast(sensor_pose[:2], sensor.angle_min + sensor_pose[2], sensor.angle_increment, sensor.beams,
                           segs, circles, sensor.range_max)
    P = len(world.pallets)
    on = (hit >= 0) & (hit < segs.shape[0])
    tag = np.full(hit.shape, -1, np.int64)
    tag[on] = front[hit[on]]
    sel = tag >= 0
    cell = 3 * tag[sel] + world.front_blocks[hit[sel]]
    counts = np.bincount(cell, minlength=3 * P)[:3 * P].reshape(P, 3)
    return dist, cosi, counts, hit


def face_visible(block_beams: np.ndarray) -> np.ndarray:
    """(P,) from the beams on each front block (P, 3): every block is seen as a surface."""
    return (block_beams >= MIN_BLOCK_BEAMS).all(axis=1)


def render(name: str, world: World, poses: np.ndarray, sensor: SensorModel, rng_sensor: np.random.Generator,
           rng_odom: np.random.Generator, odometry: OdometryModel | None = OdometryModel(),
           meta: dict | None = None, t0: float = 0.0) -> ScanSequence:
    """Cast every frame of `poses` (T, 3) through `world` and the sensor model."""
    poses = np.round(np.asarray(poses, np.float64), DECIMALS)
    T = poses.shape[0]
    stamps = t0 + np.arange(T) / sensor.rate_hz
    odom = np.round(odometry.run(poses, rng_odom), DECIMALS) if odometry is not None else None
    pallets = np.round(world.pallet_poses, DECIMALS)
    visible = np.zeros((T, pallets.shape[0]), bool)
    partly = np.zeros((T, pallets.shape[0]), bool)
    block_beams = np.zeros((T, pallets.shape[0], 3), np.int64)
    scans = []
    for t in range(T):
        dist, cosi, counts, hit = cast_frame(world, poses[t], float(stamps[t] - t0), sensor)
        block_beams[t] = counts
        in_view = face_in_view(poses[t], pallets, sensor)
        visible[t] = face_visible(counts) & in_view
        partly[t] = (counts.sum(axis=1) >= MIN_FACE_BEAMS) & in_view
        ranges = sensor.measure(dist, cosi, rng_sensor)
        scans.append(Scan.create(ranges, sensor.angle_min, sensor.angle_increment, float(stamps[t]),
                                 range_min=sensor.range_min, range_max=sensor.range_max,
                                 odom=None if odom is None else odom[t]))
    truth = GroundTruth(pallets=pallets, sensor_poses=np.asarray(poses, np.float64), visible=visible,
                        pallet_count=int(pallets.shape[0]), partly_visible=partly)
    m = dict(meta or {})
    m["block_beams"] = block_beams
    m["face_beams"] = block_beams.sum(axis=2)
    return ScanSequence(name, scans, truth, m)
