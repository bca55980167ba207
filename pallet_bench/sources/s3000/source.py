"""`s3000:DEVICE[@BAUD]` (a live scanner on a serial port) and `s3000:FILE.bin` (a raw
capture of the same stream). An existing regular file is a capture; anything else is a
device path."""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Callable, Iterator, NamedTuple


from ...errors import DatasetError
from ...scan import GroundTruth, Scan, ScanSequence
from ..base import Source
from .capture import CaptureWriter, read_times
from .codec import GEOMETRIES, StreamDecoder
from .serial_link import DEFAULT_BAUD, check_baud, read_chunks
from .stamps import ChunkClock, StampMaker

log = logging.getLogger(__name__)

INSPECT_SECONDS = 2.0


class Frame(NamedTuple):
    """One decoded scan: its sequence name, the scan, the host monotonic time its
    telegram's last byte arrived (None for captures) and the sensor's scan number."""

    name: str
    scan: Scan
    received: float | None
    scan_number: int


def parse_device(arg: str) -> tuple[str, int]:
    device, sep, baud = arg.rpartition("@")
    if not sep:
        return arg, DEFAULT_BAUD
    try:
        rate = int(baud)
    except ValueError:
        raise DatasetError(f"s3000:{arg}: baud rate '{baud}' is not a number") from None
    check_baud(device, rate)
    return device, rate


class S3000Source(Source):
    """A SICK S3000/S300 in continuous data output mode.

    Options: `frames` (stop after that many scans), `seconds` (how long a live `inspect`
    listens, default 2 s), `raw` (path: also write the received bytes as a capture),
    `reconnect` (default True)."""

    kind = "s3000"

    def __init__(self, spec: str, arg: str, seed: int = 0, *, frames: int | None = None,
                 seconds: float = INSPECT_SECONDS, raw: str | None = None, reconnect: bool = True,
                 geometries=None, **options):
        super().__init__(spec, arg, seed)
        self.frames_limit, self.seconds, self.reconnect = frames, seconds, reconnect
        self.geometries = dict(GEOMETRIES if geometries is None else geometries)
        self.decoder = StreamDecoder(self.geometries)
        self.disconnects = 0
        self.stamps_adjusted = 0
        self.protocols: set[str] = set()
        p = Path(arg)
        if not p.is_file() and "@" in arg and Path(arg.rpartition("@")[0]).is_file():
            # FILE.bin@BAUD: a capture made at another baud; its byte times (the stamps) need it
            p, baud = Path(arg.rpartition("@")[0]), parse_device(arg)[1]
        else:
            baud = DEFAULT_BAUD
        if p.is_file():
            self.capture, self.device, self.baud = p, None, baud
            if raw:
                raise DatasetError(f"{spec}: is already a raw capture; --raw needs a live s3000:DEVICE")
            self.name = p.stem
        else:
            if p.suffix == ".bin" and not p.exists():
                raise DatasetError(f"{p}: no such capture file")
            self.capture = None
            self.device, self.baud = parse_device(arg)
            self.name = Path(self.device).name
        self.raw = raw

    @property
    def finite(self) -> bool:
        return self.capture is not None

    def frames(self, stop: Callable[[], bool] = lambda: False) -> Iterator[Frame]:
        """The scans as they are decoded; `stop()` is checked at least every 0.1 s."""
        if self.capture is not None:
            yield from self._capture_frames()
            return
        writer = CaptureWriter(self.raw) if self.raw else None
        clock = ChunkClock(self.baud)
        stamper = StampMaker(clock)
        n = 0
        dec = self.decoder

        def dropped(why: str) -> None:
            self.disconnects += 1
            dec.finish()          # the telegram in flight is truncated; count it, never patch it

        try:
            for chunk, t in read_chunks(self.device, self.baud, stop=stop, reconnect=self.reconnect,
                                        on_disconnect=dropped):
                if not chunk:
                    continue
                if writer:
                    writer.write(chunk, t)
                clock.add(dec.offset + dec.pending + len(chunk), t)
                for tel in dec.feed(chunk):
                    g = self.geometries.get(tel.count)
                    if g is None:
                        continue
                    stamp, last_byte = stamper.stamp(tel.start, tel.end, g.period_s)
                    self.stamps_adjusted = stamper.adjusted
                    self.protocols.add(tel.protocol)
                    yield Frame(self.name, tel.to_scan(stamp, g), last_byte, tel.scan_number)
                    n += 1
                    if self.frames_limit is not None and n >= self.frames_limit:
                        return
                clock.forget_before(dec.offset)
        finally:
            if writer:
                writer.close()

    def _capture_frames(self) -> Iterator[Frame]:
        try:
            data = self.capture.read_bytes()
        except OSError as exc:
            raise DatasetError(f"{self.capture}: cannot read: {exc.strerror}") from None
        times = read_times(self.capture, len(data))
        dec = self.decoder
        n = 0
        if times is not None:
            clock = ChunkClock(self.baud)
            stamper = StampMaker(clock)
            start = 0
            for end, t in times:
                end = int(end)
                clock.add(end, float(t))
                for tel in dec.feed(memoryview(data)[start:end]):
                    g = self.geometries[tel.count]
                    stamp, _ = stamper.stamp(tel.start, tel.end, g.period_s)
                    self.protocols.add(tel.protocol)
                    yield Frame(self.name, tel.to_scan(stamp, g), None, tel.scan_number)
                    n += 1
                    if self.frames_limit is not None and n >= self.frames_limit:
                        return
                start = end
            self.stamps_adjusted = stamper.adjusted
        else:
            for tel in dec.feed(data):
                g = self.geometries[tel.count]
                self.protocols.add(tel.protocol)
                yield Frame(self.name, tel.to_scan(n * g.period_s, g), None, tel.scan_number)
                n += 1
                if self.frames_limit is not None and n >= self.frames_limit:
                    return
        dec.finish()
        c = dec.counters
        if c.telegrams == 0:
            raise DatasetError(f"{self.capture}: no valid S3000 telegram in {len(data)} bytes "
                               f"({c.crc_errors} CRC errors, {c.bytes_skipped} bytes skipped)")
        if c.crc_errors or c.truncated:   # the good telegrams are used; say what was not, once
            log.warning("%s: %d telegram(s) with a bad CRC and %d cut off skipped (%d bytes); %d read",
                        self.capture, c.crc_errors, c.truncated, c.bytes_skipped, c.telegrams)

    def stream(self) -> Iterator[tuple[str, Scan]]:
        for f in self.frames():
            yield f.name, f.scan

    def sequences(self) -> Iterator[ScanSequence]:
        """A capture: one sequence. A device: what arrives within `seconds` (or `frames`)."""
        if self.capture is not None:
            scans = [f.scan for f in self.frames()]
        else:
            deadline = time.monotonic() + self.seconds
            scans = []
            for f in self.frames(stop=lambda: time.monotonic() > deadline):
                scans.append(f.scan)
                if time.monotonic() > deadline:
                    break
        truth = GroundTruth.unknown()
        yield ScanSequence(self.name, scans, truth, {"device": self.device, "capture": str(self.capture)
                                                     if self.capture else None})

    def extra_info(self) -> dict:
        info = self.decoder.counters.as_dict()
        info.update(disconnects=self.disconnects, stamps_adjusted=self.stamps_adjusted,
                    protocols=sorted(self.protocols))
        if self.device:
            info.update(device=self.device, baud=self.baud)
        return {"s3000": info}


__all__ = ["Frame", "S3000Source", "parse_device"]
