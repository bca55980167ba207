"""The frcnn fine stage: the 1 cm face-frame image and weights that carry the stage."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")

from frcnn_scenes import pallet_scan  # noqa: E402

from pallet_bench.pallet import FACE_800  # noqa: E402
from pallet_bench_frcnn import weights as wfile  # noqa: E402
from pallet_bench_frcnn.config import ARCHS, FrcnnConfig  # noqa: E402
from pallet_bench_frcnn.detector import FrcnnDetector, build_networks  # noqa: E402
from pallet_bench_frcnn.fine import (ALONG_HALF_M, ALONG_PX, DEPTH_M, DEPTH_PX, build_fine,  # noqa: E402
                                     face_image, face_images)


@pytest.mark.parametrize("face", [(1.6, 0.25, np.pi - 0.15), (2.2, -0.4, -np.pi + 0.35)])
def test_face_image_shows_the_three_front_blocks_on_the_face_row(face):
    img = face_image(pallet_scan(face, clutter=False).points(), face)
    assert img.shape == (DEPTH_PX, ALONG_PX) and set(np.unique(img)) <= {0.0, 1.0}
    row = int(-DEPTH_M[0] / (DEPTH_M[1] - DEPTH_M[0]) * DEPTH_PX)
    front = img[row - 1:row + 1].max(0)                  # the face line, +-2 cm
    u = (np.arange(ALONG_PX) + 0.5) * (2 * ALONG_HALF_M / ALONG_PX) - ALONG_HALF_M
    on_block = np.zeros(ALONG_PX, bool)
    for a, b in FACE_800.block_intervals():
        on_block |= (u >= a - 0.015) & (u <= b + 0.015)
    assert front[on_block].mean() >= 0.5               # beams are ~1 cm apart at 1.6..2.2 m
    assert front[~on_block & (np.abs(u) < 0.4)].sum() == 0    # nothing on the line in the openings
    assert img[row + 2:].sum() > 0                            # the blocks behind the openings


def test_face_images_batch_and_empty_points():
    faces = [(1.5, 0.0, np.pi), (2.0, 0.3, np.pi - 0.2)]
    pts = pallet_scan(faces[0]).points()
    batch = face_images(pts, faces)
    assert batch.shape == (2, 1, DEPTH_PX, ALONG_PX)
    assert np.array_equal(batch[0, 0], face_image(pts, faces[0]))
    assert face_image(np.zeros((0, 2)), faces[0]).sum() == 0
    assert build_fine("fine1")(torch.from_numpy(batch)).shape == (2, 2)


def test_weights_with_a_fine_stage_load_and_rescore(tmp_path):
    import dataclasses

    torch.manual_seed(0)
    arch = dataclasses.replace(ARCHS["fast"], fine="fine1")
    region, clf = build_networks(arch)
    fine = build_fine("fine1")
    with torch.no_grad():                     # a fine stage that says "pallet" to everything
        fine[-1].bias.copy_(torch.tensor([-20.0, 20.0]))
    path = tmp_path / "w.pt"
    wfile.save(path, {"arch": arch.to_meta()}, region.state_dict(), clf.state_dict(), fine.state_dict())
    # the behind check off: it would scale the untrained regions' faces off the pallet
    det = FrcnnDetector(FrcnnConfig(weights=str(path), score_min=0.0, behind_veto=False))
    assert det.fine is not None and "fine" in wfile.load(path)
    dets, stages = det.detect_timed(pallet_scan((1.6, 0.25, np.pi - 0.15)))
    assert set(stages) == {"bitmap", "networks", "pose", "fine"}
    assert all(d.score > 0.99 for d in dets if d.yaw is not None)
    # A file without the stage (all earlier weights) loads without one.
    wfile.save(path, {"arch": ARCHS["fast"].to_meta()}, region.state_dict(), clf.state_dict())
    assert FrcnnDetector(FrcnnConfig(weights=str(path))).fine is None


@pytest.mark.parametrize("last", [False, True])
def test_fine_train_end_to_end_keeps_the_best_or_the_last_epoch(tmp_path, pdt_dir, capsys, last):
    """`fine_train` on three PDT files: a weights file with a fine stage that the detector
    loads; the epoch is the best on the validation fold (Class1 Scan21), or with `--last`
    the final one."""
    import json

    from frcnn_scenes import pdt_subset

    from pallet_bench_frcnn.fine_train import main

    out = tmp_path / "w.pt"
    code = main(["--base", str(wfile.shipped_path("fast")), "--dataset", f"pdt:{pdt_subset(tmp_path, pdt_dir)}",
                 "--out", str(out), "--epochs", "4", "--copies", "0", *(["--last"] if last else [])])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    meta = wfile.load(out)["meta"]["fine_training"]
    log = meta["log"]
    assert len(log) == 4 and all("accuracy" in e for e in log) and meta["samples"] > 0
    # (4 epochs: here the best is epoch 2, so a --last that were ignored would show)
    best = max(range(4), key=lambda k: (log[k]["accuracy"], k)) + 1   # ties: the later epoch
    assert meta["chosen_epoch"] == printed["chosen_epoch"] == (4 if last else best)
    assert meta["epoch_rule"] == ("last" if last else "best on the validation fold")
    assert FrcnnDetector(FrcnnConfig(weights=str(out))).fine is not None


def test_fine_train_without_a_fold_file_is_refused_in_one_line(tmp_path, pdt_dir, capsys):
    from frcnn_scenes import pdt_subset

    from pallet_bench_frcnn.fine_train import main

    out = tmp_path / "w.pt"
    code = main(["--base", str(wfile.shipped_path("fast")), "--out", str(out), "--epochs", "1", "--copies", "0",
                 "--dataset", f"pdt:{pdt_subset(tmp_path, pdt_dir, files=('Class1/Scan1.txt',))}"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error")]
    assert code == 2 and len(err) == 1 and "validation fold" in err[0] and not out.exists()
