"""Recording scans to the .npz format, and stopping a long read cleanly.

`Recorder` collects scans per sequence and writes each sequence with
`sources.npz.write_sequence` (deterministic, atomic: a temporary name, then a rename).
One sequence goes to OUT itself; when a source has several, each goes to
``OUT-<name>.npz`` beside it (``/`` in a name becomes ``_``), so a bag with two laser
topics gives two files. Scans whose geometry differs from their sequence's first scan
cannot share its file: they are counted in `geometry_skipped`, not written.

`stop_on_signals()` turns SIGTERM into KeyboardInterrupt for the duration of a read, so
Ctrl-C and `kill` end a recording the same way: whatever was read is written.
"""
from __future__ import annotations

import re
import signal
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from .errors import DatasetError
from .scan import GroundTruth, Scan, ScanSequence
from .sources.npz import write_sequence


@contextmanager
def stop_on_signals():
    """SIGTERM raises KeyboardInterrupt in the main thread (once; a second one is ignored
    while the file is being written)."""
    def handler(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise KeyboardInterrupt
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def shielded():
    """Ignore SIGINT and SIGTERM while a file is being written, so a second Ctrl-C cannot
    lose what the first one stopped."""
    old = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "sequence"


@dataclass
class Recorder:
    out: Path
    written: list[Path] = field(default_factory=list)
    frames: int = 0
    geometry_skipped: int = 0
    _names: list[str] = field(default_factory=list)
    _scans: list[Scan] = field(default_factory=list)
    _truth: GroundTruth | None = None

    def add(self, name: str, scan: Scan) -> None:
        if not self._names or self._names[-1] != name:
            self._flush(final=False)
            self._names.append(name)
            self._truth = None
        elif self._scans and (scan.beams != self._scans[0].beams or scan.angle_min != self._scans[0].angle_min
                              or scan.angle_increment != self._scans[0].angle_increment):
            self.geometry_skipped += 1
            return
        self._scans.append(scan)
        self.frames += 1

    def add_sequence(self, seq: ScanSequence, limit: int | None = None) -> int:
        """A whole finite sequence (keeps its ground truth); at most `limit` frames."""
        n = len(seq) if limit is None else min(limit, len(seq))
        for s in seq.scans[:n]:
            self.add(seq.name, s)
        self._truth = seq.truth.at_frames(slice(None, n))
        return n

    def _path(self, name: str, several: bool) -> Path:
        if not several:
            return self.out
        return self.out.with_name(f"{self.out.stem}-{_safe(name)}{self.out.suffix or '.npz'}")

    def _flush(self, final: bool) -> None:
        """Write the current sequence: to OUT when it is the only one, else OUT-<name>
        (a flush before the end means a second sequence has started)."""
        if not self._scans:
            return
        name = self._names[-1]
        seq = ScanSequence(name, self._scans, self._truth or GroundTruth.unknown())
        several = not final or len(self._names) > 1
        self.written.append(write_sequence(self._path(name, several), seq))
        self._scans = []

    def close(self) -> list[Path]:
        """Write what is pending; the list of files written."""
        if not self.frames:
            raise DatasetError(f"{self.out}: no scan was read, nothing written")
        self._flush(final=True)
        return self.written
