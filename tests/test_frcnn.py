"""The frcnn plugin: networks, anchors, augmentation, pose fit, training, weights."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")

from frcnn_scenes import empty_scan, pallet_scan  # noqa: E402

from pallet_bench.pallet import wrap_angle  # noqa: E402
from pallet_bench_frcnn import weights as wfile  # noqa: E402
from pallet_bench_frcnn.anchors import face_box, fitted_anchors  # noqa: E402
from pallet_bench_frcnn.augment import rot90, training_image  # noqa: E402
from pallet_bench_frcnn.classifier import crop_regions  # noqa: E402
from pallet_bench_frcnn.config import ARCHS, FrcnnConfig  # noqa: E402
from pallet_bench_frcnn.data import Frame, fold_of_groups, split_specs  # noqa: E402
from pallet_bench_frcnn.detector import build_networks  # noqa: E402
from pallet_bench_frcnn.pose import fit_face, points_in_box  # noqa: E402
from pallet_bench_frcnn.train import region_epoch, classifier_epoch, make_optimizer, seed_everything  # noqa: E402

FACES = [(1.5, 0.2, np.pi), (2.0, -0.5, np.pi - 0.4), (1.2, 0.6, -np.pi + 0.3)]


def tiny_frames(n_neg: int = 1) -> list[Frame]:
    frames = [Frame(pallet_scan(f).points(), np.array([f]), f"g{i}") for i, f in enumerate(FACES)]
    frames += [Frame(empty_scan().points(), np.zeros((0, 3)), f"n{i}") for i in range(n_neg)]
    return frames


@pytest.mark.parametrize("name", sorted(ARCHS))
def test_network_shapes(name):
    arch = ARCHS[name]
    region, clf = build_networks(arch)
    region.eval()
    g = arch.grid_obj
    img = torch.from_numpy(g.render(pallet_scan(FACES[0]), 1, np.float32))[None]
    assert img.shape == (1, g.height, g.width)
    with torch.inference_mode():
        out = region([img])[0]
        boxes = torch.tensor([[10.0, 10.0, 40.0, 20.0], [0.0, 0.0, 5.0, 5.0]])
        crops = crop_regions(img, boxes, arch.crop)
        logits = clf(crops)
    assert out["boxes"].shape[1] == 4 and out["boxes"].shape[0] <= arch.max_regions
    assert crops.shape == (2, 1, arch.crop, arch.crop)
    assert logits.shape == (2, 2)


def test_anchors_are_three_sizes_and_three_ratios_fitted_to_faces():
    for arch in ARCHS.values():
        sizes, ratios = fitted_anchors(arch.grid_obj, arch.box_margin_m)
        assert len(sizes) == 3 and len(ratios) == 3
        assert sizes[0] < sizes[1] < sizes[2] and ratios[0] < ratios[1] < ratios[2]
        box = face_box(arch.grid_obj, (2.0, 0.0, np.pi), arch.box_margin_m)
        side = np.sqrt((box[2] - box[0]) * (box[3] - box[1]))
        assert sizes[0] * 0.7 < side < sizes[2] * 1.3


def test_rot90_moves_boxes_with_the_image():
    img = np.zeros((16, 16), np.float32)
    img[2:4, 10:15] = 1
    box = np.array([[10, 2, 14, 3]], np.float32)
    for k in (1, 2, 3):
        r, b = rot90(img, box, k)
        rows, cols = np.nonzero(r)
        assert (cols.min(), rows.min(), cols.max(), rows.max()) == tuple(b[0].astype(int))


def test_training_image_box_covers_the_face_points():
    arch = ARCHS["fast"]
    face = FACES[1]
    scan = pallet_scan(face, clutter=False)
    img, boxes = training_image(scan.points(), np.array([face]), arch.grid_obj, arch.box_margin_m, None)
    assert boxes.shape == (1, 4)
    front = points_in_box(scan.points(), arch.grid_obj, boxes[0], pad_px=0)
    assert len(front) >= 10


@pytest.mark.parametrize("face", FACES)
def test_pose_fit_of_the_front_face(face):
    arch = ARCHS["fast"]
    scan = pallet_scan(face)
    box = face_box(arch.grid_obj, face, arch.box_margin_m)
    x, y, yaw = fit_face(points_in_box(scan.points(), arch.grid_obj, box))
    assert np.hypot(x - face[0], y - face[1]) < 0.03
    assert abs(np.degrees(wrap_angle(yaw - face[2]))) < 1.0


def test_pose_fit_needs_points():
    assert fit_face(np.zeros((2, 2))) is None


def _few_steps(seed: int, steps: int = 3):
    arch = ARCHS["fast"]
    seed_everything(seed)
    region, clf = build_networks(arch)
    opt = make_optimizer(region.parameters(), 2e-3)
    losses = [region_epoch(region, opt, tiny_frames(), arch, seed, e) for e in range(steps)]
    return region, losses


def test_paper_region_network_sees_a_32_by_32_input():
    """The paper's "32 x 32 region network input": the 250 px bitmap (padded to 256) is
    reduced to 32 x 32 cells before its two 3 x 3 conv layers, so the feature map is 32 x 32
    at stride 8 and each anchor is scored from 7 x 7 cells (~1.6 m), a whole face. Weights
    of the older full-size reading ("paper" backbone) still rebuild as they were trained."""
    from pallet_bench_frcnn.backbone import build_backbone

    assert ARCHS["paper"].backbone == "paper32"
    x = torch.zeros(1, 1, 256, 256)
    x[0, 0, 100, 37] = 1.0                              # one occupied pixel -> its cell (12, 4)
    with torch.inference_mode():
        cells = build_backbone("paper32")[0](x)
        assert cells.shape == (1, 1, 32, 32) and cells[0, 0, 12, 4] == 1 and cells.sum() == 1
        assert build_backbone("paper32")(x).shape == (1, 40, 32, 32)
        assert build_backbone("paper")(x).shape == (1, 40, 256, 256)
    a, b = build_backbone("paper32").state_dict(), build_backbone("paper").state_dict()
    assert [v.shape for v in a.values()] == [v.shape for v in b.values()]


def test_every_architecture_has_default_epochs():
    """`pallet-bench train --set config=NAME` without --epochs reads them (a missing entry
    was an internal error)."""
    from pallet_bench_frcnn.train import EPOCHS

    assert set(EPOCHS) == set(ARCHS)
    assert EPOCHS["paper"] == (5, 5)          # what the shipped paper weights were trained with


def test_same_seed_same_weights_and_training_lowers_the_loss():
    torch.set_num_threads(1)
    a, losses = _few_steps(3, steps=5)
    b, _ = _few_steps(3, steps=5)
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    assert np.mean(losses[-2:]) < losses[0]


def test_classifier_training_is_deterministic_and_learns():
    arch = ARCHS["paper"]
    g = torch.Generator().manual_seed(0)
    xs = torch.zeros(64, 1, arch.crop, arch.crop)
    xs[:32, :, 10:14, :] = 1.0           # a bar: "pallet"
    xs[32:] = (torch.rand(32, 1, arch.crop, arch.crop, generator=g) > 0.95).float()
    ys = torch.cat([torch.ones(32, dtype=torch.int64), torch.zeros(32, dtype=torch.int64)])
    runs = []
    for _ in range(2):
        seed_everything(1)
        _, clf = build_networks(arch)
        opt = make_optimizer(clf.parameters(), 2e-3)
        runs.append(([classifier_epoch(clf, opt, xs, ys, 1, e) for e in range(8)], clf))
    (la, ca), (lb, cb) = runs
    assert la == lb
    assert all(torch.equal(p, q) for p, q in zip(ca.parameters(), cb.parameters()))
    assert la[-1] < la[0]


def test_weights_round_trip_with_weights_only(tmp_path):
    region, clf = build_networks(ARCHS["fast"])
    meta = {"arch": ARCHS["fast"].to_meta(), "seed": 0, "trained_for": {"fov": 3.3}}
    path = tmp_path / "w.pt"
    digest = wfile.save(path, meta, region.state_dict(), clf.state_dict())
    assert digest == wfile.sha256(path)
    data = wfile.load(path)          # torch.load(weights_only=True) inside
    assert data["meta"] == meta
    for k, v in region.state_dict().items():
        assert torch.equal(data["region"][k], v)


def test_bad_weights_are_one_config_error(tmp_path):
    from pallet_bench.errors import ConfigError
    from pallet_bench_frcnn.detector import FrcnnDetector

    with pytest.raises(ConfigError, match="no such weights file"):
        FrcnnDetector(FrcnnConfig(weights=str(tmp_path / "missing.pt")))
    bad = tmp_path / "garbage.pt"
    bad.write_bytes(b"\x00not a zip file at all" * 10)
    with pytest.raises(ConfigError, match="garbage.pt: not a readable weights file"):
        FrcnnDetector(FrcnnConfig(weights=str(bad)))
    other = tmp_path / "other.pt"
    torch.save({"some": torch.zeros(2)}, other)
    with pytest.raises(ConfigError, match="not a pallet-bench frcnn weights file"):
        FrcnnDetector(FrcnnConfig(weights=str(other)))


def test_folds_never_split_a_sequence():
    groups = [f"Class{c}/Scan{i}" for c in (1, 2) for i in range(1, 31) for _ in range(4)]
    fold = fold_of_groups(groups, 10, seed=0)
    assert set(fold.values()) == set(range(10))
    assert len(fold) == 60                       # one fold per sequence, whatever its frames
    counts = np.bincount(list(fold.values()))
    assert counts.max() - counts.min() <= 1


def test_specs_split_on_commas_that_start_a_spec():
    assert split_specs("pdt:../d#test,class1,sim:hard") == ["pdt:../d#test,class1", "sim:hard"]
    assert split_specs("sim:standard") == ["sim:standard"]


@pytest.mark.parametrize("config", ["fast", "paper"])
def test_shipped_weights_find_a_pallet_at_a_known_pose(config):
    from pallet_bench.plugins import registry

    if not wfile.shipped_path(config).is_file():
        pytest.skip(f"shipped {config} weights not built yet")
    spec = registry().get("frcnn")
    det = spec.make({"config": config})
    assert len(det.weights_sha256) == 64 and det.arch.name == config
    for face in [(1.6, 0.25, np.pi - 0.15), (2.2, -0.4, -np.pi + 0.35)]:
        dets = [d for d in det.detect(pallet_scan(face)) if d.score >= spec.default_threshold]
        assert dets, face
        best = min(dets, key=lambda d: np.hypot(d.x - face[0], d.y - face[1]))
        assert np.hypot(best.x - face[0], best.y - face[1]) < 0.05
        assert abs(np.degrees(wrap_angle(best.yaw - face[2]))) < 3.0
    assert not [d for d in det.detect(empty_scan()) if d.score >= spec.default_threshold]


@pytest.mark.slow
def test_resumed_training_equals_an_uninterrupted_one(tmp_path):
    from pallet_bench_frcnn.train import train

    torch.set_num_threads(1)
    arch, frames = ARCHS["fast"], tiny_frames()
    whole, _, _ = train(frames, arch, 5, (2, 1), tmp_path / "a.ckpt", show=False, run_id="r")
    train(frames, arch, 5, (1, 0), tmp_path / "b.ckpt", show=False, run_id="r")     # "interrupted" after epoch 1
    resumed, _, _ = train(frames, arch, 5, (2, 1), tmp_path / "b.ckpt", resume=True, show=False, run_id="r")
    for (k, va), vb in zip(whole.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(va, vb), k
    with pytest.raises(Exception, match="checkpoint of another run"):
        train(frames, arch, 5, (2, 1), tmp_path / "b.ckpt", resume=True, show=False, run_id="other")


def test_retrain_validation_fold_is_whole_train_blocks_never_test():
    from pallet_bench.sources.pdt import pdt_split
    from pallet_bench_frcnn.retrain import is_validation

    val = {n for n in range(1, 401) if is_validation(f"pdt:D#train|Class2/Scan{n}")}
    assert val and all(pdt_split(f"Class2/Scan{n}") == "train" for n in val)
    assert all({(n - 1) // 10 * 10 + k for k in range(1, 11)} <= val for n in val)   # whole blocks of 10
    assert not is_validation("sim:standard|approach_00")


def test_retrain_crop_augmentation_keeps_shape_and_occupancy_range():
    from pallet_bench_frcnn.retrain import augment_crops

    x = (torch.rand(64, 1, 32, 32) < 0.1).half()
    y = augment_crops(x, torch.Generator().manual_seed(0))
    assert y.shape == (64, 1, 32, 32) and y.dtype == torch.float32
    assert float(y.min()) >= 0.0 and float(y.max()) <= 1.0
    assert not torch.equal(y, x.float())


def test_inner_row_veto_flags_a_row_in_front_only():
    """`ahead_veto` (default on) drops a fitted face with a row of blocks 0.53 m in front of
    two or more of its blocks (an inner row of a pallet showing its 1200 side), not a front face."""
    from pallet_bench_frcnn.detector import FrcnnDetector
    assert FrcnnConfig().ahead_veto is True
    face = (2.0, 0.0, np.pi)                          # a face across x = 2 m, facing the sensor
    row_in_front = np.array([[2.0 - 0.5275, y] for y in (-0.35, 0.0, 0.35)])
    body_behind = row_in_front + [2 * 0.5275, 0.0]    # the pallet's own rows behind its face
    two_ahead = row_in_front[:2]
    one_ahead = row_in_front[:1]
    flags = [FrcnnDetector._inner_rows(p, [face, None]).tolist()
             for p in (row_in_front, body_behind, two_ahead, one_ahead)]
    assert flags == [[True, False], [False, False], [True, False], [False, False]]



@pytest.mark.parametrize("where", [(1.5, 0, 0), (2.0, 10, 20), (2.5, -15, -30)])
def test_behind_check_flags_a_row_with_nothing_behind_not_a_pallet(where):
    """`behind_veto` (default on, `behind_scale` 0.1): a fitted face whose pallet is not
    behind it (three blocks in a row and nothing else: box rows, rack uprights, PDT's
    Class2 look-alikes) is flagged, a EUR pallet's face is not; an unfitted face is left alone."""
    from detector_scenes import face_pose, front_row_only, pallet_scene, scan_of
    from pallet_bench.pallet import pallet_body_frame
    from pallet_bench_frcnn.detector import FrcnnDetector

    assert FrcnnConfig().behind_veto is True and FrcnnConfig().behind_scale == 0.1
    pose = face_pose(*where)
    body = pallet_body_frame(pose)
    face = (float(body[0]), float(body[1]), float(pose[2]))
    for seed in (0, 1):
        for world, flagged in ((pallet_scene(pose), False), (front_row_only(pose), True)):
            scan = scan_of(world, seed=seed)
            assert FrcnnDetector._nothing_behind(scan, scan.points(), [face, None]).tolist() == [flagged, False]
    with pytest.raises(ValueError, match="behind_scale"):
        FrcnnConfig(behind_scale=1.5)


@pytest.mark.skipif(not wfile.shipped_path("fast").is_file(), reason="shipped fast weights not built yet")
def test_shipped_detector_with_the_behind_check_keeps_pallets_and_drops_bare_rows():
    """End to end with the shipped weights: on bare rows of three blocks the networks alone
    reach 0.5 somewhere (0.07-0.68 here); with the behind check every row scores below the
    threshold, and every pallet's score is what it was."""
    from detector_scenes import face_pose, front_row_only, pallet_scene, scan_of
    from pallet_bench.plugins import load_detector

    on, off = load_detector("frcnn")[1], load_detector("frcnn", {"behind_veto": "false"})[1]
    half = load_detector("frcnn", {"behind_scale": "0.5"})[1]

    def scores(det, scan, pose):
        return sorted(d.score for d in det.detect(scan) if np.hypot(d.x - pose[0], d.y - pose[1]) < 0.3)

    def score(det, scan, pose):
        return max(scores(det, scan, pose), default=0.0)

    rows_off = []
    for where in [(1.5, 0, 0), (2.0, 10, 20), (2.5, -15, -30), (1.2, 20, 0)]:
        pose = face_pose(*where)
        for seed in (0, 1):
            row, pallet = scan_of(front_row_only(pose), seed=seed), scan_of(pallet_scene(pose), seed=seed)
            assert score(on, row, pose) < 0.5, (where, seed)
            assert score(on, pallet, pose) == score(off, pallet, pose), (where, seed)
            rows_off.append(score(off, row, pose))
            # a flagged face's score is behind_scale times the networks' (then score_min applies)
            scaled = [0.5 * s for s in scores(off, row, pose) if 0.5 * s >= half.config.score_min]
            assert scores(half, row, pose) == pytest.approx(scaled, abs=1e-6), (where, seed)
    assert max(rows_off) >= 0.5

@pytest.mark.skipif(not wfile.shipped_path("fast").is_file(), reason="shipped fast weights not built yet")
def test_region_pose_is_the_best_lines_face_in_the_box_else_the_fit():
    """`pose="lines"` (default): a region's pose is the best `lines` hypothesis (score >=
    pose_min_score) inside its box; a box holding none falls back to the line fit, which
    `pose="fit"` always uses."""
    from pallet_bench.plugins import registry
    from pallet_bench_lines.detector import LinesDetector

    assert FrcnnConfig().pose == "lines"
    face = (1.6, 0.25, np.pi - 0.15)
    scan = pallet_scan(face)
    points = scan.points()
    spec = registry().get("frcnn")
    det_lines, det_fit = spec.make({}), spec.make({"pose": "fit"})
    best = max(LinesDetector().detect(scan), key=lambda d: d.score)
    rc = det_lines.grid.to_pixel(np.array([[best.x - 0.1, best.y - 0.45], [best.x + 0.1, best.y + 0.45]]))
    on_face = [rc[:, 1].min(), rc[:, 0].min(), rc[:, 1].max(), rc[:, 0].max()]
    rc = det_lines.grid.to_pixel(np.array([[3.0, -2.7], [3.5, -2.5]]))      # a stretch of wall only
    on_wall = [rc[:, 1].min(), rc[:, 0].min(), rc[:, 1].max(), rc[:, 0].max()]
    boxes = np.array([on_face, on_wall], np.float64)
    got = det_lines._poses(points, boxes, det_lines._hypotheses(scan))
    assert got[0] == (best.x, best.y, best.yaw)
    assert got[1] == fit_face(points_in_box(points, det_lines.grid, boxes[1]))
    assert det_fit._hypotheses(scan) == []
    assert det_fit._poses(points, boxes, []) == [fit_face(points_in_box(points, det_fit.grid, b)) for b in boxes]
    # `pose="icp"`: the same rule with the icp detector's hypotheses
    from pallet_bench_icp.detector import ICPConfig, ICPDetector

    best_icp = max(ICPDetector(ICPConfig(inner_view=False)).detect(scan), key=lambda d: d.score)
    det_icp = spec.make({"pose": "icp"})
    got = det_icp._poses(points, boxes, det_icp._hypotheses(scan))
    assert got[0] == (best_icp.x, best_icp.y, best_icp.yaw)
    assert np.hypot(got[0][0] - face[0], got[0][1] - face[1]) < 0.03
    assert got[1] == fit_face(points_in_box(points, det_lines.grid, boxes[1]))
    with pytest.raises(ValueError, match="pose must be"):
        FrcnnConfig(pose="box")
    with pytest.raises(ValueError, match="pose_min_score"):
        FrcnnConfig(pose_min_score=1.5)


@pytest.mark.skipif(not wfile.shipped_path("fast").is_file(), reason="shipped fast weights not built yet")
def test_line_regions_give_the_classifier_a_face_the_region_network_missed(monkeypatch):
    """`line_regions` (default on): a `lines` hypothesis lying in no region box becomes a
    region of its own, the box of its face line, scored by the classifier and posed as the
    hypothesis; one inside a region's box adds nothing."""
    from pallet_bench.plugins import registry
    from pallet_bench_frcnn.anchors import face_box

    assert FrcnnConfig().line_regions is True
    spec = registry().get("frcnn")
    on, off = spec.make({}), spec.make({"line_regions": "false"})
    face = (1.6, 0.25, np.pi - 0.15)
    scan = pallet_scan(face)
    # the region network finds this face: both give the same detections
    assert [d.score for d in on.detect(scan)] == [d.score for d in off.detect(scan)]
    best = max(on._hypotheses(scan), key=lambda h: h.score)
    assert np.hypot(best.x - face[0], best.y - face[1]) < 0.05
    # the region network misses it (its boxes taken away): only line_regions still finds it
    for det in (on, off):
        monkeypatch.setattr(det, "regions", lambda img: (np.zeros((0, 4)), np.zeros(0)))
    assert not [d for d in off.detect(scan) if d.score >= spec.default_threshold]
    found = [d for d in on.detect(scan) if d.score >= spec.default_threshold]
    assert found
    top = max(found, key=lambda d: d.score)
    assert (top.x, top.y, top.yaw) == (best.x, best.y, best.yaw)
    assert top.box == pytest.approx(tuple(face_box(on.grid, (best.x, best.y, best.yaw), on.arch.box_margin_m)))
    assert not [d for d in on.detect(empty_scan()) if d.score >= spec.default_threshold]
    # a hypothesis inside a region's box is that region's pose, not a second region, also
    # where the region scores below score_min (with line_rescore off it is then dropped)
    rc = on.grid.to_pixel(np.array([[best.x, best.y]]))[0]
    box = np.array([[rc[1] - 6, rc[0] - 10, rc[1] + 4, rc[0] + 6]])
    for det in (on, off):
        monkeypatch.setattr(det, "regions", lambda img: (box.copy(), np.array([0.6])))
    no_rescore = spec.make({"line_rescore": "false"})
    monkeypatch.setattr(no_rescore, "regions", lambda img: (box.copy(), np.array([0.01])))
    assert len(on.detect(scan)) == 1 and len(off.detect(scan)) == 1 and no_rescore.detect(scan) == []


@pytest.mark.skipif(not wfile.shipped_path("fast").is_file(), reason="shipped fast weights not built yet")
def test_line_rescore_keeps_one_region_per_hypothesis_at_the_better_score(monkeypatch):
    """`line_rescore` (default on): of the regions a hypothesis poses, the best-scored one
    stays, with the higher of its score and that of the hypothesis' own box; without it,
    every such region is a detection at the same pose with the region network's box's score."""
    from pallet_bench.plugins import registry

    assert FrcnnConfig().line_rescore is True
    spec = registry().get("frcnn")
    on, off = spec.make({}), spec.make({"line_rescore": "false"})
    face = (1.6, 0.25, np.pi - 0.15)
    scan = pallet_scan(face)
    best = max(on._hypotheses(scan), key=lambda h: h.score)
    rc = on.grid.to_pixel(np.array([[best.x, best.y]]))[0]
    # two boxes around the face, off its centre, that the "region network" scores low
    boxes = np.array([[rc[1] - 6, rc[0] - 10, rc[1] + 4, rc[0] + 6], [rc[1] - 4, rc[0] - 6, rc[1] + 6, rc[0] + 10]])
    for det in (on, off):
        monkeypatch.setattr(det, "regions", lambda img: (boxes.copy(), np.array([0.2, 0.3])))
    own = on.classify(on.bitmap(scan.points()), on._face_boxes([best]))[0]
    assert own >= 0.5
    got = on.detect(scan)
    assert len(got) == 1 and got[0].score == pytest.approx(own)
    assert (got[0].x, got[0].y, got[0].yaw) == (best.x, best.y, best.yaw) and got[0].box == tuple(boxes[1])
    dup = off.detect(scan)
    assert sorted(d.score for d in dup) == pytest.approx([0.2, 0.3])
    assert {(d.x, d.y, d.yaw) for d in dup} == {(best.x, best.y, best.yaw)}
    # a region below score_min is rescored before the floor drops it
    for det in (on, off):
        monkeypatch.setattr(det, "regions", lambda img: (boxes[:1].copy(), np.array([0.01])))
    low = on.detect(scan)
    assert len(low) == 1 and low[0].score == pytest.approx(own) and low[0].box == tuple(boxes[0])
    assert off.detect(scan) == []


@pytest.mark.skipif(not wfile.shipped_path("fast").is_file(), reason="shipped fast weights not built yet")
def test_region_pose_does_not_slide_by_a_block_on_pdt(pdt_dir):
    """PDT #train files where the region's line fit put the face a block (~0.35 m) to the
    side of the labelled one (Class1 Scan182, Scan202): with `pose="lines"` every scan's
    best detection lies within 0.1 m of the label."""
    from pallet_bench.plugins import registry
    from pallet_bench.sources import open_dataset

    det = registry().get("frcnn").make({})
    seqs = {s.name: s for s in open_dataset(f"pdt:{pdt_dir}#class1").sequences()
            if s.name in ("Class1/Scan182", "Class1/Scan202")}
    assert len(seqs) == 2
    for seq in seqs.values():
        for t, scan in enumerate(seq.scans):
            label = seq.truth.in_sensor_frame(t)[0]
            best = max(det.detect(scan), key=lambda d: d.score)
            assert np.hypot(best.x - label[0], best.y - label[1]) < 0.1, (seq.name, t)


@pytest.mark.skipif(not wfile.shipped_path("fast").is_file(), reason="shipped fast weights not built yet")
def test_icp_pose_keeps_the_face_that_lines_puts_a_block_aside_on_pdt(pdt_dir):
    """PDT #train scans where the best `lines` hypothesis in the region is the face shifted
    by one block (~0.35 m) along its line, with a residual as low as the labelled face's:
    with `pose="icp"`, which also weighs the rows of blocks behind the face, the region's best
    detection lies within 0.1 m of the label (docs/frcnn.md)."""
    from pallet_bench.plugins import registry
    from pallet_bench.sources import open_dataset

    det = registry().get("frcnn").make({"pose": "icp"})
    frames = {"Class1/Scan138": (0, 1), "Class1/Scan162": (1,), "Class1/Scan165": (2,), "Class1/Scan169": (2,)}
    seqs = [s for s in open_dataset(f"pdt:{pdt_dir}#class1").sequences() if s.name in frames]
    assert len(seqs) == len(frames)
    for seq in seqs:
        for t in frames[seq.name]:
            label = seq.truth.in_sensor_frame(t)[0]
            best = max(det.detect(seq.scans[t]), key=lambda d: d.score)
            assert np.hypot(best.x - label[0], best.y - label[1]) < 0.1, (seq.name, t)


def test_the_bench_scores_with_the_runs_dont_care_faces():
    """`pallet_bench_frcnn.bench.evaluate` uses the run's definitions: a detection on a
    present but hidden face (one block behind a post) is neither true nor false, and the
    frame is left out of the frame test, as in `pallet-bench run`."""
    from pallet_bench.detection import Detection
    from pallet_bench.sim.render import render
    from pallet_bench.sim.sensor import S3000
    from pallet_bench.sim.world import World
    from pallet_bench_frcnn.bench import evaluate

    w = World()
    w.add_pallet([3.0, 0.0, np.pi])
    w.add_box(2.0, 0.35 * 2.0 / 3.0, 0.1, 0.1, 0.0)          # hides one block: present, not visible
    seq = render("t", w, np.zeros((1, 3)), S3000, np.random.default_rng(1), np.random.default_rng(2), None)
    assert not seq.truth.visible[0, 0]

    class OnTheFace:
        def detect_timed(self, scan):
            return [Detection(0.9, 3.0, 0.0, 0.0)], {"bitmap": 0.0, "networks": 0.0, "pose": 0.0, "fine": 0.0}

    r = evaluate(OnTheFace(), [seq], 0.5)
    assert r["detection"]["fp"] == 0 and r["detection"]["tp"] == 0
    assert r["classification"]["frames_without"] == 0


def test_subnormal_weights_load_as_zero_and_nothing_else_changes(tmp_path):
    """A few subnormal weights put every product with them on the CPU's slow path (4x
    slower inference, measured); they are read as 0, every other value as saved."""
    region, clf = build_networks(ARCHS["fast"])
    state = {k: v.clone() for k, v in region.state_dict().items()}
    name = next(k for k, v in state.items() if v.is_floating_point() and v.numel() > 4)
    tiny = torch.finfo(torch.float32).tiny
    state[name].view(-1)[:3] = torch.tensor([tiny / 4, -tiny / 1000, tiny])   # two subnormal, one normal
    path = tmp_path / "w.pt"
    wfile.save(path, {"arch": ARCHS["fast"].to_meta()}, state, clf.state_dict())
    got = wfile.load(path)["region"]
    assert got[name].view(-1)[:3].tolist() == [0.0, 0.0, tiny]
    for k, v in state.items():
        if k != name:
            assert torch.equal(got[k], v), k
    assert torch.equal(got[name].view(-1)[3:], state[name].view(-1)[3:])


def test_training_mines_with_a_region_network_free_of_subnormals(monkeypatch):
    """The region stage's subnormal weights are set to 0 before the classifier's images
    are mined with it (mining on the slow path took 4x longer, measured)."""
    import pallet_bench_frcnn.train as tr

    real = tr.region_epoch
    tiny = torch.finfo(torch.float32).tiny

    def epoch_leaving_a_subnormal(region, *args, **kwargs):
        loss = real(region, *args, **kwargs)
        with torch.no_grad():
            next(region.parameters()).view(-1)[0] = tiny / 8
        return loss

    import pallet_bench_frcnn.crops as crops

    seen, crops_build = [], crops.build_crop_set

    def mining(frames, arch, seed, region, **kw):   # the smallest non-zero weight it mines with
        seen.append(min(float(p.detach().abs()[p != 0].min()) for p in region.parameters() if (p != 0).any()))
        return crops_build(frames, arch, seed, region, **kw)

    monkeypatch.setattr(tr, "region_epoch", epoch_leaving_a_subnormal)
    monkeypatch.setattr(crops, "build_crop_set", mining)
    torch.set_num_threads(1)
    region, _, _ = tr.train(tiny_frames(), ARCHS["fast"], seed=0, epochs=(1, 1), show=False)
    assert seen and seen[0] >= tiny
    assert not any(bool(((p.abs() < tiny) & (p != 0)).any()) for p in region.parameters())
