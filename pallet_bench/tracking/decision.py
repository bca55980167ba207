"""Track life: when a candidate becomes a confirmed pallet or is rejected.

Two rules, both vectorised over the tracks (row i of every array is track row i of the
tracker), both fed per frame with the score of the detection each track was associated
with ("a read") and the list of tracks that got none ("a miss"):

- `PaperRule`, the sequential decision of Mohamed et al.: the confidence of a track is
  the mean detection score over its last W reads (all of them while it has fewer than
  W). Once the track has been read N_minRead times (``>=`` by default, the reading
  under which the paper's own trajectories can confirm at all; ``>`` as in its listing
  with `min_reads_inclusive=False`), it is confirmed when the confidence is at least
  `accept` and rejected when it is at most `reject`; in between it stays a candidate and
  is judged again at its next read. Misses do not enter the window: a track that is
  not read for longer than the timeout dies (the tracker's job).
- `SPRTRule`, Wald's sequential probability ratio test of H1 "a pallet" against H0
  "clutter" (the default): each read of score s adds
  ``log(pd1 * a s^(a-1) / (pd0 * b (1 - s)^(b-1)))`` (scores modelled as Beta(a, 1)
  under H1 and Beta(1, b) under H0, s clipped to [c, 1 - c]; a = b = 2 is the classic
  pair 2s / 2(1 - s), under which any score above 1/2 is evidence for a pallet; the
  default a = 4 asks for a high score, so that a persistent middling one is clutter),
  each miss adds ``log((1 - pd1) / (1 - pd0))``; confirm when the sum reaches
  ``log((1 - beta) / alpha)``, reject when it falls to ``log(beta / (1 - alpha))``
  (alpha: probability of confirming clutter, beta: of rejecting a pallet). The
  confidence is the posterior probability of H1 with even prior odds.

A verdict is +1 (accept), -1 (reject) or 0 (keep reading); the tracker applies it to
candidates only: a confirmed pallet stays confirmed until it times out.
"""
from __future__ import annotations

import numpy as np

from .kalman import count_nonzero

ACCEPT, PENDING, REJECT = 1, 0, -1
# Constants of the per-frame arithmetic are kept as 0-d arrays: a ufunc takes one at about
# half the overhead of a Python number (no scalar conversion), with the same values.
_ONE_READ = np.array(1, np.int64)
# and the ufuncs as globals (a numpy module attribute costs some 20 ns more at every use)
_add, _subtract, _multiply, _remainder = np.add, np.subtract, np.multiply, np.remainder
_log, _log1p, _negative, _logical_and = np.log, np.log1p, np.negative, np.logical_and
_array, _exp = np.array, np.exp
try:  # the clip ufunc np.clip wraps: minimum(maximum(x, lo), hi) in one call, half the cost of two
    from numpy._core.umath import clip as _clip
except ImportError:  # NumPy 1.x
    from numpy.core.umath import clip as _clip


class PaperRule:
    def __init__(self, window: int, min_reads: int, accept: float, reject: float,
                 min_reads_inclusive: bool = True):
        self.window, self.min_reads = int(window), int(min_reads)
        self.accept, self.reject = float(accept), float(reject)
        self.inclusive = bool(min_reads_inclusive)
        self.ring = np.zeros((0, self.window))
        self.reads = np.zeros(0, np.int64)
        self._row_starts = np.zeros(0, np.int64)   # flat index of each row of ring (cached)
        self._window_0d = np.array(self.window, np.int64)

    def add(self, scores: np.ndarray) -> None:
        """New tracks, each born from one read."""
        k = scores.shape[0]
        ring = np.zeros((k, self.window))
        ring[:, 0] = scores
        self.ring = np.concatenate([self.ring, ring])
        self.reads = np.concatenate([self.reads, np.ones(k, np.int64)])

    def observe(self, rows: np.ndarray, scores: np.ndarray, missed: np.ndarray) -> None:
        n = self.reads.size
        if rows.size == n:  # every track read (rows sorted: all of them)
            if self._row_starts.size != n:
                self._row_starts = np.arange(n, dtype=np.int64) * self.window
            # flat put: cheaper than the 2-D fancy assignment, the same slots
            slots = _remainder(self.reads, self._window_0d)
            _add(slots, self._row_starts, slots)
            self.ring.put(slots, scores)
            _add(self.reads, _ONE_READ, self.reads)
            return
        self.ring[rows, self.reads[rows] % self.window] = scores
        self.reads[rows] += 1

    def keep(self, mask: np.ndarray) -> None:
        self.ring, self.reads = self.ring[mask], self.reads[mask]

    def confidence(self, i=slice(None)):
        """The tracks' confidences (n,), or track i's."""
        return self.ring[i].sum(axis=-1) / np.minimum(self.reads[i], self.window)

    def confidence_of(self, i: int) -> float:
        """float(confidence(i)) in one NumPy call (the row sum; the division in floats,
        the same IEEE division of the same float64 and integer)."""
        return float(self.ring[i].sum()) / min(int(self.reads[i]), self.window)

    def verdict(self, among: np.ndarray | None = None) -> np.ndarray | None:
        """(n,) int8: ACCEPT, REJECT or PENDING per track; with `among` (n,) bool, the
        tracks that matter (the others read PENDING), or None when none of them has its
        N_minRead reads yet (all PENDING): a young candidate's frame skips the confidence."""
        enough = self.reads >= self.min_reads if self.inclusive else self.reads > self.min_reads
        if among is not None:
            _logical_and(enough, among, enough)
            if not count_nonzero(enough):
                return None
        c = self.confidence()
        v = np.zeros(c.shape[0], np.int8)
        v[enough & (c <= self.reject)] = REJECT
        v[enough & (c >= self.accept)] = ACCEPT
        return v


class SPRTRule:
    def __init__(self, alpha: float, beta: float, pd_pallet: float, pd_clutter: float,
                 score_clip: float, pallet_shape: float = 2.0, clutter_shape: float = 2.0):
        self.upper = float(np.log((1 - beta) / alpha))
        self.lower = float(np.log(beta / (1 - alpha)))
        # log(pd1 a / (pd0 b)): the constant part of a read's log-likelihood ratio
        self.hit_bias = float(np.log(pd_pallet * pallet_shape / (pd_clutter * clutter_shape)))
        self.miss_llr = float(np.log((1 - pd_pallet) / (1 - pd_clutter)))
        self.clip = float(score_clip)
        self.a1, self.b1 = float(pallet_shape) - 1.0, float(clutter_shape) - 1.0
        self._lo, self._hi = np.array(self.clip), np.array(1.0 - self.clip)
        self._a1_0d, self._b1_0d, self._bias_0d = np.array(self.a1), np.array(self.b1), np.array(self.hit_bias)
        self.llr = np.zeros(0)
        self.reads = np.zeros(0, np.int64)

    def read_llr(self, scores: np.ndarray) -> np.ndarray:
        # hit_bias + a1 log(s) - b1 log1p(-s), in two buffers (the cost is per call)
        # (out given positionally where NumPy allows: the out= keyword costs a tenth of the call)
        s = _clip(scores, self._lo, self._hi)   # the same values as maximum, then minimum
        out = _log(s)
        _multiply(out, self._a1_0d, out)
        _add(out, self._bias_0d, out)
        _negative(s, s)
        _log1p(s, s)
        if self.b1 != 1.0:  # x * 1.0 is x: the default shape b = 2 skips it
            _multiply(s, self._b1_0d, s)
        _subtract(out, s, out)
        return out

    def read_llr_values(self, scores: list) -> list:
        """`read_llr` of a few scores (Python floats, not NaN) as Python floats, for the
        tracker's small-frame path: the clip and the arithmetic in floats (the same IEEE
        operations), log and log1p still NumPy's (its float64 log and log1p differ from
        the math module's in the last bit; they are elementwise, so an array of these
        scores gives each the value it gets in any other array, tests compare)."""
        lo, hi = self.clip, 1.0 - self.clip
        s = [min(max(v, lo), hi) for v in scores]   # np.maximum, then np.minimum (no NaN here)
        logs = _log(_array(s)).tolist()
        log1ps = _log1p(_array([-v for v in s])).tolist()
        a1, bias, b1 = self.a1, self.hit_bias, self.b1
        if b1 != 1.0:
            return [(u * a1 + bias) - w * b1 for u, w in zip(logs, log1ps)]
        return [(u * a1 + bias) - w for u, w in zip(logs, log1ps)]

    def add(self, scores: np.ndarray) -> None:
        self.llr = np.concatenate([self.llr, self.read_llr(scores)])
        self.reads = np.concatenate([self.reads, np.ones(scores.shape[0], np.int64)])

    def observe(self, rows: np.ndarray, scores: np.ndarray, missed: np.ndarray) -> None:
        if rows.size == self.llr.size:  # every track read (rows sorted: all of them)
            _add(self.llr, self.read_llr(scores), self.llr)
            _add(self.reads, _ONE_READ, self.reads)
            return
        self.llr[rows] += self.read_llr(scores)
        self.reads[rows] += 1
        self.llr[missed] += self.miss_llr

    def keep(self, mask: np.ndarray) -> None:
        self.llr, self.reads = self.llr[mask], self.reads[mask]

    def confidence(self, i=slice(None)):
        """Posterior probability of "pallet" (even prior odds) per track, or track i's."""
        return 1.0 / (1.0 + np.exp(-np.clip(self.llr[i], -700.0, 700.0)))

    def confidence_of(self, i: int) -> float:
        """float(confidence(i)) with one NumPy call: the clip and the arithmetic in floats
        (the same values; NaN stays NaN), the exp NumPy's (it differs from math.exp in
        the last bit), on the same scalar as confidence(i)'s."""
        v = float(self.llr[i])
        v = min(max(v, -700.0), 700.0)   # NaN stays NaN, as in np.clip
        return 1.0 / (1.0 + float(_exp(-v)))

    def verdict(self, among: np.ndarray | None = None) -> np.ndarray:
        """(n,) int8 as `PaperRule.verdict` (never None: every read can decide)."""
        v = np.zeros(self.llr.shape[0], np.int8)
        v[self.llr <= self.lower] = REJECT
        v[self.llr >= self.upper] = ACCEPT
        if among is not None:
            _multiply(v, among, v)
        return v


def make_rule(cfg):
    """The decision rule a `TrackerConfig` asks for."""
    if cfg.decision == "sprt":
        return SPRTRule(cfg.sprt_alpha, cfg.sprt_beta, cfg.sprt_pd_pallet, cfg.sprt_pd_clutter,
                        cfg.sprt_score_clip, cfg.sprt_pallet_shape, cfg.sprt_clutter_shape)
    return PaperRule(cfg.window, cfg.min_reads, cfg.accept, cfg.reject, cfg.min_reads_inclusive)
