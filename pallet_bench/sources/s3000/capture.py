"""Raw captures: the serial byte stream as it came (`FILE.bin`) and, beside it, the
receive time of every chunk (`FILE.bin.times`: little-endian pairs of uint64 stream end
offset and float64 host monotonic seconds, 16 bytes a chunk). A capture with its times
file replays with the very stamps the live reader gave; without it, telegram k is stamped
k * the nominal scan period.

Both files are written under a `.part` name and renamed when closed, so a name without
`.part` is always a complete capture; a killed recorder leaves the `.part` files, which
hold everything up to the kill.
"""
from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from ...errors import DatasetError

TIMES_SUFFIX = ".times"
_PAIR = struct.Struct("<Qd")


def times_path(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path.with_name(path.name + TIMES_SUFFIX)


class CaptureWriter:
    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._part = self.path.with_name(self.path.name + ".part")
        self._tpart = times_path(self.path).with_name(times_path(self.path).name + ".part")
        try:
            self._bin = open(self._part, "wb")
            self._times = open(self._tpart, "wb")
        except OSError as exc:
            raise DatasetError(f"{self.path}: cannot write the raw capture: {exc.strerror}") from None
        self.bytes = 0

    def write(self, chunk: bytes, t: float) -> None:
        self._bin.write(chunk)
        self.bytes += len(chunk)
        self._times.write(_PAIR.pack(self.bytes, t))

    def close(self) -> Path:
        if self._bin.closed:
            return self.path
        self._bin.close()
        self._times.close()
        os.replace(self._part, self.path)
        os.replace(self._tpart, times_path(self.path))
        return self.path


def read_times(path: str | os.PathLike, size: int) -> np.ndarray | None:
    """(K, 2) [end offset, time] of a capture's chunks, or None when there is no times file."""
    tp = times_path(path)
    if not tp.is_file():
        return None
    raw = tp.read_bytes()
    if len(raw) % _PAIR.size:
        raise DatasetError(f"{tp}: {len(raw)} bytes is not a whole number of 16-byte records")
    rec = np.frombuffer(raw, dtype=[("end", "<u8"), ("t", "<f8")])
    ends, t = rec["end"].astype(np.int64), rec["t"]
    if (rec.size or size) and (not rec.size or np.any(np.diff(ends) <= 0) or int(ends[-1]) != size):
        raise DatasetError(f"{tp}: chunk offsets do not describe the {size} bytes of {Path(path).name}")
    # a monotonic clock wrote them: a NaN, inf or step back is damage, and would become the
    # stamps of every later scan (and NaN in the results)
    bad = np.nonzero(~np.isfinite(t))[0]
    if bad.size:
        raise DatasetError(f"{tp}: record {int(bad[0])}: time {t[bad[0]]} is not finite")
    back = np.nonzero(np.diff(t) < 0)[0]
    if back.size:
        k = int(back[0]) + 1
        raise DatasetError(f"{tp}: record {k}: time {t[k]:.6f} s is earlier than the one before ({t[k - 1]:.6f} s)")
    return np.stack([ends.astype(np.float64), t], axis=1)
