"""The protocol every source implements, and the `inspect` summary built on it."""
from __future__ import annotations

from typing import Iterator

import numpy as np

from ..scan import Scan, ScanSequence


def span_problem(angle_increment: float, beams: int) -> str | None:
    """Why a scan geometry spans more than a full turn (degrees given as radians, most
    likely), or None when it does not."""
    span = abs(angle_increment) * (beams - 1)
    if span > 2 * np.pi * (1 + 1e-6):
        return (f"angle_increment={angle_increment} with {beams} beams spans {np.degrees(span):.0f} degrees, "
                f"more than a full turn (radians, not degrees?)")
    return None


class Source:
    """A dataset: finite sources yield whole sequences; live ones stream scans.

    Subclasses implement `sequences()` (finite data) and may override `stream()` (live
    data, one scan at a time) and `extra_info()` (source-specific parts of `inspect`)."""

    kind = "?"

    def __init__(self, spec: str, arg: str, seed: int = 0, **options):
        self.spec, self.arg, self.seed = spec, arg, seed

    def sequences(self) -> Iterator[ScanSequence]:
        raise NotImplementedError

    def stream(self) -> Iterator[tuple[str, Scan]]:
        """(sequence name, scan) in order; for live sources this may never end."""
        for seq in self.sequences():
            for scan in seq.scans:
                yield seq.name, scan

    def extra_info(self) -> dict:
        return {}

    @property
    def finite(self) -> bool:
        return True


def summarize(source: Source) -> dict:
    """The `inspect` JSON: sequences, frames, beams, fov_deg, rate_hz, labelled_pallets,
    plus the source's own part."""
    n_seq = n_frames = labelled = 0
    beams: set[int] = set()
    fovs: set[float] = set()
    rates: list[float] = []
    with_odom = 0
    truth_kinds = {"poses": 0, "no_pallet": 0, "count_only": 0, "unknown": 0}
    for seq in source.sequences():
        n_seq += 1
        n_frames += len(seq)
        for s in seq.scans:
            beams.add(s.beams)
            fovs.add(round(float(np.degrees(s.fov)), 2))
        st = seq.stamps
        if st.size > 1:
            dt = np.diff(st)
            dt = dt[dt > 0]
            if dt.size:
                rates.append(float(1.0 / np.median(dt)))
        with_odom += int(seq.has_odometry)
        t = seq.truth
        if t.pallets is not None:
            labelled += int(t.pallets.shape[0])
            truth_kinds["poses" if t.pallets.shape[0] else "no_pallet"] += 1
        elif t.pallet_count is not None:
            truth_kinds["count_only"] += 1
        else:
            truth_kinds["unknown"] += 1

    def one_or_list(values):
        v = sorted(values)
        return None if not v else (v[0] if len(v) == 1 else v)

    out = {
        "dataset": source.spec,
        "sequences": n_seq,
        "frames": n_frames,
        "beams": one_or_list(beams),
        "fov_deg": one_or_list(fovs),
        "rate_hz": round(float(np.median(rates)), 3) if rates else None,
        "labelled_pallets": labelled,
        "sequences_with_odometry": with_odom,
        "ground_truth": truth_kinds,
    }
    out.update(source.extra_info())
    return out
