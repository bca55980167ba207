"""The README's examples are tested code, and its commands are the ones CI runs."""
from __future__ import annotations

import re
import sys
import types
from pathlib import Path

import pytest

from pallet_bench.plugins import load_registry
from pallet_bench.scan import Scan

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def test_readme_opens_with_install_run_and_test_commands():
    first = _blocks("sh")[0].splitlines()
    assert [line.split("#")[-1].strip() for line in first] == [
        "install", "run the main job on the built-in default", "test"]
    assert first[1].startswith("pallet-bench run")


def test_adding_a_detector_example_registers_and_detects(monkeypatch):
    code = next(b for b in _blocks("python") if "register_detectors" in b)
    module = types.ModuleType("my_detector")
    monkeypatch.setitem(sys.modules, "my_detector", module)  # dataclasses look the module up
    exec(compile(code, "README:my_detector", "exec"), module.__dict__)
    spec = load_registry(extra_plugins=[module]).get("mine")
    det = spec.make({"min_points": "3"})
    dets = det.detect(Scan.create([2.0, 2.0, 2.0], -0.01, 0.01))
    assert det.config.min_points == 3 and len(dets) == 1 and dets[0].x > 1.9


def test_python_api_example_runs(tmp_path, monkeypatch):
    code = next(b for b in _blocks("python") if "pb.run_job" in b)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "README:api", "exec"), namespace)
    assert namespace["result"]["detector"] == "lines"
    assert (tmp_path / "report.html").stat().st_size > 10_000


@pytest.mark.slow
def test_results_doc_python_example_runs_as_a_script(tmp_path):
    """docs/results.md's example, saved as a file and run: `run_jobs(workers=2)` spawns
    processes that import the script again, so without the `__main__` guard it died
    in multiprocessing's bootstrapping check (RuntimeError, exit 1)."""
    import subprocess

    doc = (Path(__file__).resolve().parents[1] / "docs" / "results.md").read_text()
    code = re.findall(r"## From Python\n```python\n(.*?)```", doc, flags=re.S)[0]
    (tmp_path / "example.py").write_text(code)
    done = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(done.stdout.splitlines()) == 1, done.stdout     # the spawned workers did not rerun the job
