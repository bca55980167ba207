"""The `icp` detector's shortcuts give bit for bit the numbers of the shared functions they
stand in for (`segments.face_beams`, `segments.inner_row_cost` and `blocks_ahead`, the beam check's table
sums, the grouped Kabsch solve), on seeded simulated scans and random faces: its
detections stay what the plain formulas give."""
from __future__ import annotations

import numpy as np
import pytest

from detector_scenes import face_pose, room, scan_of
from pallet_bench.pallet import FACE_800, pallet_body_frame
from pallet_bench.plugins import load_detector
from pallet_bench.segments import blocks_ahead, face_beams, inner_row_cost

pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def det():
    return load_detector("icp")[1]


def _scene(seed: int, fov_deg: float = 190.0):
    """A room with two pallets, and random faces around them (some near a face, some not);
    `fov_deg` 360: a full-circle scan (its seam rolled, its bearings taken modulo a turn)."""
    w = room()
    poses = [face_pose(1.6, 10, 15), face_pose(3.0, -25, -20)]
    for p in poses:
        w.add_pallet(p)
    rng = np.random.default_rng(seed)
    c, d = [], []
    for p in poses:
        body = pallet_body_frame(p)
        into = np.array([np.cos(body[2]), np.sin(body[2])])
        for k in range(6):      # near the front face, and near the inner rows (a row of blocks in front)
            yaw = body[2] + rng.normal(0, 0.02 if k % 2 else 0.2)
            c.append(body[:2] + (k % 3) * FACE_800.row_spacing * into + rng.normal(0, 0.01 if k % 2 else 0.15, 2))
            d.append([-np.sin(yaw), np.cos(yaw)])
    for _ in range(8):                                   # anywhere in front, any direction
        a, r, yaw = rng.uniform(-1.5, 1.5), rng.uniform(0.3, 6), rng.uniform(-np.pi, np.pi)
        c.append([r * np.cos(a), r * np.sin(a)])
        d.append([np.cos(yaw), np.sin(yaw)])
    return scan_of(w, seed=seed, fov_deg=fov_deg), np.array(c), np.array(d)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True)


@pytest.mark.parametrize("seed, fov", [(0, 190.0), (1, 190.0), (2, 190.0), (0, 360.0)])
def test_face_beams_pair_is_face_beams_twice(det, seed, fov):
    from pallet_bench_icp.detector import _Beams, face_beams_pair
    scan, c, d = _scene(seed, fov)
    beams = _Beams(scan, det.config.max_range)
    first, second = (det._check_half, det.config.samples), (det._width_half, 512)
    for rows in (slice(0, 1), slice(0, 3), slice(None)):
        with np.errstate(all="ignore"):
            pair = face_beams_pair(beams, c[rows], d[rows], first, second)
            alone = [face_beams(beams, c[rows], d[rows], *setting) for setting in (first, second)]
        for got, want in zip(pair, alone):
            for field in ("n", "cn", "possible", "idx", "denom", "r_line", "t", "dr", "along"):
                assert _same(getattr(got, field), getattr(want, field)), (seed, rows, field)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ahead_cost_is_inner_row_cost(det, seed):
    from pallet_bench_icp.detector import _Beams
    scan, c, d = _scene(seed)
    beams = _Beams(scan, det.config.max_range)
    for rows in (slice(0, 1), slice(0, 3), slice(None)):
        want = inner_row_cost(beams.pts, c[rows], d[rows], FACE_800, det.config.ahead_radius)
        assert _same(det._ahead_cost(beams, c[rows], d[rows]), want), (seed, rows)
        # the same probes of `_row_costs` (with the inner and back rows'), and its "no return
        # at any inner or back row place" is `blocks_ahead` one and two rows behind
        ahead, _, no_inner = det._row_costs(beams, c[rows], d[rows])
        assert _same(ahead, want), (seed, rows)
        behind = [blocks_ahead(beams.pts, c[rows], d[rows], det._ahead_centres, -k * FACE_800.row_spacing,
                               det.config.ahead_radius) for k in (1, 2)]
        assert _same(no_inner, (behind[0] + behind[1] == 0).astype(np.float64)), (seed, rows)
        if rows == slice(None):
            assert (want > 0).any() and (want == 0).any(), want        # both cases are exercised
            assert (no_inner > 0).any() and (no_inner == 0).any(), no_inner
    assert det._ahead_cost(beams, c[:0], d[:0]).shape == (0,)
    assert [v.shape for v in det._row_costs(beams, c[:0], d[:0])] == [(0,)] * 3


def test_check_shares_are_the_table_sums(det):
    """The beam check's shares from its table times `_cell_sums` equal the sums over the
    table's (region, state) cells written out, on random tables (zeros included)."""
    rng = np.random.default_rng(5)
    B = len(FACE_800.block_intervals())
    table = rng.integers(0, 6, (400, B + 3, 3)) * (rng.random((400, B + 3, 3)) < 0.7)
    sums = table.reshape(400, -1) @ det._cell_sums
    blocks, opening, beyond = table[:, 1:B + 1], table[:, B + 1], table[:, B + 2]
    behind_b, on_b, front_b = blocks.sum(axis=1).T
    n_open = opening.sum(axis=1)
    want = np.column_stack([on_b, on_b + behind_b, opening[:, 0], n_open, front_b + opening[:, 2],
                            front_b + on_b + behind_b + n_open, beyond[:, 1], beyond.sum(axis=1)])
    assert np.array_equal(sums[:, :8], want)
    assert np.array_equal(sums[:, 8:8 + B], blocks[:, :, 1]) and np.array_equal(sums[:, 8 + B:], blocks[:, :, 0])


def test_kabsch_rows_are_the_per_group_solution():
    from pallet_bench_icp.detector import _kabsch_2d, _kabsch_2d_rows
    rng = np.random.default_rng(6)
    count = [7, 30, 12]
    group = np.arange(3).repeat(count)
    a = rng.normal(size=(sum(count), 2))
    b = a @ np.array([[0.8, -0.6], [0.6, 0.8]]) + rng.normal(0, 0.01, a.shape) + 0.3
    for k, (x, y, yaw, c, s) in enumerate(_kabsch_2d_rows(a, b, count)):
        assert np.allclose([x, y, yaw], _kabsch_2d(a[group == k], b[group == k]), atol=1e-12)
        assert (c, s) == (np.cos(yaw), np.sin(yaw))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fitted_scores_are_the_residual_formula(det, seed):
    """The fitted faces' residual and score (plain Python floats in `_faces`) are `_residual`
    of the check's terms plus the fit, RMSE, width and ahead terms, and its logistic."""
    from pallet_bench_icp.detector import _Beams
    cfg = det.config
    scan, _, _ = _scene(seed)
    with np.errstate(all="ignore"):
        score, c, d, t = det._faces(_Beams(scan, cfg.max_range))
        check = tuple(t[k] for k in ("block_miss", "open_miss", "front", "beyond", "missing", "view", "ok"))
        res = (det._residual(None, c, d, *check) + cfg.w_fit * (1.0 - t["fitness"]) + cfg.w_rmse * t["rmse"] / 0.01
               + cfg.w_wide * t["wide"] + cfg.w_ahead * t["ahead"])
        want = 1.0 / (1.0 + np.exp((res - cfg.score_offset) / cfg.score_scale))
    assert len(score) >= 2 and _same(t["residual"], res) and _same(score, want)
