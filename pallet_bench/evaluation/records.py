"""What a run records per frame: the contract between the runner (which fills it), the
detection and tracking metrics (which read it), the `--detections` JSONL and the report.
All poses are in the sensor frame of that frame."""
from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from ..detection import Detection
from ..errors import DatasetError, UserError
from ..scan import GroundTruth


def std_stream(path):
    """sys.stdout / sys.stderr for their /dev and /proc names, else None: an output (the
    `--detections` JSONL, the results JSON) given as one of them is written through
    Python's own stream. Writing them through a second descriptor would race Python's
    buffer (and, redirected to a file, overwrite at its own offset)."""
    import os
    import sys

    return {"/dev/stdout": sys.stdout, "/proc/self/fd/1": sys.stdout,
            "/dev/stderr": sys.stderr, "/proc/self/fd/2": sys.stderr}.get(os.fspath(path))


@dataclass(frozen=True)
class TrackSnapshot:
    id: int
    state: str                 # "candidate" | "confirmed"
    x: float
    y: float
    yaw: float | None
    confidence: float = 0.0

    def to_json(self) -> dict:
        return {"id": int(self.id), "state": self.state, "x": round(float(self.x), 5),
                "y": round(float(self.y), 5), "yaw": None if self.yaw is None else round(float(self.yaw), 5),
                "confidence": round(float(self.confidence), 4)}


@dataclass
class FrameRecord:
    index: int
    stamp: float
    truth: np.ndarray | None         # (K, 3) visible ground-truth faces; None = poses unknown
    truth_ids: np.ndarray | None     # (K,) their indices in the sequence's GroundTruth.pallets
    has_pallet: bool | None          # a pallet is visible in this frame (None = unknown)
    detections: list[Detection] = field(default_factory=list)
    tracks: list[TrackSnapshot] = field(default_factory=list)
    detector_ms: float = float("nan")
    tracker_ms: float = float("nan")
    error: str | None = None         # the detector raised on this frame (counted as a failure)


@dataclass
class SequenceLog:
    name: str
    truth: GroundTruth
    frames: list[FrameRecord] = field(default_factory=list)
    meta: dict = field(default_factory=dict)


def read_detections(path: str) -> dict[str, list[list[Detection]]]:
    """Per sequence, per frame (in frame order), the detections of a `--detections` JSONL
    (what `runner.jsonl_line` writes), read back for the benchmark tools."""
    out: dict[str, dict[int, list[Detection]]] = {}
    try:
        fh = open(path, encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror}") from None
    with fh:
        try:
            for n, line in enumerate(fh, 1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                    dets = [Detection(float(d["score"]), float(d["x"]), float(d["y"]),
                                      None if d.get("yaw") is None else float(d["yaw"]))
                            for d in rec["detections"]]
                    out.setdefault(str(rec["sequence"]), {})[int(rec["frame"])] = dets
                except (ValueError, KeyError, TypeError) as exc:
                    raise DatasetError(f"{path}: line {n}: not a --detections record ({type(exc).__name__}: {exc})") from None
        except UnicodeDecodeError:   # raised by the reading itself (a binary file), not by a record
            raise DatasetError(f"{path}: not UTF-8 text, so not a --detections JSONL") from None
    frames = {}
    for name, by_index in out.items():
        if sorted(by_index) != list(range(len(by_index))):
            raise DatasetError(f"{path}: sequence {name}: frames are not 0..{len(by_index) - 1}")
        frames[name] = [by_index[i] for i in range(len(by_index))]
    return frames
