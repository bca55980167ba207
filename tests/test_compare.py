"""`compare` and `run_jobs`: the same frames through every detector, sequential or parallel."""
from __future__ import annotations

import json

import pytest

from pallet_bench.evaluation.runner import Job, check_same_frames, run_jobs
from pallet_bench.errors import DatasetError
from test_runner import PLUGIN, make_dataset

FIGURES = ("frames", "frames_hash", "detection", "classification", "localisation", "tracking", "per_sequence",
           "failures", "failure_examples")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("cmp") / "data")


def jobs(dataset, names=("blob", "decoy")):
    return [Job(detector=n, dataset=dataset, plugins=(PLUGIN,)) for n in names]


def test_compare_gives_a_list_with_the_same_frames(cli, dataset, tmp_path):
    out = tmp_path / "cmp.json"
    code, stdout, stderr = cli("compare", "--plugin", PLUGIN, "--detectors", "blob,decoy,flaky",
                               "--dataset", dataset, "--json", out, "--quiet")
    assert code == 0, stderr
    results = json.loads(out.read_text())
    assert isinstance(results, list) and [r["detector"] for r in results] == ["blob", "decoy", "flaky"]
    assert len({r["frames_hash"] for r in results}) == 1 and len({r["frames"] for r in results}) == 1
    assert len({json.dumps(r["config"]["tracker"], sort_keys=True) for r in results}) == 1
    flaky = results[2]
    assert flaky["failures"] == 1 and flaky["failure_examples"][0]["frame"] == 3
    assert results[0]["failures"] == 0 and results[0]["detection"]["tp"] == 12
    assert "frame 3" in stderr and "blob" in stdout and "decoy" in stdout


def test_one_detector_with_several_settings_side_by_side(cli, dataset, tmp_path):
    """`NAME:KEY=VALUE` runs a detector with those settings beside its defaults (e.g. the
    frcnn configurations, `frcnn,frcnn:config=paper`); each result says which it was."""
    out = tmp_path / "two.json"
    code, stdout, stderr = cli("compare", "--plugin", PLUGIN, "--detectors", "blob,blob:score=0.3:decoy=true",
                               "--dataset", dataset, "--json", out, "--quiet")
    assert code == 0, stderr
    a, b = json.loads(out.read_text())
    assert (a["detector"], a["label"]) == ("blob", "blob")
    assert (b["detector"], b["label"]) == ("blob", "blob:score=0.3:decoy=true")
    assert b["config"]["detector"]["score"] == 0.3 and b["config"]["detector"]["decoy"] is True
    assert a["frames_hash"] == b["frames_hash"] and a["detection"]["tp"] == 12
    assert "blob:score=0.3:decoy=true" in stdout
    for bad, why in (("blob:score", "expected NAME:KEY=VALUE"), ("blob:nosuch=1", "entry 'blob:nosuch=1'"),
                     ("blob:score=x", "entry 'blob:score=x'")):
        code, _, stderr = cli("compare", "--plugin", PLUGIN, "--detectors", f"blob,{bad}", "--dataset", dataset,
                              "--json", tmp_path / "bad.json", "--quiet")
        assert code == 2 and why in stderr and "Traceback" not in stderr


@pytest.mark.slow  # spawns processes / writes the HTML report: ~10-20 s on a busy machine
def test_parallel_jobs_give_the_same_numbers_as_sequential(dataset):
    seq = run_jobs(jobs(dataset), workers=1)
    events = []
    par = run_jobs(jobs(dataset), workers=2, on_event=lambda k, d: events.append((k, d.get("detector"))))
    for a, b in zip(seq, par):
        assert {k: a[k] for k in FIGURES} == {k: b[k] for k in FIGURES}
        assert a["details"]["pr_curve"] == b["details"]["pr_curve"]
    assert {("start", "blob"), ("start", "decoy"), ("done", "blob"), ("done", "decoy")} <= set(events)
    check_same_frames(par)


def test_different_frames_are_refused():
    with pytest.raises(DatasetError, match="not fed the same frames"):
        check_same_frames([{"detector": "a", "frames_hash": "1"}, {"detector": "b", "frames_hash": "2"}])


def test_unknown_detector_in_the_list_exits_2_before_any_work(cli, dataset, tmp_path):
    code, stdout, stderr = cli("compare", "--plugin", PLUGIN, "--detectors", "blob,nosuch", "--dataset", dataset,
                               "--json", tmp_path / "x.json", "--quiet")
    assert code == 2 and len(stderr.strip().splitlines()) == 1 and "unknown detector 'nosuch'" in stderr
    assert stdout == "" and not (tmp_path / "x.json").exists()


def test_bad_jobs_count(cli, dataset, tmp_path):
    code, _, stderr = cli("compare", "--plugin", PLUGIN, "--detectors", "blob", "--dataset", dataset,
                          "--jobs", "0", "--json", tmp_path / "x.json")
    assert code == 2 and "--jobs 0" in stderr


def test_default_detectors_skip_the_ones_that_cannot_be_built(cli, dataset, tmp_path, monkeypatch):
    import pallet_bench.evaluation.runner as runner
    from pallet_bench.detection import DetectorSpec
    from pallet_bench.errors import MissingExtraError
    from test_runner import BlobConfig

    def needs_extra(config):
        raise MissingExtraError("nosuchmodule", "nosuchextra", "the 'heavy' test detector")

    reg = runner.registry_for((PLUGIN,))
    reg.specs = {"blob": reg.specs["blob"], "heavy": DetectorSpec("heavy", "learned", BlobConfig, needs_extra)}
    monkeypatch.setattr(runner, "registry_for", lambda plugins=(): reg)
    out = tmp_path / "cmp.json"
    code, stdout, stderr = cli("compare", "--dataset", dataset, "--json", out, "--quiet")
    assert code == 0, stderr
    assert "skipping heavy" in stderr and "nosuchextra" in stderr
    assert [r["detector"] for r in json.loads(out.read_text())] == ["blob"]
    code, _, stderr = cli("compare", "--detectors", "blob,heavy", "--dataset", dataset, "--json", out, "--quiet")
    assert code == 2 and "nosuchextra" in stderr and len(stderr.strip().splitlines()) == 1
