"""A classifier of several members (`retrain --members K`): their mean probability, stored
and loaded like any weights file, trained reproducibly."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")

from frcnn_scenes import pallet_scan  # noqa: E402

from pallet_bench.errors import ConfigError  # noqa: E402
from pallet_bench_frcnn import weights as wfile  # noqa: E402
from pallet_bench_frcnn.classifier import build_classifier  # noqa: E402
from pallet_bench_frcnn.config import ARCHS, Arch, FrcnnConfig  # noqa: E402
from pallet_bench_frcnn.detector import FrcnnDetector, build_networks  # noqa: E402
from pallet_bench_frcnn.members import MeanOfMembers  # noqa: E402
from pallet_bench_frcnn.retrain import train_classifiers  # noqa: E402


def test_the_members_output_is_their_mean_probability():
    torch.manual_seed(0)
    clf = build_classifier("tiny", 32, members=3)
    assert isinstance(clf, MeanOfMembers) and len(clf.members) == 3
    x = torch.rand(4, 1, 32, 32)
    with torch.inference_mode():
        want = torch.stack([torch.softmax(m(x), 1) for m in clf.members]).mean(0)
        got = torch.softmax(clf(x), 1)
    assert torch.allclose(got, want, atol=1e-6)
    assert not torch.allclose(want, torch.softmax(clf.members[0](x), 1))   # the members differ
    assert not isinstance(build_classifier("tiny", 32), MeanOfMembers)      # one member: the plain network


def test_weights_with_members_load_and_score_as_their_mean(tmp_path):
    torch.manual_seed(1)
    arch = dataclasses.replace(ARCHS["fast"], members=2)
    region, clf = build_networks(arch)
    path = tmp_path / "w.pt"
    wfile.save(path, {"arch": arch.to_meta()}, region.state_dict(), clf.state_dict())
    det = FrcnnDetector(FrcnnConfig(weights=str(path), score_min=0.0))
    assert det.arch.members == 2 and isinstance(det.classifier, MeanOfMembers)
    scan = pallet_scan((1.6, 0.25, np.pi - 0.15))
    boxes, scores = det.regions(det.bitmap(scan.points()))
    assert boxes.shape[0] and np.all((scores >= 0) & (scores <= 1))
    # The same members' state under a one-member architecture does not fit: one error line.
    wfile.save(path, {"arch": ARCHS["fast"].to_meta()}, region.state_dict(), clf.state_dict())
    with pytest.raises(ConfigError, match="weights do not fit"):
        FrcnnDetector(FrcnnConfig(weights=str(path)))


@pytest.mark.parametrize("members", [0, -1, 1.5, "two", True, 10**6])
def test_a_bad_member_count_in_the_metadata_is_one_config_error(members):
    # True is an int to Python; a JSON `true` is not a member count (it would load as 1)
    meta = dict(ARCHS["fast"].to_meta(), members=members)
    with pytest.raises(ConfigError, match="members"):
        Arch.from_meta(meta)


def test_weights_from_before_members_load_as_one_member():
    meta = ARCHS["fast"].to_meta()
    del meta["members"]
    assert Arch.from_meta(meta).members == 1


def _crops(n: int = 1024):
    g = torch.Generator().manual_seed(3)
    ys = (torch.arange(n) % 2).long()
    xs = (torch.rand(n, 1, 32, 32, generator=g) < 0.05).half()
    xs[ys == 1, :, 12:20, 8:24] = 1.0     # a bar in the positives: learnable in a few steps
    return xs, ys


def test_member_training_is_reproducible_and_learns():
    torch.set_num_threads(1)
    xs, ys = _crops()

    def validate(clf):
        clf.eval()
        with torch.inference_mode():
            return {"accuracy": float((clf(xs.float()).argmax(1) == ys).float().mean())}

    arch = ARCHS["fast"]
    a, log_a, chosen = train_classifiers(arch, xs, ys, validate, seed=5, epochs=2, members=2, last=True)
    b, log_b, _ = train_classifiers(arch, xs, ys, validate, seed=5, epochs=2, members=2, last=True)
    assert chosen == 2 and log_a == log_b
    assert set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)
    assert any(k.startswith("members.1.") for k in a)
    assert log_a[-1]["loss"] < log_a[0]["loss"] and log_a[-1]["accuracy"] > 0.9
    # Member k of a K-member run is the classifier of seed + k: member 1 here is member 0 of seed 6.
    c, _, _ = train_classifiers(arch, xs, ys, validate, seed=6, epochs=2, members=2, last=True)
    assert all(torch.equal(a[f"members.1.{k}"], c[f"members.0.{k}"]) for k in build_classifier("tiny", 32).state_dict())


@pytest.mark.parametrize("flag", [["--members", "0"], ["--members", "1000"], ["--epochs", "0"]])
def test_retrain_refuses_no_members_or_epochs_in_one_line(flag, capsys):
    from pallet_bench_frcnn.retrain import main

    with pytest.raises(SystemExit) as exc:
        main(["--base", "w.pt", "--dataset", "sim:smoke", "--out", "o.pt", *flag])
    assert exc.value.code == 2
    assert "--members must be 1..32 and --epochs >= 1" in capsys.readouterr().err


def test_train_classifiers_refuses_no_members():
    with pytest.raises(ValueError, match="members >= 1"):
        train_classifiers(ARCHS["fast"], *_crops(8), lambda clf: {"accuracy": 0.0}, seed=0, epochs=1, members=0)


def test_retrain_no_validation_trains_on_the_fold_and_keeps_the_last_epoch(tmp_path, pdt_dir, capsys):
    """`--no-validation`: the held-out fold's file (Class1 Scan21, block 2) joins the training
    images, the final epoch is kept, and a cache mined with the fold held out is refused."""
    import json

    from frcnn_scenes import pdt_subset

    from pallet_bench_frcnn.retrain import is_validation, main

    root = pdt_subset(tmp_path, pdt_dir)
    assert is_validation(f"pdt:{root}|Class1/Scan21") and not is_validation(f"pdt:{root}|Class1/Scan1")
    base = wfile.shipped_path("fast")
    common = ["--base", str(base), "--dataset", f"pdt:{root}", "--epochs", "2", "--copies", "0", "--threads", "1"]

    def run(*extra):
        out = tmp_path / f"w{len(list(tmp_path.glob('w*.pt')))}.pt"
        code = main([*common, "--out", str(out), *extra])
        return code, out, capsys.readouterr()

    code, held_out, _ = run("--cache", str(tmp_path / "held.pt"))
    assert code == 0
    code, trained_on, io = run("--no-validation", "--cache", str(tmp_path / "all.pt"))
    assert code == 0
    assert json.loads(io.out)["validation"] == "none (trained on)"   # not the last epoch's loss
    a = wfile.load(held_out)["meta"]["classifier_retrain"]
    b = wfile.load(trained_on)["meta"]["classifier_retrain"]
    assert a["epoch_rule"] == "best on the validation fold" and "accuracy" in a["log"][0]
    assert b["epoch_rule"] == "last" and b["chosen_epoch"] == 2 and b["validation"] == "none (trained on)"
    assert "accuracy" not in b["log"][0]
    assert b["samples"] > a["samples"]          # Scan21's region images are trained on
    # Caches of the other kind are refused both ways, in one line that says which kind it is;
    # a cache from before the flag existed was mined with the fold held out.
    import torch

    old = torch.load(tmp_path / "held.pt", weights_only=True)
    del old["no_validation"]
    torch.save(old, tmp_path / "old.pt")
    for cache, extra, kind in (("held.pt", ["--no-validation"], "with"), ("old.pt", ["--no-validation"], "with"),
                               ("all.pt", [], "without")):
        code, _, io = run(*extra, "--cache", str(tmp_path / cache))
        assert code == 2
        err = [ln for ln in io.err.splitlines() if ln.startswith("error")]
        assert len(err) == 1 and f"mined {kind} a validation fold held out" in err[0] and "Traceback" not in io.err
        assert json.loads(io.out or "{}") == {}     # nothing written for the refused run
    code, _, _ = run("--cache", str(tmp_path / "old.pt"))
    assert code == 0


def test_retrain_without_a_fold_file_is_refused_in_one_line(tmp_path, pdt_dir, capsys):
    """No PDT file of the validation fold in --dataset: nothing to choose the epoch on, so
    it is refused (not a traceback) unless --no-validation."""
    from frcnn_scenes import pdt_subset

    from pallet_bench_frcnn.retrain import main

    root = pdt_subset(tmp_path, pdt_dir, files=("Class1/Scan1.txt",))
    common = ["--base", str(wfile.shipped_path("fast")), "--dataset", f"pdt:{root}", "--epochs", "1",
              "--copies", "0", "--threads", "1", "--out", str(tmp_path / "w.pt")]
    assert main(common) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error")]
    assert len(err) == 1 and "validation fold" in err[0] and "--no-validation" in err[0]
    assert not (tmp_path / "w.pt").exists()
    assert main([*common, "--no-validation"]) == 0 and (tmp_path / "w.pt").is_file()
