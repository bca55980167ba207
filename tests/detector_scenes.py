"""Scenes for the classical-detector tests, cast with the simulator's ray caster and
S3000 sensor model (1 cm quantisation, PDT's two-level range noise)."""
from __future__ import annotations

import numpy as np

from pallet_bench.pallet import FACE_800, FACE_1200, block_rectangles, pallet_body_frame
from pallet_bench.scan import Scan
from pallet_bench.sim.raycast import cast
from pallet_bench.sim.sensor import SensorModel
from pallet_bench.sim.world import Person, World, rectangle_segments


def face_pose(distance: float, bearing_deg: float, yaw_offset_deg: float) -> np.ndarray:
    """A face `distance` ahead at `bearing_deg`, turned `yaw_offset_deg` from facing the sensor."""
    b = np.radians(bearing_deg)
    return np.array([distance * np.cos(b), distance * np.sin(b), b + np.pi + np.radians(yaw_offset_deg)])


def scan_of(world: World, *, fov_deg: float = 190.0, resolution_deg: float = 0.25, seed: int = 0,
            negative: bool = False, noisy: bool = True) -> Scan:
    sensor = SensorModel(fov_deg=fov_deg, resolution_deg=resolution_deg)
    if not noisy:
        sensor = sensor.replace(noise_std_m=0.0, step_prob=0.0, outlier_prob=0.0, mixed_pixel_prob=0.0,
                                dropout_prob=0.0)
    n = int(round(fov_deg / resolution_deg)) + 1
    inc = np.radians(resolution_deg)
    a0 = -np.radians(fov_deg) / 2
    segs, _, circles = world.at(0.0)
    dist, _, cos_inc = cast(np.zeros(2), a0, inc, n, segs, circles, sensor.range_max)
    ranges = sensor.measure(dist, cos_inc, np.random.default_rng(seed))
    if negative:   # the same scan as a scanner turning clockwise would report it
        return Scan.create(ranges[::-1], a0 + inc * (n - 1), -inc, range_min=sensor.range_min)
    return Scan.create(ranges, a0, inc, range_min=sensor.range_min, range_max=sensor.range_max)


def room(world: World | None = None) -> World:
    """Walls 6 m ahead and 3.5 m to each side: a warehouse aisle."""
    w = world or World()
    w.add_wall((6.0, -3.5), (6.0, 3.5))
    w.add_wall((-1.0, 3.5), (6.0, 3.5))
    w.add_wall((-1.0, -3.5), (6.0, -3.5))
    return w


def pallet_scene(pose, **kw) -> World:
    w = room()
    w.add_pallet(pose, **kw)
    return w


def front_row_only(pose) -> World:
    """The three blocks of a face and nothing behind them: a row of three things spaced
    like a pallet's blocks (what PDT's Class2 look-alikes mostly are; `sim:hard`'s box rows
    and rack uprights)."""
    w = room()
    w._add("row", rectangle_segments(block_rectangles()[:3], pallet_body_frame(pose)))
    return w


def clutter_scene() -> World:
    """No pallet: walls, boxes, a cylinder, a person, a rack of uprights."""
    w = room()
    w.add_box(2.0, 1.0, 0.8, 0.6, 0.3)
    w.add_box(3.0, -1.5, 1.2, 0.8, -0.2)
    w.add_box(1.5, -0.5, 0.4, 0.4, 0.0)
    w.add_cylinder(2.5, 0.2, 0.15)
    w.add_person(Person(start=np.array([1.8, 2.2]), velocity=np.zeros(2)))
    w.add_rack((4.5, -3.0), (4.5, 3.0), 0.9)
    return w


def side_on_pallet(yaw: float, seed: int, x0: float = 1.6, y0: float = 0.0):
    """Nine blocks of a pallet showing the sensor its 1200 side (face line about x = x0,
    centred on y = y0), turned by `yaw` about its centre: its 800 rows run away from the
    sensor, and seen obliquely an inner one looks like a face. Moved aside (y0), its outer
    800 row is seen nearly edge-on and the inner rows behind it less so (PDT Class2 Scan150)."""
    w = room()
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    mid = np.array([x0 + 0.4, y0])
    for lo8, hi8 in FACE_800.block_intervals():          # along x: the 800 side
        for lo12, hi12 in FACE_1200.block_intervals():   # along y: the 1200 side
            p = rot @ np.array([(lo8 + hi8) / 2, (lo12 + hi12) / 2]) + mid
            w.add_box(p[0], p[1], hi8 - lo8, hi12 - lo12, yaw)
    return scan_of(w, seed=seed)
