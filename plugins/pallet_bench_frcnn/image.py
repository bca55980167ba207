"""The networks' input image of a scan: the occupancy bitmap and, for architectures with
`free_space`, a second channel of the pixels the beams passed through.

One occupancy bitmap cannot tell a row of three things with nothing behind it from a
pallet whose inner blocks are hidden: both are dark behind the face. The scanner knows
the difference (a beam that went on through the place, or none that got there), and the
free-space channel hands it to the networks: occupied 1/0 in channel 0, seen through
1/0 in channel 1, unknown where both are 0 (the three states of an occupancy grid).
Computed from the points alone, as rays from the sensor, so training augmentation that
moves the points moves the rays with them.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from pallet_bench.raster import Grid

from .config import Arch

# Bearings are binned at 0.25 deg (the finest beam spacing seen; 2.6 cm at 6 m, less
# than a pixel). A pixel takes the ray of the nearest return within RAY_GAP_BINS bins
# (1 deg: twice the coarsest spacing, 0.5 deg, so one missing return opens no hole,
# while a run of beams with no return stays unknown).
BIN_RAD = np.radians(0.25)
N_BINS = int(np.ceil(2 * np.pi / BIN_RAD))
RAY_GAP_BINS = 4


def _bin(bearing: np.ndarray) -> np.ndarray:
    return np.minimum(((bearing + np.pi) / BIN_RAD).astype(np.int64), N_BINS - 1)


@lru_cache(maxsize=8)
def _pixel_polar(grid: Grid, origin: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Bearing bin and distance (H * W,) of every pixel centre seen from `origin`,
    row-major (cached: at run time the origin is always the sensor's)."""
    rows, cols = np.mgrid[0:grid.height, 0:grid.width]
    xy = grid.to_metre(np.stack([rows.ravel(), cols.ravel()], axis=1).astype(np.float64)) - np.asarray(origin)
    bins, dist = _bin(np.arctan2(xy[:, 1], xy[:, 0])), np.hypot(xy[:, 0], xy[:, 1])
    bins.setflags(write=False)
    dist.setflags(write=False)
    return bins, dist


def free_space(points: np.ndarray, grid: Grid, origin=(0.0, 0.0)) -> np.ndarray:
    """(H, W) float32: 1 where a beam from `origin` to one of `points` passed through the
    pixel (its centre lies nearer than that return by more than a pixel), else 0."""
    d = np.asarray(points, np.float64).reshape(-1, 2) - np.asarray(origin, np.float64)
    d = d[np.isfinite(d).all(axis=1)]
    if not len(d):
        return np.zeros(grid.shape, np.float32)
    reach = np.full(N_BINS, np.inf)
    np.minimum.at(reach, _bin(np.arctan2(d[:, 1], d[:, 0])), np.hypot(d[:, 0], d[:, 1]))
    # bins without a return take the nearest lit bin's within RAY_GAP_BINS (ties: the lower bin)
    lit = np.flatnonzero(np.isfinite(reach))
    j = np.clip(np.searchsorted(lit, np.arange(N_BINS)), 1, max(len(lit) - 1, 1)) if len(lit) > 1 else np.zeros(N_BINS, int)
    if len(lit) > 1:
        j = np.where(np.arange(N_BINS) - lit[j - 1] <= lit[j] - np.arange(N_BINS), j - 1, j)
    near = lit[j]
    filled = np.where(np.abs(near - np.arange(N_BINS)) <= RAY_GAP_BINS, reach[near], np.inf)
    bins, dist = _pixel_polar(grid, (float(origin[0]), float(origin[1])))
    margin = 1.0 / min(grid.rx, grid.cy)   # one pixel, in metres
    return (dist < filled[bins] - margin).astype(np.float32).reshape(grid.shape)


def frame_image(points: np.ndarray, arch: Arch, origin=(0.0, 0.0)) -> np.ndarray:
    """(C, H, W) float32 input of the networks for points in the sensor frame; `origin`
    is where the sensor is (it moves when augmentation shifts the points)."""
    grid = arch.grid_obj
    occ = grid.render(points, value=1, dtype=np.float32)
    if not arch.free_space:
        return occ[None]
    free = free_space(points, grid, origin)
    free[occ > 0] = 0.0   # a pixel with a return is occupied, whatever passed its corner
    return np.stack([occ, free])
