"""The live pipeline: scans -> detector -> [ego-motion] -> tracker -> confirmed pallets,
at the sensor's rate.

A detector that raises on a scan does not end the loop: the scan is skipped and counted
(`detector_errors`), and the caller hears of it through `on_error`.

A reader thread takes scans from the source as they come and leaves only the newest in
a one-slot mailbox; the main thread runs the detector and the tracker on whatever is
newest. When the detector is slower than the sensor, older scans are dropped (counted),
so the output never lags behind the sensor. On a finite source (`.npz`, a bag, a
capture) the pipeline runs as fast as it can without dropping anything, or, with
`realtime=True`, paced at the scans' stamps with the same dropping as live (a gap of more
than `MAX_REPLAY_GAP` = 5 s between stamps, a paused recording, is not waited out).

Latency is measured from the host time the telegram's last byte was read (S3000
sources give it; for others, the time the reader thread received the scan) to the end
of the tracker step for that scan.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from .detection import Detector, checked_detections
from .scan import Scan
from .sources.base import Source


@dataclass
class LiveStats:
    frames: int = 0                # scans that arrived from the source
    processed: int = 0             # scans the detector and tracker ran on
    dropped: int = 0               # scans skipped because a newer one was waiting
    confirmed: int = 0             # pallets confirmed
    detector_errors: int = 0       # scans on which the detector raised (skipped, counted)
    latencies: deque = field(default_factory=lambda: deque(maxlen=100_000))   # seconds
    detector_s: deque = field(default_factory=lambda: deque(maxlen=100_000))

    def summary(self) -> dict:
        lat = np.array(self.latencies) * 1e3
        det = np.array(self.detector_s) * 1e3
        q = lambda a, p: None if a.size == 0 else round(float(np.percentile(a, p)), 3)  # noqa: E731
        return {"frames": self.frames, "processed": self.processed, "dropped": self.dropped,
                "confirmed": self.confirmed, "detector_errors": self.detector_errors,
                "latency_ms": {"median": q(lat, 50), "p95": q(lat, 95), "max": q(lat, 100)},
                "detector_ms_median": q(det, 50)}


@dataclass(frozen=True)
class Confirmation:
    sequence: str
    stamp: float
    id: int
    x: float
    y: float
    yaw: float | None              # radians, sensor frame

    def line(self) -> str:
        yaw = "none" if self.yaw is None else f"{np.degrees(self.yaw):.1f}"
        return f"t={self.stamp:.3f} id={self.id} x={self.x:.3f} y={self.y:.3f} yaw_deg={yaw}"


MAX_REPLAY_GAP = 5.0   # s: a longer gap between stamps is skipped when replaying in real time


class _Mailbox:
    """One slot. `put` either replaces a waiting item (drop=True, counted) or waits for
    the consumer to take it (drop=False)."""

    def __init__(self, drop: bool):
        self.drop = drop
        self._item = None
        self._closed = False
        self._cv = threading.Condition()
        self.replaced = 0

    def put(self, item, stop: threading.Event) -> None:
        with self._cv:
            if not self.drop:
                while self._item is not None and not stop.is_set():
                    self._cv.wait(0.1)
            elif self._item is not None:
                self.replaced += 1
            self._item = item
            self._cv.notify_all()

    def get(self):
        """The newest item, or None once closed and empty."""
        with self._cv:
            while self._item is None and not self._closed:
                self._cv.wait(0.1)
            item, self._item = self._item, None
            self._cv.notify_all()
            return item

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()


def _frames(source: Source, stop: threading.Event) -> Iterator[tuple[str, Scan, float | None, int | None]]:
    """(name, scan, last-byte time | None, sensor scan number | None): sources with a
    `frames(stop=)` method (the S3000) say when each scan's bytes arrived."""
    frames = getattr(source, "frames", None)
    if frames is not None:
        for f in frames(stop=stop.is_set):
            yield f.name, f.scan, f.received, f.scan_number
    else:
        for name, scan in source.stream():
            yield name, scan, None, None


class LivePipeline:
    def __init__(self, detector: Detector, make_tracker: Callable[[], object], egomotion=None,
                 on_confirm: Callable[[Confirmation], None] = lambda c: print(c.line(), flush=True),
                 on_start: Callable[[Scan], None] = lambda scan: None,
                 on_error: Callable[[Scan, Exception], None] = lambda scan, exc: None):
        self.detector, self.make_tracker, self.egomotion = detector, make_tracker, egomotion
        self.on_confirm, self.on_start, self.on_error = on_confirm, on_start, on_error
        # per processed scan, when asked for: (scan number | None, arrival, done, detections)
        self.trace: list | None = None
        self.stats = LiveStats()
        self.error: BaseException | None = None

    def run(self, source: Source, *, realtime: bool = False, max_frames: int | None = None,
            stop: threading.Event | None = None) -> LiveStats:
        """Run until the source ends, `max_frames` scans arrived or `stop` is set.
        KeyboardInterrupt stops it too (re-raised after the reader thread has ended)."""
        stop = stop or threading.Event()
        self._warm_up()
        box = _Mailbox(drop=realtime or not source.finite)
        st = self.stats
        reader = threading.Thread(target=self._read, args=(source, box, stop, realtime, max_frames),
                                  name="live-reader", daemon=True)
        reader.start()
        tracker, seq_name = None, None
        try:
            while True:
                item = box.get()
                if item is None:
                    break
                name, scan, received, number = item
                if name != seq_name:             # a new recording: a new scene for the tracker
                    tracker, seq_name = self.make_tracker(), name
                    if self.egomotion is not None:
                        self.egomotion.reset()
                t0 = time.monotonic()
                try:
                    dets = checked_detections(self.detector.detect(scan))
                except Exception as exc:  # a detector bug must not stop a vehicle's live loop
                    st.detector_errors += 1
                    self.on_error(scan, exc)
                    continue
                t1 = time.monotonic()
                pose = self.egomotion.update(scan) if self.egomotion is not None else None
                tracker.step(dets, scan.stamp, sensor_pose=pose)
                done = time.monotonic()
                if st.processed == 0:  # announced after the first full step, so a bad stream fails first
                    self.on_start(scan)
                st.processed += 1
                st.detector_s.append(t1 - t0)
                st.latencies.append(done - received)
                if self.trace is not None:
                    self.trace.append((number, received, done, len(dets)))
                for tr in tracker.newly_confirmed:
                    st.confirmed += 1
                    self.on_confirm(Confirmation(name, scan.stamp, tr.id, tr.x, tr.y, tr.yaw))
        finally:
            stop.set()
            reader.join(2.0)
            st.dropped = box.replaced
        if self.error is not None:
            raise self.error
        return st

    def _warm_up(self) -> None:
        """Two steps of a throwaway tracker with one detection: its first association loads
        the solver lazily (0.75 s measured, 3.7 s on a loaded machine), which would
        otherwise land on the first live scan."""
        from .detection import Detection

        t = self.make_tracker()
        for k in range(2):
            t.step([Detection(0.5, 1.0, 0.0, 0.0)], 0.1 * k)

    def _read(self, source, box, stop, realtime, max_frames) -> None:
        gen = _frames(source, stop)
        t_wall = t_stamp = None
        try:
            for name, scan, last_byte, number in gen:
                if stop.is_set():
                    break
                if realtime and source.finite:
                    if t_wall is None or scan.stamp < t_stamp:
                        t_wall, t_stamp = time.monotonic(), scan.stamp
                    delay = t_wall + (scan.stamp - t_stamp) - time.monotonic()
                    if delay > MAX_REPLAY_GAP:  # a recording paused (or absurd stamps): not waited out
                        t_wall, t_stamp, delay = time.monotonic(), scan.stamp, 0.0
                    if delay > 0 and stop.wait(delay):
                        break
                received = last_byte if last_byte is not None else time.monotonic()
                self.stats.frames += 1
                box.put((name, scan, received, number), stop)
                if max_frames is not None and self.stats.frames >= max_frames:
                    break
        except BaseException as exc:  # surfaced in the main thread (a DatasetError is for the user)
            self.error = exc
        finally:
            gen.close()
            box.close()
