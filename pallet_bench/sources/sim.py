"""`sim:SUITE[#seed=N]`: a simulated suite (built-in name or a suite .toml path),
generated in memory from `--seed`, or from N where the spec names it (pallet_bench.sim,
docs/simulator.md). The spec's seed lets one list hold other instances of a suite than
the one a benchmark reports, e.g. training on `sim:standard#seed=1` while `run` scores
`sim:standard` (seed 0)."""
from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Iterator

from ..errors import DatasetError
from ..scan import ScanSequence
from .base import Source


def parse_sim_arg(arg: str) -> tuple[str, int | None]:
    """(suite name or path, the seed of a `#seed=N` selector or None). The selector is
    after the last '#': a suite .toml path may hold one (`runs#3/suite.toml`)."""
    suite, sep, selector = arg.rpartition("#")
    if not sep or "/" in selector or Path(arg).expanduser().is_file():
        return arg, None
    m = re.fullmatch(r"seed=(\d+)", selector.strip())
    if not m:
        raise DatasetError(f"sim:{arg}: unknown selector '#{selector}'; a sim suite takes #seed=N (N >= 0)")
    return suite, int(m.group(1))


class SimSource(Source):
    kind = "sim"

    def __init__(self, spec: str, arg: str, seed: int = 0, **options):
        from ..sim.suites import load_suite

        suite, spec_seed = parse_sim_arg(arg)
        super().__init__(spec, arg, seed if spec_seed is None else spec_seed)
        self.suite = load_suite(suite)
        self._generation_s = 0.0
        self._frames = 0
        self._cache: list[ScanSequence] | None = None

    def sequences(self) -> Iterator[ScanSequence]:
        """Generated on the first pass (lazily, one sequence at a time), then kept: a
        second pass (another detector on the same frames) costs nothing."""
        if self._cache is not None:
            yield from self._cache
            return
        done: list[ScanSequence] = []
        self._generation_s, self._frames = 0.0, 0
        gen = self.suite.generate(self.seed)
        while True:
            t0 = time.perf_counter()
            try:
                seq = next(gen)
            except StopIteration:
                break
            self._generation_s += time.perf_counter() - t0
            self._frames += len(seq)
            done.append(seq)
            yield seq
        self._cache = done

    def extra_info(self) -> dict:
        s = self.suite.sensor
        info = {"suite": self.suite.name, "file": self.suite.file, "seed": self.seed,
                "sensor": {"name": s.name, "beams": s.beams, "fov_deg": s.fov_deg, "rate_hz": s.rate_hz,
                           "range_max_m": s.range_max},
                "generation_s": round(self._generation_s, 3) if self._frames else None,
                "generated_frames_per_s": round(self._frames / self._generation_s, 1) if self._frames and self._generation_s > 0 else None}
        return {"sim": info}
