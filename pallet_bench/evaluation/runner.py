"""The runner: (dataset, detector, tracker settings) -> the results JSON (docs/results.md).

A comparison is a list of independent `Job`s and a merge of their results, so a sweep can
run the jobs anywhere (processes here, Ray/Dask later) without a rewrite: `run_job(job)`
is a pure, picklable top-level function of its `Job` and returns a plain dict.

The loop, per sequence: optional frame averaging, ego-motion reset, a fresh tracker; per
frame: time `detector.detect(scan)`, then ego-motion, then `tracker.step(...)`, and keep
a `FrameRecord` (truth in that frame's sensor frame). A detector that raises on a frame
is recorded (frame index and message), counted as a failure, and the run goes on.

Timing is on ONE CPU thread, so that detectors are compared on equal terms: `pallet-bench
run/compare` set the OMP/MKL/OpenBLAS thread variables to 1 before anything heavy is
imported (worker processes do the same in their initializer); around the frame loop
`threadpoolctl` (when installed) limits the BLAS/OpenMP pools already loaded to one
thread, and `torch.set_num_threads(1)` is applied when torch is imported. Times are
`time.perf_counter` wall-clock per call.

Events: `run_job(job, on_event=f)` calls ``f(kind, data)`` with kind "start"
(detector, frames, egomotion, egomotion_reason), "advance" (detector, n frames done since
the last one), "confirmed" (detector, sequence, stamp, id, x, y, yaw) and "done". The
CLI turns them into progress bars and printed lines; the library prints nothing.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .. import __version__
from ..detection import DetectorSpec, checked_detections, config_to_dict
from ..errors import ConfigError, DatasetError, PluginError, UserError
from ..scan import GroundTruth, ScanSequence, average_frames, frames_hash
from .detection import MATCH_RADIUS_M, evaluate_detection, frames_from_logs
from .records import FrameRecord, SequenceLog, std_stream
from .results import SCHEMA, label

EGOMOTIONS = ("auto", "none", "odometry", "kiss-icp")
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")

# Caps that keep a results JSON small (sim:standard well under 5 MB); each capped list
# says how long it was before.
MAX_CURVE_POINTS = 200
MAX_TIMING_FRAMES = 5000
MAX_MATCHES = 5000
MAX_FALSE_CONFIRMATION_FRAMES = 20
MAX_MISSED_FRAMES = 3
MAX_CONFIRMED_TRACKS = 300
MAX_HISTORY_POINTS = 100
MAX_UNCONFIRMED_PER_TIMELINE = 50
MAX_FAILURE_EXAMPLES = 10

EventFn = Callable[[str, dict], None]


@dataclass(frozen=True)
class Job:
    """One detector on one dataset with one tracker configuration. Plain data (picklable).

    - `settings`: detector settings (`--set`); `tracker`: TrackerConfig overrides (`--track`).
    - `egomotion`: "auto" = odometry when every sequence has odometry, else none.
    - `threshold`: score threshold for P/R/F1 and accuracy (None: the detector's
      `default_threshold`).
    - `plugins`: extra plugin modules (importable names) loaded beside the installed ones,
      e.g. a test's detectors; worker processes import them too.
    - `detections_path`: write the per-frame JSONL there.
    - `no_pallet`: sequences whose ground truth is unknown are known negatives (real scans
      known to hold no pallet, e.g. a bag of an office): every confirmation there is false.
    - `label`: the job's name in events, tables and the results (`label`), where one detector
      runs with several settings (`compare --detectors frcnn,frcnn:config=paper`); default
      the detector's name.
    """

    detector: str
    dataset: str
    seed: int = 0
    settings: dict = field(default_factory=dict)
    tracker: dict = field(default_factory=dict)
    egomotion: str = "auto"
    average_frames: int = 1
    threshold: float | None = None
    match_radius: float = MATCH_RADIUS_M
    plugins: tuple[str, ...] = ()
    detections_path: str | None = None
    command: str = ""
    no_pallet: bool = False
    label: str = ""

    @property
    def name(self) -> str:
        return self.label or self.detector


# -- configuration ---------------------------------------------------------------------

def make_tracker_config(overrides: dict):
    """TrackerConfig with `--track`-style overrides (strings converted to field types)."""
    from ..detection import make_config
    from ..tracking import TrackerConfig

    try:
        return make_config(TrackerConfig, overrides)
    except ConfigError as exc:
        msg = str(exc).replace("--set ", "--track ").replace("unknown setting", "unknown tracker setting")
        raise ConfigError(msg) from None


def registry_for(plugins: tuple[str, ...] = ()):
    """The process registry, or a fresh one with `plugins` (module names) loaded as well."""
    from ..plugins import load_registry, registry

    if not plugins:
        return registry()
    mods = []
    for name in plugins:
        try:
            mods.append(importlib.import_module(name))
        except (ImportError, ValueError, TypeError) as exc:   # ValueError: '' or '.x' (a relative name)
            raise ConfigError(f"plugin module '{name}' cannot be imported: {exc}") from None
    reg = load_registry(extra_plugins=mods)
    asked = {m.__name__ for m in mods}
    for f in reg.failures:   # a module the user named that adds no detector is a mistake worth a word
        if f.plugin in asked:
            raise ConfigError(f"--plugin {f.plugin}: {f.error}")
    return reg


def check_options(job: Job) -> None:
    """Fail fast on the options that need no detector: K, the egomotion name, the tracker
    settings."""
    if isinstance(job.average_frames, bool) or not isinstance(job.average_frames, int) or job.average_frames < 1:
        raise ConfigError(f"--average-frames {job.average_frames}: expected an integer >= 1")
    if job.egomotion not in EGOMOTIONS:
        raise ConfigError(f"--egomotion {job.egomotion}: expected one of {', '.join(EGOMOTIONS)}")
    if job.egomotion != "auto":  # a missing extra (kiss-icp) shows now, not after loading the data
        from ..egomotion import make_egomotion
        make_egomotion(job.egomotion)
    make_tracker_config(job.tracker)


def check_job(job: Job, spec: DetectorSpec | None = None) -> DetectorSpec:
    """`check_options`, plus the detector name and settings. Returns the detector's spec."""
    from ..detection import make_config

    check_options(job)
    spec = spec or registry_for(job.plugins).get(job.detector)
    make_config(spec.config_class, job.settings)
    return spec


# -- one thread ------------------------------------------------------------------------

def single_thread_env() -> None:
    """Set the thread-count variables to 1; call before torch/BLAS-heavy imports."""
    for var in THREAD_VARS:
        os.environ[var] = "1"


@contextlib.contextmanager
def one_thread():
    """Limit the loaded BLAS/OpenMP pools and torch to one thread; restored after."""
    with contextlib.ExitStack() as stack:
        try:
            from threadpoolctl import threadpool_limits
            stack.enter_context(threadpool_limits(limits=1))
        except ImportError:  # the environment variables still apply
            pass
        torch = sys.modules.get("torch")
        if torch is not None:
            before = torch.get_num_threads()
            torch.set_num_threads(1)
            stack.callback(torch.set_num_threads, before)
        yield


# -- the loop --------------------------------------------------------------------------

def frame_truth(seq: ScanSequence, t: int):
    """(truth (K, 3) | None, truth_ids (K,) | None, has_pallet) of frame t: visible
    faces in that frame's sensor frame; has_pallet True when one is visible, False for
    a known negative (or a frame where no pallet is visible), None when unknown (also
    for count-only truth with pallets, e.g. the PDT trajectories)."""
    gt = seq.truth
    truth = gt.in_sensor_frame(t)
    if truth is None:
        return None, None, (False if gt.pallet_count == 0 else None)
    ids = np.nonzero(gt.visible[t])[0] if gt.visible is not None else np.arange(gt.pallets.shape[0])
    return truth, ids, bool(truth.shape[0] > 0)


def jsonl_line(name: str, rec: FrameRecord) -> str:
    """One line of the `--detections` JSONL (docs/interfaces.md)."""
    return json.dumps({"sequence": name, "frame": rec.index, "stamp": round(rec.stamp, 6),
                       "detections": [d.to_json() for d in rec.detections],
                       "tracks": [{k: v for k, v in t.to_json().items() if k != "confidence"}
                                  for t in rec.tracks]}, allow_nan=False)


def resolve_egomotion(name: str, sequences: list[ScanSequence]) -> tuple[str, str, list[str]]:
    """(ego-motion to run, why, names of sequences tracked in the sensor frame instead).

    `odometry` asked for on a dataset where some sequences have none (e.g. a bag without
    /odom among bags with it) tracks those in the sensor frame, says so and lists them in
    the results, rather than refusing the whole benchmark."""
    if name == "odometry":
        lacking = [s for s in sequences if not s.has_odometry]
        if lacking:
            # name the frames: odometry that starts late or stops early is not "no odometry"
            first = lacking[0]
            have = sum(sc.odom is not None for sc in first.scans)
            example = first.name if not have else f"{first.name}, odometry in {have} of {len(first)} frames"
            why = (f"as asked; {len(lacking)} of {len(sequences)} sequence(s) lack odometry in some or all "
                   f"frames and are tracked in the sensor frame (none), e.g. {example}")
            return name, why, [s.name for s in lacking]
    if name != "auto":
        return name, "as asked", []
    if sequences and all(s.has_odometry for s in sequences):
        return "odometry", "every sequence has odometry", []
    return "none", "not every sequence has odometry", []


def _data_seed(job: Job) -> int:
    """The seed the job's frames came from (a `sim:SUITE#seed=N` spec names its own)."""
    from ..sources import dataset_seed

    return dataset_seed(job.dataset, job.seed)


_LOADED: dict[tuple, tuple[list[ScanSequence], str]] = {}
_KEEP_LOADED = False   # True only inside `run_jobs`: files may change between two runs


def load_sequences(dataset: str, seed: int = 0, k: int = 1) -> tuple[list[ScanSequence], str]:
    """Every sequence of a finite dataset (frame-averaged by k) and their frames_hash.
    Within one sequential `run_jobs` the dataset is loaded (or simulated) once for all
    its jobs; each job still gets the very frames a fresh load gives."""
    from ..sources import open_dataset

    key = (dataset, seed, k)
    if _KEEP_LOADED and key in _LOADED:
        return _LOADED[key]
    _LOADED.clear()
    source = open_dataset(dataset, seed=seed)
    if not source.finite:
        raise DatasetError(f"{dataset}: a live source; use `pallet-bench live` for it")
    raw = list(source.sequences())
    sequences = [average_frames(s, k) for s in raw]
    if not any(len(s) for s in sequences):
        longest = max((len(s) for s in raw), default=0)
        if k > 1 and longest:
            raise DatasetError(f"{dataset}: --average-frames {k} leaves no frame "
                               f"(the longest sequence has {longest})")
        raise DatasetError(f"{dataset}: no frames to run on")
    loaded = (sequences, frames_hash(sequences))
    if _KEEP_LOADED:
        _LOADED[key] = loaded
    return loaded


class _Progress:
    """Batches "advance" events (one every 0.2 s at most)."""

    def __init__(self, emit: EventFn, detector: str):
        self.emit, self.detector = emit, detector
        self.last, self.pending = time.monotonic(), 0

    def step(self) -> None:
        self.pending += 1
        if time.monotonic() - self.last > 0.2:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            self.emit("advance", {"detector": self.detector, "n": self.pending})
        self.last, self.pending = time.monotonic(), 0


class _FrameLines:
    """The `--detections` JSONL, line-buffered straight to its final name (a crash keeps
    every finished frame). A write that fails (a full disk, a device that takes no more)
    is a one-line error naming the file, not an internal error."""

    def __init__(self, path: str):
        self.path, self.std, self.failed = path, std_stream(path), False
        try:
            self.fh = self.std or open(path, "w", buffering=1)
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc.strerror}") from None

    def write(self, line: str) -> None:
        try:
            self.fh.write(line)
        except BrokenPipeError:   # a reader that stopped: the CLI's policy, as for any output
            raise
        except OSError as exc:
            self.failed = True
            raise UserError(f"{self.path}: cannot write: {exc.strerror}") from None

    def close(self) -> None:
        if self.fh is self.std:
            return
        try:
            self.fh.close()
        except OSError as exc:
            if not self.failed:   # else the failed write already said so; its line is still buffered
                raise UserError(f"{self.path}: cannot write: {exc.strerror}") from None


def _run_sequence(seq: ScanSequence, detector, tracker, ego, name: str, emit: EventFn, progress: _Progress,
                  out, failures: list, ego_ms: list) -> SequenceLog:
    """One sequence through detector, ego-motion and tracker; returns its log."""
    ego.reset(seq.name)
    log = SequenceLog(seq.name, seq.truth, meta=dict(seq.meta))
    for i, scan in enumerate(seq.scans):
        error = None
        t0 = time.perf_counter()
        try:
            dets = checked_detections(detector.detect(scan))
        except Exception as exc:  # one bad frame must not end a benchmark
            dets = []
            error = f"frame {i}: {type(exc).__name__}: {exc}".splitlines()[0]
        t1 = time.perf_counter()
        pose = ego.update(scan)
        t2 = time.perf_counter()
        tracks = tracker.step(dets, scan.stamp, sensor_pose=pose)
        t3 = time.perf_counter()
        truth, ids, has_pallet = frame_truth(seq, i)
        rec = FrameRecord(i, float(scan.stamp), truth, ids, has_pallet, dets, [t.snapshot() for t in tracks],
                          float("nan") if error else (t1 - t0) * 1e3, (t3 - t2) * 1e3, error)
        log.frames.append(rec)
        ego_ms.append((t2 - t1) * 1e3)
        if error:
            failures.append({"sequence": seq.name, "frame": i, "error": error})
        if out is not None:
            out.write(jsonl_line(seq.name, rec) + "\n")
        for t in tracker.newly_confirmed:
            emit("confirmed", {"detector": name, "sequence": seq.name, "stamp": float(scan.stamp),
                               "id": t.id, "x": t.x, "y": t.y, "yaw": t.yaw})
        progress.step()
    # every track's final state (rejected / expired / alive) for the tracking metrics
    log.meta["tracks"] = [t.to_json() for t in tracker.all_tracks()]
    return log


def run_job(job: Job, *, spec: DetectorSpec | None = None, detector=None,
            on_event: EventFn | None = None) -> dict:
    """Run one job and return its results dict (docs/results.md).

    `spec` (a DetectorSpec, e.g. defined in a notebook) bypasses the registry, and
    `detector` (already built from `spec`) skips building; otherwise the detector is
    looked up by `job.detector` in the registry (plus `job.plugins`)."""
    from ..egomotion import make_egomotion
    from ..tracking import Tracker

    emit = on_event or (lambda kind, data: None)
    spec = check_job(job, spec)
    tracker_config = make_tracker_config(job.tracker)
    if detector is None:
        detector = spec.make(job.settings)
    threshold = spec.default_threshold if job.threshold is None else float(job.threshold)
    sequences, fed_hash = load_sequences(job.dataset, job.seed, job.average_frames)
    if job.no_pallet:  # new sequence objects: the loaded ones may be shared with other jobs
        sequences = [s if s.truth.count is not None else dataclasses.replace(s, truth=GroundTruth.no_pallet())
                     for s in sequences]
    ego_name, ego_reason, no_odometry = resolve_egomotion(job.egomotion, sequences)
    ego, sensor_frame_ego = make_egomotion(ego_name), make_egomotion("none")
    emit("start", {"detector": job.name, "frames": sum(len(s) for s in sequences),
                   "egomotion": ego_name, "egomotion_reason": ego_reason})

    logs, trackers, failures, ego_ms = [], {}, [], []
    progress = _Progress(emit, job.name)
    out = _FrameLines(job.detections_path) if job.detections_path else None
    try:
        with one_thread():
            for seq in sequences:
                tracker = Tracker(tracker_config)
                seq_ego = sensor_frame_ego if seq.name in no_odometry else ego
                logs.append(_run_sequence(seq, detector, tracker, seq_ego, job.name, emit, progress, out,
                                          failures, ego_ms))
                trackers[seq.name] = tracker
        progress.flush()
    finally:
        if out is not None:
            out.close()

    if frames_hash(sequences) != fed_hash:
        _LOADED.clear()
        raise PluginError(f"{job.detector}: the detector modified the scans it was given (frames_hash changed)")
    results = build_results(job, spec, detector, threshold, tracker_config, ego_name, sequences,
                            logs, trackers, failures, ego_ms)
    results["config"]["egomotion_reason"] = ego_reason
    results["config"]["sensor_frame_sequences"] = no_odometry[:MAX_FAILURE_EXAMPLES * 10]
    emit("done", {"detector": job.name})
    return results


# -- results ---------------------------------------------------------------------------

def _r(v, nd=5):
    return None if v is None or not np.isfinite(v) else round(float(v), nd)


def _median(a: np.ndarray) -> float | None:
    return None if a.size == 0 else float(np.median(a))


def _every(items: list, cap: int) -> list:
    """At most `cap` items, evenly spaced, deterministic."""
    if len(items) <= cap:
        return list(items)
    return [items[i] for i in np.unique(np.linspace(0, len(items) - 1, cap).round().astype(int))]


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def versions() -> dict:
    torch = sys.modules.get("torch")
    return {"pallet-bench": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "torch": getattr(torch, "__version__", None) if torch else None,
            "platform": platform.platform(), "cpu": _cpu_name(), "cpu_count": os.cpu_count()}


def _weights(detector) -> dict | None:
    sha = getattr(detector, "weights_sha256", None)
    path = getattr(detector, "weights_path", None)
    if sha is None and path:
        try:
            h = hashlib.sha256()
            with open(path, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
            sha = h.hexdigest()
        except OSError:
            sha = None
    if sha is None and path is None:
        return None
    return {"path": None if path is None else str(path), "sha256": sha}


def _timing(logs: list[SequenceLog], ego_ms: list[float]) -> tuple[dict, np.ndarray, np.ndarray]:
    frames = [f for log in logs for f in log.frames]
    det = np.array([f.detector_ms for f in frames], np.float64)
    trk = np.array([f.tracker_ms for f in frames], np.float64)
    ego = np.array(ego_ms, np.float64)
    ok = np.isfinite(det)   # frames the detector failed on are not timed
    total = det[ok] + ego[ok] + trk[ok]
    tot = _median(total)
    return ({"detector_ms_median": _r(_median(det[ok]), 4), "tracker_ms_median": _r(_median(trk), 4),
             "egomotion_ms_median": _r(_median(ego), 4), "total_ms_median": _r(tot, 4),
             "hz": _r(1000.0 / tot, 3) if tot else None,
             "detector_ms_p95": _r(float(np.percentile(det[ok], 95)), 4) if ok.any() else None,
             "frames_timed": int(ok.sum()), "threads": 1}, det, trk)


def _frame_json(seq: ScanSequence, rec: FrameRecord, why: str) -> dict:
    scan = seq.scans[rec.index]
    ranges = np.round(scan.ranges.astype(np.float64), 3)
    return {"sequence": seq.name, "frame": rec.index, "why": why, "stamp": _r(rec.stamp, 6),
            "angle_min": scan.angle_min, "angle_increment": scan.angle_increment,
            "ranges": [None if not np.isfinite(v) else float(v) for v in ranges],
            "truth": None if rec.truth is None else [[_r(v) for v in row] for row in rec.truth],
            "detections": [d.to_json() for d in rec.detections],
            "tracks": [t.to_json() for t in rec.tracks]}


def _frame_at(log: SequenceLog, stamp) -> FrameRecord | None:
    if stamp is None or not log.frames:
        return None
    stamps = np.array([f.stamp for f in log.frames])
    return log.frames[int(np.argmin(np.abs(stamps - float(stamp))))]


def _details(ev, trk, seqs: dict, logs: dict, trackers: dict, det_ms, trk_ms) -> dict:
    stride = max(1, math.ceil(len(trk_ms) / MAX_TIMING_FRAMES))
    timing = {"detector": [_r(v, 3) for v in det_ms[::stride]],
              "tracker": [_r(v, 3) for v in trk_ms[::stride]], "stride": stride}
    by_seq: dict[str, list] = {}
    for t in trk.tracks:
        by_seq.setdefault(t["sequence"], []).append(t)
    timelines, confirmed = [], []
    for name, log in logs.items():
        t0 = log.frames[0].stamp if log.frames else 0.0
        rel = lambda s: None if s is None else _r(float(s) - t0, 4)  # noqa: E731
        tracks = by_seq.get(name, [])
        conf = [t for t in tracks if t.get("confirmed_at") is not None]
        rest = sorted((t for t in tracks if t.get("confirmed_at") is None),
                      key=lambda t: (-(t["last_stamp"] - t["first_stamp"]), t["id"]))
        shown = sorted(conf + rest[:MAX_UNCONFIRMED_PER_TIMELINE], key=lambda t: t["id"])
        timelines.append({"sequence": name, "frames": len(log.frames),
                          "duration_s": _r(log.frames[-1].stamp - t0, 4) if log.frames else 0.0,
                          "tracks_total": len(tracks),
                          "tracks": [{"id": t["id"], "start": rel(t["first_stamp"]), "end": rel(t["last_stamp"]),
                                      "confirmed_at": rel(t.get("confirmed_at")),
                                      "final_state": t["final_state"], "true": t.get("true"),
                                      "other_face": bool(t.get("other_face"))} for t in shown]})
        hist = {tr.id: tr.history for tr in trackers[name].all_tracks()} if name in trackers else {}
        for t in conf:
            confirmed.append({"sequence": name, "id": t["id"], "true": t.get("true"),
                              "other_face": bool(t.get("other_face")), "confirmed_at": _r(t["confirmed_at"], 6),
                              "history": [[_r(s, 4), _r(x, 4), _r(y, 4), None if yaw is None else _r(yaw, 4)]
                                          for s, x, y, yaw in _every(hist.get(t["id"], []), MAX_HISTORY_POINTS)]})
    # a handful of frames for the report, each frame once (the first reason wins)
    picked: dict[tuple, str] = {}
    ranked = sorted(ev.matches, key=lambda m: (-m["position_error_m"], m["sequence"], m["frame"]))
    for m in ranked[:3]:
        picked.setdefault((m["sequence"], m["frame"]), "worst")
    for m in ranked[::-1][:3]:
        picked.setdefault((m["sequence"], m["frame"]), "best")
    false_conf = [t for t in trk.tracks if t.get("confirmed_at") is not None and t.get("true") is False]
    for t in false_conf[:MAX_FALSE_CONFIRMATION_FRAMES]:
        rec = _frame_at(logs[t["sequence"]], t["confirmed_at"]) if t["sequence"] in logs else None
        if rec is not None:
            picked.setdefault((t["sequence"], rec.index), "false_confirmation")
    for f in _every([f for f in ev.per_frame if f["fn"] > 0], MAX_MISSED_FRAMES):
        picked.setdefault((f["sequence"], f["frame"]), "missed")
    frames = [_frame_json(seqs[s], logs[s].frames[i], why) for (s, i), why in picked.items()]
    return {"pr_curve": ev.pr_curve_json(MAX_CURVE_POINTS),
            "matches": _every(ev.matches, MAX_MATCHES), "matches_total": len(ev.matches),
            "timing_ms": timing, "timelines": timelines, "frames": frames,
            "confirmed_tracks": _every(confirmed, MAX_CONFIRMED_TRACKS),
            "confirmed_tracks_total": len(confirmed)}


def build_results(job: Job, spec: DetectorSpec, detector, threshold: float, tracker_config,
                  ego_name: str, sequences: list[ScanSequence], logs: list[SequenceLog],
                  trackers: dict, failures: list[dict], ego_ms: list[float]) -> dict:
    """The results dict of one run from its logs (every metric computed here)."""
    from .tracking import evaluate_tracking

    ev = evaluate_detection(frames_from_logs(logs), threshold, job.match_radius)
    trk = evaluate_tracking(logs, match_radius=job.match_radius)
    timing, det_ms, trk_ms = _timing(logs, ego_ms)
    fails: dict[str, int] = {}
    for f in failures:
        fails[f["sequence"]] = fails.get(f["sequence"], 0) + 1
    trk_seq = {s.get("name", s.get("sequence")): s for s in trk.per_sequence}
    per_seq = []
    for log in logs:
        row = {"name": log.name, "frames": len(log.frames)}
        row.update({k: v for k, v in trk_seq.get(log.name, {}).items() if k not in ("name", "sequence", "frames")})
        d = ev.per_sequence.get(log.name)
        row.update({k: (d[k] if d else None) for k in ("tp", "fp", "fn")})
        row["failures"] = fails.get(log.name, 0)
        per_seq.append(row)
    return jsonable({
        "schema": SCHEMA,
        "detector": job.detector,
        "label": job.name,
        "dataset": job.dataset,
        "sequences": len(sequences),
        "frames": int(sum(len(s) for s in sequences)),
        "frames_hash": frames_hash(sequences),
        "detection": ev.detection,
        "classification": ev.classification,
        "localisation": ev.localisation,
        "tracking": trk.summary,
        "timing": timing,
        "per_sequence": per_seq,
        "failures": len(failures),
        "failure_examples": failures[:MAX_FAILURE_EXAMPLES],
        "config": {"detector": config_to_dict(getattr(detector, "config", None)),
                   "detector_kind": spec.kind, "score_threshold": threshold,
                   "tracker": dataclasses.asdict(tracker_config), "egomotion": ego_name,
                   "average_frames": job.average_frames, "seed": _data_seed(job),
                   "dataset": job.dataset,
                   "match_radius_m": job.match_radius, "no_pallet": job.no_pallet},
        "versions": dict(versions(), detector=spec.version, distribution=spec.distribution),
        "command": job.command,
        "weights": _weights(detector),
        "details": _details(ev, trk, {s.name: s for s in sequences}, {log.name: log for log in logs},
                            trackers, det_ms, trk_ms),
    })


def jsonable(obj, path: str = ""):
    """Plain JSON types only: numpy scalars and arrays become numbers and lists, tuples
    lists; a non-finite float becomes null, except under "config", where it is the string
    "inf" / "-inf" / "nan" (a setting of infinity is meaningful)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v, f"{path}.{k}" if path else str(k)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, path) for v in obj]
    if isinstance(obj, np.ndarray):
        return [jsonable(v, path) for v in obj.tolist()]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if math.isfinite(v):
            return v
        return str(v) if path.startswith("config") else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)   # e.g. a Path or an enum in a detector's settings


# -- several jobs ----------------------------------------------------------------------

def check_same_frames(results: list[dict]) -> None:
    """Every result was fed the very same frames (equal frames_hash), or DatasetError."""
    hashes = {label(r): r["frames_hash"] for r in results}
    if len(set(hashes.values())) > 1:
        raise DatasetError("the detectors were not fed the same frames (frames_hash "
                           + ", ".join(f"{k}={v}" for k, v in hashes.items()) + "): the source is not deterministic")


def _init_worker() -> None:
    single_thread_env()


def _run_in_worker(job: Job, queue) -> dict:
    """Worker side of `run_jobs`: events go through `queue`; a user error comes back as
    data (some error classes cannot be unpickled)."""
    put = (lambda kind, data: queue.put((kind, data))) if queue is not None else None
    try:
        return run_job(job, on_event=put)
    except UserError as exc:
        return {"__error__": str(exc), "__kind__": type(exc).__name__}


def _raise_if_error(result: dict) -> dict:
    if "__error__" in result:
        from .. import errors

        cls = getattr(errors, result["__kind__"], UserError)
        try:
            exc = cls(result["__error__"])
        except TypeError:  # an error class with another signature
            exc = UserError(result["__error__"])
        raise exc
    return result


def run_jobs(jobs: list[Job], workers: int = 1, on_event: EventFn | None = None,
             built: dict | None = None) -> list[dict]:
    """Run jobs sequentially, or in `workers` spawned processes; results in job order.
    `built` (job name -> built detector) spares sequential jobs a second build."""
    global _KEEP_LOADED
    if workers <= 1 or len(jobs) <= 1:
        _KEEP_LOADED = True
        try:
            return [run_job(j, detector=(built or {}).get(j.name), on_event=on_event) for j in jobs]
        finally:
            _KEEP_LOADED = False
            _LOADED.clear()
    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager, ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                                       initializer=_init_worker) as pool:
        q = manager.Queue() if on_event else None
        futures = [pool.submit(_run_in_worker, j, q) for j in jobs]
        pending = set(futures)

        def drain():
            while q is not None:
                try:
                    kind, data = q.get_nowait()
                except queue_mod.Empty:
                    return
                on_event(kind, data)

        while pending:
            _, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
            drain()
        drain()
        return [_raise_if_error(f.result()) for f in futures]
