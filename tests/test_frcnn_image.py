"""The networks' input image (image.py): occupancy, and the free-space channel of
architectures that have it."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from frcnn_scenes import ANGLE_INC, ANGLE_MIN, pallet_scan

from pallet_bench.scan import Scan
from pallet_bench_frcnn.config import ARCHS
from pallet_bench_frcnn.image import frame_image, free_space

FAST = ARCHS["fast"]
FREE = dataclasses.replace(FAST, free_space=True)


def wall_points(x: float, y0: float = -1.0, y1: float = 1.0, step: float = 0.01) -> np.ndarray:
    y = np.arange(y0, y1 + step / 2, step)
    return np.stack([np.full_like(y, x), y], axis=1)


def pixel(grid, x, y):
    r, c = np.rint(grid.to_pixel(np.array([x, y]))).astype(int)
    return r, c


def test_without_free_space_the_image_is_the_occupancy_bitmap():
    scan = pallet_scan((1.5, 0.2, np.pi))
    img = frame_image(scan.points(), FAST)
    assert img.shape == (1, *FAST.grid_obj.shape) and img.dtype == np.float32
    assert np.array_equal(img[0], FAST.grid_obj.render(scan.points(), value=1, dtype=np.float32))
    assert FAST.channels == 1 and FREE.channels == 2


def test_free_space_lies_between_the_sensor_and_the_returns_only():
    g = FREE.grid_obj
    free = free_space(wall_points(3.0), g)
    for x in (0.5, 1.5, 2.8):          # in front of the wall, straight ahead: seen through
        assert free[pixel(g, x, 0.0)] == 1
    for x in (3.3, 4.5):               # behind the wall: unknown
        assert free[pixel(g, x, 0.0)] == 0
    assert free[pixel(g, 2.0, 2.5)] == 0   # off to the side, where no beam returned: unknown
    assert free[pixel(g, 3.0, 0.0)] == 0   # the return's own pixel is not free


def test_a_missing_return_opens_no_hole_but_a_run_of_them_stays_unknown():
    g = FREE.grid_obj
    a = np.radians(np.arange(-30.0, 30.01, 0.5))
    keep = np.ones(len(a), bool)
    keep[np.argmin(np.abs(a - np.radians(10.0)))] = False                      # one beam lost at 10 deg
    keep[(a > np.radians(-15.0)) & (a < np.radians(-5.0))] = False             # 10 deg with no return
    pts = np.stack([3.0 * np.cos(a[keep]), 3.0 * np.sin(a[keep])], axis=1)
    free = free_space(pts, g)
    assert free[pixel(g, 2.0 * np.cos(np.radians(10.0)), 2.0 * np.sin(np.radians(10.0)))] == 1
    assert free[pixel(g, 2.0 * np.cos(np.radians(-10.0)), 2.0 * np.sin(np.radians(-10.0)))] == 0


def test_rays_start_where_the_sensor_is():
    g = FREE.grid_obj
    pts = wall_points(3.0)
    px = 1.0 / g.cy
    moved = free_space(pts + [0.0, 10 * px], g, origin=(0.0, 10 * px))   # sensor and wall shifted by 10 px
    still = free_space(pts, g)
    assert still.sum() > 1000
    same = moved[:, 10:] == still[:, :-10]           # the same rays, moved (but for rounding at their edges)
    assert same.mean() > 0.995
    # seen from the side (the sensor at y = +0.5, the wall as before) the rays lean
    lean = free_space(pts, g, origin=(0.0, 0.5))
    assert lean[pixel(g, 2.0, 0.8)] == 1        # on a ray from (0, 0.5) to the wall at y = 0.95
    assert still[pixel(g, 2.0, 0.8)] == 0       # from (0, 0) that ray would meet x = 3 at y = 1.2, past the wall
    assert lean[pixel(g, 2.0, -0.9)] == 0 and still[pixel(g, 2.0, -0.6)] == 1


def test_the_free_channel_never_marks_an_occupied_pixel_and_follows_the_scan():
    scan = pallet_scan((1.5, 0.2, np.pi))
    img = frame_image(scan.points(), FREE)
    assert img.shape == (2, *FREE.grid_obj.shape)
    assert not np.any((img[0] > 0) & (img[1] > 0))
    assert img[1].sum() > 50 * img[0].sum() / 10       # most of what lies before the returns is free
    # NaN points are dropped, not raised on
    pts = np.vstack([scan.points(), [[np.nan, 1.0]]])
    assert np.array_equal(frame_image(pts, FREE)[1], img[1])


def test_no_points_give_an_empty_image():
    img = frame_image(np.zeros((0, 2)), FREE)
    assert img.shape == (2, *FREE.grid_obj.shape) and not img.any()


@pytest.mark.parametrize("name", sorted(ARCHS))
def test_networks_take_the_two_channel_image(name):
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchvision")
    from pallet_bench_frcnn.classifier import crop_regions
    from pallet_bench_frcnn.detector import build_networks

    arch = dataclasses.replace(ARCHS[name], free_space=True)
    region, clf = build_networks(arch)
    region.eval()
    img = torch.from_numpy(frame_image(pallet_scan((1.5, 0.2, np.pi)).points(), arch))
    with torch.inference_mode():
        out = region([img])[0]
        crops = crop_regions(img, torch.tensor([[10.0, 10.0, 40.0, 20.0]]), arch.crop)
        assert crops.shape == (1, 2, arch.crop, arch.crop)
        assert clf(crops).shape == (1, 2)
        assert crop_regions(img, torch.zeros((0, 4)), arch.crop).shape == (0, 2, arch.crop, arch.crop)
    assert out["boxes"].shape[1] == 4


def test_training_image_shifts_the_rays_with_the_points():
    from pallet_bench_frcnn.augment import training_image

    scan = Scan.create(np.full(int(np.radians(60) / ANGLE_INC), 3.0), -np.radians(30), ANGLE_INC)
    rng = np.random.default_rng(3)
    for _ in range(5):
        img, _ = training_image(scan.points(), np.zeros((0, 3)), FREE, rng, rotate=False)
        assert img.shape == (2, *FREE.grid_obj.shape)
        assert not np.any((img[0] > 0) & (img[1] > 0))
        # every free pixel lies nearer the sensor than the arc of returns (r = 3 m +- shift)
        rows, cols = np.nonzero(img[1])
        xy = FREE.grid_obj.to_metre(np.stack([rows, cols], axis=1).astype(float))
        assert np.hypot(xy[:, 0], xy[:, 1]).max() < 3.0 + 0.45


def test_retrain_crop_augmentation_adds_stray_returns_to_occupancy_only():
    torch = pytest.importorskip("torch")
    from pallet_bench_frcnn.retrain import augment_crops

    x = torch.zeros(64, 2, 32, 32)
    x[:, 1] = 1.0                                    # all seen through, nothing hit
    y = augment_crops(x, torch.Generator().manual_seed(0))
    assert y.shape == x.shape
    stray = y[:, 0] > 0
    assert stray.any() and not (y[:, 1][stray] > 0).any()
