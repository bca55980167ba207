"""The one tracker every detector feeds: non-maximum suppression, a Kalman filter per
track, Hungarian association gated in each face's own frame, the same-pallet footprint
rule, and the sequential decision (Wald's SPRT by default, or the paper's rule). See
docs/tracking.md for the model, the gate and the decision rules.

Frames: tracks live in the *tracking frame*. With `sensor_pose` given to `step` (the
sensor's pose in the fixed odometry/map frame, from ego-motion), that is the fixed frame
and a static pallet stays put while the vehicle drives; with `sensor_pose=None` (the
paper's setting) it is the sensor frame and the constant-velocity model absorbs the
vehicle's motion. `Track.x, y, yaw` are always in the sensor frame of the latest step.
"""
from __future__ import annotations

import math
import struct
from dataclasses import asdict, dataclass, fields
from itertools import chain
from operator import attrgetter

import numpy as np

from ..detection import Detection
from ..errors import ConfigError, DatasetError
from ..pallet import FACE_800, wrap_angle
from . import kalman
from .association import (
    assign,
    nms_radius,
    nms_rows,
    nms_values,
    spread_apart,
    spread_apart_values,
)
from .decision import ACCEPT, REJECT, make_rule
from .kalman import PI_0D, TWO_PI_0D, _dot, count_nonzero

CANDIDATE, CONFIRMED = 0, 1
_STATE_NAMES = {CANDIDATE: "candidate", CONFIRMED: "confirmed"}
_FIELDS = ("state", "confidence", "last_stamp", "last_read_stamp", "reads", "fixed", "local")
_TIME_EPS = 1e-6  # stamps at a fixed rate accumulate rounding: 3 x 0.2 s must not exceed 0.6 s
# NumPy names of the per-frame code as globals (a numpy module attribute costs some 20 ns
# more at every use; kalman._add)
_ndarray, _fromiter, _frombuffer = np.ndarray, np.fromiter, np.frombuffer
_remainder, _subtract = np.remainder, np.subtract
_abs, _less_equal, _logical_and = np.abs, np.less_equal, np.logical_and
_array, _concatenate, _add = np.array, np.concatenate, np.add
_flat = chain.from_iterable
_xyys = attrgetter("x", "y", "yaw", "score")
_HOMOGENEOUS = struct.Struct("12d")
_isnan = math.isnan
_PI, _TWO_PI, _NAN = math.pi, 2 * math.pi, float("nan")   # the same doubles as kalman's 0-d PI_0D, TWO_PI_0D


@dataclass
class TrackerConfig:
    """Every tracker parameter. The default decision is the paper's rule (Mohamed et al.
    2019) with the paper's values, so results compare with the paper; Wald's SPRT
    (`decision="sprt"`), with a score model and association settings measured on
    sim:standard, confirms sooner and more surely (docs/tracking.md, issue 5)."""

    decision: str = "paper"          # "paper" (default, Mohamed et al.'s rule) | "sprt"
    # the paper's sequential decision (decision="paper"), with the paper's values
    window: int = 6                  # W: reads averaged into the confidence
    timeout: float = 0.6             # s without a read after which a track dies
    accept: float = 0.6              # confirm when confidence >= accept ...
    reject: float = 0.35             # ... reject when confidence <= reject ...
    min_reads: int = 10              # ... once the track has N_minRead reads
    min_reads_inclusive: bool = True  # reads >= N_minRead (paper's text); False: > (its listing)
    nms_overlap: float = 0.3         # suppress a detection whose footprint overlaps a better one by more
    footprint: float = FACE_800.width  # m, diameter of a detection's footprint disc for the overlap
    min_score: float = 0.0           # detections below this score are ignored
    # Wald's SPRT (decision="sprt")
    sprt_alpha: float = 0.01         # probability of confirming clutter
    sprt_beta: float = 0.01          # probability of rejecting a pallet
    sprt_pd_pallet: float = 0.9      # P(detected in a frame | pallet)
    sprt_pd_clutter: float = 0.8     # P(detected in a frame | clutter track): static clutter persists
    sprt_score_clip: float = 0.02    # scores clipped to [c, 1 - c] before the likelihood ratio
    sprt_pallet_shape: float = 4.0   # a: score density under "pallet" a s^(a-1) (Beta(a, 1))
    sprt_clutter_shape: float = 2.0  # b: under "clutter" b (1-s)^(b-1) (Beta(1, b))
    # Kalman filter and gate
    pos_std: float = 0.1             # m, detection position noise (face-centre jitter of real detectors)
    yaw_std: float = 0.1             # rad, detection yaw noise
    accel_std: float = 1.0           # m/s^2, white acceleration in the fixed frame (a pallet being moved)
    yaw_accel_std: float = 1.0       # rad/s^2
    sensor_frame_accel_std: float = 2.0   # m/s^2, the same without ego-motion: the vehicle's own
    sensor_frame_yaw_accel_std: float = 2.0  # manoeuvres (PDT: 0.1-0.55 m steps at 4 Hz)
    init_velocity_std: float = 0.1   # m/s, a new track's velocity in the fixed frame: a pallet at rest
                                     # (a carried one is followed through accel_std)
    sensor_frame_init_velocity_std: float = 1.0  # m/s, the same without ego-motion: the vehicle's own
                                     # motion, unknown at birth (the sensor moves up to ~2 m/s)
    init_yaw_rate_std: float = 0.5   # rad/s
    gate_chi2: float = 9.21          # squared Mahalanobis position gate (99 % for 2 dof)
    gate_distance: float = 1.0       # m, and never farther than this
    # association in the face's own frame (tracks with a yaw): detectors confirm a face but
    # may slide along it by a block spacing, so the gate is longer along the face line
    slide_std: float = 0.25          # m, extra std along the face line in the Mahalanobis gate (0: off)
    gate_across: float = 0.0         # m, and never farther off the face line than this (0: off)
    confirmed_first: bool = False    # assign confirmed tracks before candidates (docs/tracking.md:
                                     # mixed on the sims, so off by default)
    # a detection inside a confirmed pallet's footprint but not at its face (the block rows
    # 0.53 and 1.06 m behind it, the pallet seen from behind) is that pallet again: dropped,
    # so it neither starts a duplicate track nor pulls the pallet's track off its face
    same_pallet_depth: float = 1.3   # m behind a confirmed track's face (0: off; EUR depth 1.2 m)
    same_pallet_near: float = 0.3    # m behind the face where the footprint starts (nearer: a read)
    same_pallet_halfwidth: float = 0.5  # m either side of its face centre (face 0.8 m wide)
    same_pallet_memory: float = 10.0  # s an expired confirmed pallet's footprint still claims (fixed frame; 0: off)
    history_frames: int = 0          # steps of track history kept (0: all; bound it for endless live runs)
    dead_tracks_kept: int = 0        # dead tracks all_tracks() remembers (0: all; bound it for live runs)

    def __post_init__(self):
        if self.decision not in ("paper", "sprt"):
            raise ConfigError(f"tracker decision '{self.decision}': expected paper or sprt")
        checks = [
            (self.window >= 1, "window must be >= 1"),
            (self.min_reads >= 1, "min_reads must be >= 1"),
            (self.timeout > 0, "timeout must be > 0 s"),
            (0.0 <= self.reject < self.accept <= 1.0, "need 0 <= reject < accept <= 1"),
            (0.0 <= self.nms_overlap <= 1.0, "nms_overlap must be in [0, 1]"),
            (self.footprint > 0, "footprint must be > 0 m"),
            (0 < self.sprt_alpha < 1 and 0 < self.sprt_beta < 1, "sprt_alpha and sprt_beta must be in (0, 1)"),
            (0 < self.sprt_pd_clutter < 1 and 0 < self.sprt_pd_pallet < 1, "sprt_pd_* must be in (0, 1)"),
            (0 < self.sprt_score_clip < 0.5, "sprt_score_clip must be in (0, 0.5)"),
            (self.sprt_pallet_shape >= 1 and self.sprt_clutter_shape >= 1,
             "sprt_pallet_shape and sprt_clutter_shape must be >= 1"),
            (min(self.pos_std, self.yaw_std, self.init_velocity_std, self.sensor_frame_init_velocity_std,
                 self.init_yaw_rate_std) > 0, "pos_std, yaw_std and the *init_*_std settings must be > 0"),
            (min(self.accel_std, self.yaw_accel_std, self.sensor_frame_accel_std,
                 self.sensor_frame_yaw_accel_std) >= 0, "the *accel_std settings must be >= 0"),
            (self.gate_chi2 > 0 and self.gate_distance > 0, "gate_chi2 and gate_distance must be > 0"),
            (self.slide_std >= 0 and self.gate_across >= 0, "slide_std and gate_across must be >= 0"),
            (self.same_pallet_depth >= 0 and self.same_pallet_halfwidth >= 0 and self.same_pallet_near >= 0,
             "same_pallet_depth, _near and _halfwidth must be >= 0"),
            (self.same_pallet_memory >= 0, "same_pallet_memory must be >= 0 s"),
            (self.history_frames >= 0, "history_frames must be >= 0"),
            (self.dead_tracks_kept >= 0, "dead_tracks_kept must be >= 0"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ConfigError(f"tracker: {msg}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in fields(cls)]


_PACKERS: dict[int, struct.Struct] = {}


def _packer(k: int) -> struct.Struct:
    """The struct of k doubles (kept per k)."""
    p = _PACKERS.get(k)
    if p is None:
        if len(_PACKERS) >= 256:
            _PACKERS.clear()
        p = _PACKERS[k] = struct.Struct(f"{k}d")
    return p


def _doubles(v: list) -> np.ndarray:
    """A new float64 array of the values v, each converted as np.fromiter(v, float) converts
    it (np.array of nested lists costs a third more). struct packs them at half fromiter's
    cost: it takes exactly the values with a float value, by their __float__ (or __index__),
    as NumPy does (floats, ints, NumPy scalars, Fraction, Decimal; tests compare), and
    refuses the rest (None, strings, arrays), which then go through fromiter, so that their
    conversion (None -> nan) and errors stay NumPy's."""
    k = len(v)
    p = _packer(k)
    try:
        return _frombuffer(bytearray(p.pack(*v)), float)   # a bytearray: writable
    except (struct.error, TypeError, OverflowError):
        return _fromiter(v, float, k)


def _to_sensor(fx: float, fy: float, fyaw: float, pose) -> tuple[float, float, float]:
    """A pose of the tracking frame seen from the sensor at `pose` (None: identity)."""
    if pose is None:
        return fx, fy, fyaw
    px, py, pth = pose
    co, si = math.cos(pth), math.sin(pth)
    dx, dy = fx - px, fy - py
    return co * dx + si * dy, -si * dx + co * dy, (fyaw - pth + math.pi) % (2 * math.pi) - math.pi


class _StepLog(list):
    """The tracker's per-step record from which `Track.history` is built; `offset` counts
    the steps trimmed from its front (`history_frames`)."""

    offset = 0


class _GateBuffers:
    """What the face gate writes per step for n tracks and m detections (`Tracker.
    _face_gate_terms`), made once per shape: the distance rows (`kalman.FaceBuffers`), the
    limits spread to the compared rows' shape (a same-shape comparison costs half one
    that broadcasts), the comparison's and the gate's bool arrays, and their views.
    Nothing the step returns points into them."""

    __slots__ = ("fb", "ring", "compared", "limits", "within", "within_e2", "within_d2", "within_ring", "gate")

    def __init__(self, n: int, m: int, face_limits: np.ndarray, ring: bool):
        self.fb = fb = kalman.FaceBuffers(n, m)
        k = 3 if ring else 2   # e2, d2 [, ring]: adjacent rows of fb.buf
        self.ring = fb.spare if ring else None
        self.compared = fb.buf[kalman.E2_ROW:kalman.E2_ROW + k]
        self.limits = np.repeat(face_limits[:k], n * m, axis=1).reshape(k, n, m)
        self.within = np.empty((k, n, m), bool)
        self.within_e2, self.within_d2 = self.within[0], self.within[1]
        self.within_ring = self.within[2] if ring else None
        self.gate = np.empty((n, m), bool)


class Track:
    """One tracked pallet hypothesis.

    `x, y, yaw` are in the sensor frame of the latest step the track was alive in (yaw
    is None until a detection with yaw was associated); `pose_fixed` and `history` are
    in the tracking frame (the fixed frame, or the sensor frame when the tracker gets no
    sensor pose). While the track is alive its values are read from the tracker's
    arrays when asked for (the tracker never loops over tracks in Python per frame);
    when it dies they are frozen. A track that times out keeps the values of its last
    live step; its history ends there."""

    __slots__ = ("id", "created_stamp", "confirmed_stamp", "_tr", "_col", "_log", "_first_log", "_last_log",
                 "_frozen")

    def __init__(self, tracker: "Tracker", track_id: int, col: int, stamp: float, first_log: int):
        self.id = track_id
        self.created_stamp = stamp
        self.confirmed_stamp: float | None = None
        self._tr, self._col = tracker, col
        self._log = tracker._log   # the tracker's step log at birth (a reset starts a new one)
        self._first_log, self._last_log = first_log, -1
        self._frozen: dict | None = None

    # alive: from the tracker's arrays; dead: frozen
    def _get(self, key):
        if self._frozen is not None:
            return self._frozen[key]
        return self._tr._read(self._col, key)

    state = property(lambda self: self._get("state"), doc='"candidate" | "confirmed" | "rejected" | "expired"')
    confidence = property(lambda self: self._get("confidence"))
    last_stamp = property(lambda self: self._get("last_stamp"), doc="last step it was updated or predicted")
    last_read_stamp = property(lambda self: self._get("last_read_stamp"), doc="last step a detection was associated")
    reads = property(lambda self: self._get("reads"), doc="detections associated so far")

    @property
    def pose_fixed(self) -> np.ndarray:
        return np.array(self._get("fixed"), dtype=np.float64)

    @property
    def _local(self) -> tuple[float, float, float | None]:
        return self._get("local")

    x = property(lambda self: self._local[0])
    y = property(lambda self: self._local[1])
    yaw = property(lambda self: self._local[2])

    @property
    def alive(self) -> bool:
        return self._frozen is None

    @property
    def history(self) -> list[tuple[float, float, float, float | None]]:
        """(stamp, x, y, yaw) in the tracking frame, one per step the track was updated
        or predicted in (yaw None while the track has none); only the last
        `history_frames` steps of the tracker when that is set."""
        log = self._log
        off = log.offset   # log indices are absolute: entry i is log[i - off]
        last = off + len(log) - 1 if self._frozen is None else self._last_log
        out = []
        for stamp, ids, fixed, has_yaw in log[max(self._first_log - off, 0):max(last - off + 1, 0)]:
            j = int(np.searchsorted(ids, self.id))
            out.append((stamp, float(fixed[0][j]), float(fixed[1][j]),
                        float(fixed[2][j]) if has_yaw[j] else None))
        return out

    def snapshot(self):
        """This track as the runner records it per frame (sensor frame of that frame)."""
        from ..evaluation.records import TrackSnapshot

        x, y, yaw = self._local
        return TrackSnapshot(self.id, self.state, x, y, yaw, self.confidence)

    def to_json(self) -> dict:
        r = lambda v: None if v is None else round(float(v), 5)  # noqa: E731
        return {"id": self.id, "state": self.state, "created_stamp": r(self.created_stamp),
                "confirmed_stamp": r(self.confirmed_stamp), "last_stamp": r(self.last_stamp),
                "reads": int(self.reads), "confidence": round(float(self.confidence), 4),
                "pose_fixed": [r(v) for v in self._get("fixed")]}

    def __repr__(self) -> str:
        x, y, yaw = self._local
        yaw_s = "None" if yaw is None else f"{yaw:.3f}"
        return (f"Track(id={self.id}, {self.state}, x={x:.3f}, y={y:.3f}, yaw={yaw_s}, "
                f"confidence={self.confidence:.3f})")


class Tracker:
    """``Tracker(TrackerConfig()).step(detections, stamp, sensor_pose=None) -> alive tracks``.

    Make one per sequence (or call `reset`). Per step: drop detections below
    `min_score`, non-maximum suppression, transform into the tracking frame, predict every
    track, gate (Mahalanobis on position in each face's frame, a maximum distance) and
    assign (Hungarian), update, decide (confirm / reject / time out), start a candidate
    from each unassigned detection. All tracks' state is held in arrays, one column per
    live track."""

    small_max = 4   # a step with at most this many live tracks and detections runs in Python floats

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config if config is not None else TrackerConfig()
        c = self.config
        self._nms_radius = nms_radius(c.nms_overlap, c.footprint) if c.nms_overlap < 1.0 else 0.0
        self._r = np.array([[c.pos_std ** 2], [c.pos_std ** 2], [c.yaw_std ** 2]])
        self._face_gate = c.slide_std > 0 or c.gate_across > 0
        # per-step comparison constants as 0-d arrays (cheaper ufunc operands than floats)
        lo, hi = c.same_pallet_near ** 2, c.same_pallet_depth ** 2 + c.same_pallet_halfwidth ** 2
        self._ring_mid, self._ring_half = np.array(0.5 * (hi + lo)), np.array(0.5 * (hi - lo))
        self._gate_chi2, self._gate_d2 = np.array(c.gate_chi2), np.array(c.gate_distance ** 2)
        # limits of e2, d2 and the footprint ring's |e2 - mid| (rows of kalman.face_distances_rows)
        self._face_limits = np.array([c.gate_distance ** 2, c.gate_chi2, 0.5 * (hi - lo)]).reshape(3, 1, 1)
        self._gate_bufs: dict[tuple, _GateBuffers] = {}
        self._pos_var, self._slide_var = np.array(c.pos_std ** 2), np.array(c.slide_std ** 2)
        self._homogeneous = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
        # the same constants as Python floats, for `_step_small`
        self._r_f = self._r[:, 0].tolist()
        self._ring_mid_f, self._ring_half_f = float(self._ring_mid), float(self._ring_half)
        self._slide_var_f = float(self._slide_var)
        self.reset()

    def reset(self) -> None:
        """Forget every track (ids start again from 1). Track objects still held keep
        the values they had."""
        for i, t in enumerate(getattr(self, "_alive", [])):
            t._frozen = self._freeze(i)
            t._last_log = self._log.offset + len(self._log) - 1
        self._s = np.zeros((kalman.WIDTH, 0))      # filter state, one column per live track
        self._ids = np.zeros(0, np.int64)           # ascending: births get the next id
        self._has_yaw = np.zeros(0, bool)
        self._state = np.zeros(0, np.int8)
        self._last_read = np.zeros(0)
        self._rule = make_rule(self.config)
        self._alive: list[Track] = []
        self._all: list[Track] = []
        # per step: (stamp, ids, fixed poses (3, n), has_yaw) of the tracks in it; the poses
        # and has_yaw as arrays, or (a small step's) as lists (rows x, y, yaw): read [row][j]
        self._log = _StepLog()
        self._next_id = 1
        self._last_stamp: float | None = None
        self._pose: tuple[float, float, float] | None = None
        self._fixed_mode: bool | None = None
        self._mem = np.zeros((3, 0))      # fixed-frame faces of expired confirmed tracks (same_pallet_memory)
        self._mem_stamp = np.zeros(0)
        self._mem_faces = (None, [], [])   # (_mem, its faces (x, y, cos, sin), its stamps) as floats
        # the last dt's predict map, its b and R spread to the live tracks' width (a fixed
        # rate and a steady set of tracks reuse them; no broadcasting in the arithmetic)
        self._predict_dt, self._predict_ab = None, None
        self._wide_b, self._wide_r = np.zeros((kalman.WIDTH, 0)), np.zeros((3, 0))
        self._state_bufs: dict[int, tuple] = {}   # n -> the two kalman.StateViews predicted into
        self._cov_memo: list[tuple] = []   # (predicted covariance bytes, gate weights, gain, updated covariance)
        self.newly_confirmed: list[Track] = []

    def all_tracks(self) -> list[Track]:
        """Every track ever created, in id order, including rejected and expired ones."""
        return list(self._all)

    @property
    def tracks(self) -> list[Track]:
        """The tracks alive after the last step."""
        return list(self._alive)

    def snapshots(self) -> list:
        """`TrackSnapshot`s of the live tracks in the sensor frame of the last step (one
        vectorised pass; what the runner records per frame)."""
        from ..evaluation.records import TrackSnapshot

        if not self._alive:
            return []
        local = self._local_poses().tolist()
        names = [_STATE_NAMES[v] for v in self._state.tolist()]
        return [TrackSnapshot(t.id, st, x, y, yaw if hy else None, cf)
                for t, st, (x, y, yaw), hy, cf in zip(self._alive, names, zip(*local),
                                                      self._has_yaw.tolist(), self._rule.confidence().tolist())]

    # -- one frame -------------------------------------------------------------------
    def step(self, detections: list[Detection], stamp: float, sensor_pose=None) -> list[Track]:
        c = self.config
        stamp = float(stamp)
        fixed = sensor_pose is not None
        if self._fixed_mode is None:
            self._fixed_mode = fixed
            self._accel = ((c.accel_std, c.yaw_accel_std) if fixed
                           else (c.sensor_frame_accel_std, c.sensor_frame_yaw_accel_std))
        elif fixed != self._fixed_mode:
            raise ConfigError("tracker: sensor_pose must be given at every step of a sequence or at none "
                              "(call reset() between sequences)")
        if self._last_stamp is not None and stamp < self._last_stamp:
            raise DatasetError(f"tracker: stamp {stamp:.6f} s is before the previous frame's "
                               f"{self._last_stamp:.6f} s")
        if self.newly_confirmed:
            self.newly_confirmed = []
        dt = 0.0 if self._last_stamp is None else stamp - self._last_stamp
        prev_pose = self._pose
        if fixed:
            if type(sensor_pose) is _ndarray and sensor_pose.shape == (3,) and sensor_pose.dtype.char == "d":
                px, py, pth = sensor_pose.tolist()   # what ego-motion gives: no conversion needed
            else:
                px, py, pth = np.asarray(sensor_pose, float).reshape(3).tolist()
            self._pose = (px, py, pth)
        self._last_stamp = stamp
        if len(detections) <= self.small_max and len(self._alive) <= self.small_max:
            out = self._step_small(detections, stamp, dt, prev_pose)
            if out is not None:
                return out

        z, has_yaw, score, all_yaw = self._measurements(detections)
        s = self._s
        n, m = s.shape[1], z.shape[1]

        if n and dt > 0:
            a, b = self._predict_operands(dt, n)
            sv = self._state_views(n, s)
            s = self._s = kalman.predict_affine(s, a, b, sv)
        else:
            sv = None   # s is updated where it is (no predict, or no tracks)
        if m and not n and self._mem.shape[1] and c.same_pallet_depth > 0:
            drop = self._inside_remembered(z)
            if drop is not None:
                z, has_yaw, score = z[:, ~drop], has_yaw[~drop], score[~drop]
                m = z.shape[1]
        gate = in_ring = cov = None
        if n and m:
            if self._face_gate:
                d2, e2, across2, gate, in_ring, cov = self._face_gate_terms(s, z, sv)
            else:
                d2, e2 = kalman.distances(s, z[0], z[1], c.pos_std ** 2)
            if c.same_pallet_depth > 0:
                # the usual frame (no detection in any footprint ring, no pallet remembered)
                # needs no call
                drop = (None if in_ring is False and not self._mem.shape[1]
                        else self._inside_confirmed(z, e2, in_ring))
                if drop is not None:
                    keep = ~drop
                    z, has_yaw, score = z[:, keep], has_yaw[keep], score[keep]
                    d2, e2 = d2[:, keep], e2[:, keep]
                    if self._face_gate:
                        across2, gate = across2[:, keep], gate[:, keep]
                    m = z.shape[1]
        if n and m:
            if gate is None:
                gate = (d2 <= self._gate_chi2) & (e2 <= self._gate_d2)
            if c.gate_across > 0:
                gate &= across2 <= c.gate_across ** 2
            conf = self._state == CONFIRMED if c.confirmed_first else None
            if conf is not None and conf.any() and not conf.all() and gate.any():
                rows, cols = self._assign_confirmed_first(d2, gate, conf)
            else:
                rows, cols = assign(d2, gate)
        else:
            rows = cols = np.zeros(0, np.intp)
        # the usual frame, every track read (rows are sorted: rows == arange(n)), takes
        # the path without masks: nothing can expire (expired None)
        if rows.size == n and n:
            # cols is rows: track k took detection k (`assign`); with m == n, z and score
            # are then in the tracks' order already
            in_order = cols is rows and m == n
            zc = z if in_order else z.take(cols, axis=1)   # take: a quarter of z[:, cols]'s cost
            if self._wide_r.shape[1] != n:
                self._wide_r = np.repeat(self._r, n, axis=1)
            if all_yaw and cov is not None:   # cov: every track had a yaw already
                self._update_remembering(s, zc, cov, sv)
            elif all_yaw:
                kalman.update(s, zc, None, self._wide_r)
                self._has_yaw.fill(True)
            else:
                hc = has_yaw[cols]
                kalman.update(s, zc, hc, self._wide_r)
                self._has_yaw |= hc
            self._last_read.fill(stamp)
            self._rule.observe(rows, score if in_order else score.take(cols), rows[:0])
            expired = None
        else:
            missed = np.ones(n, bool)
            if rows.size:
                s[:, rows] = kalman.update(s.take(rows, axis=1), z.take(cols, axis=1), has_yaw[cols], self._r)
                self._has_yaw[rows] |= has_yaw[cols]
                self._last_read[rows] = stamp
                missed[rows] = False
            self._rule.observe(rows, score[cols], np.nonzero(missed)[0] if rows.size < n else rows[:0])
            expired = missed & (stamp - self._last_read > c.timeout + _TIME_EPS) if rows.size < n else None

        if cols.size < m:  # births: a candidate from every detection no track took
            born = np.ones(m, bool)
            born[cols] = False
            k = self._birth(z[:, born], has_yaw[born], score[born], stamp) if born.any() else 0
            if k and expired is not None:
                expired = np.concatenate([expired, np.zeros(k, bool)])

        rejected = None
        if count_nonzero(self._state) < self._state.size:  # only candidates (state 0) are judged
            judged = self._state == CANDIDATE
            if expired is not None:   # an expired candidate dies as expired, unjudged
                judged &= ~expired
            # PENDING outside `judged`; None: nobody judged can be decided yet
            verdict = self._rule.verdict(judged)
            if verdict is not None:
                rejected = self._apply_verdict(verdict, stamp)
        return self._finish(stamp, expired, rejected, prev_pose)

    def _predict_operands(self, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The predict map A and its b spread to n columns, for a step of dt s (both kept:
        a fixed rate and a steady set of tracks reuse them)."""
        if dt != self._predict_dt:
            self._predict_dt, self._predict_ab = dt, kalman.predict_map(dt, *self._accel)
            self._wide_b = self._wide_b[:, :0]   # spread again below
        if self._wide_b.shape[1] != n:
            self._wide_b = np.repeat(self._predict_ab[1], n, axis=1)
        return self._predict_ab[0], self._wide_b

    def _apply_verdict(self, verdict: np.ndarray, stamp: float) -> np.ndarray | None:
        """Confirm the tracks the verdict (n,) accepts; returns the rejected mask (None:
        none rejected)."""
        accepted = verdict == ACCEPT
        rejected = verdict == REJECT
        if accepted.any():
            self._state[accepted] = CONFIRMED
            for i in np.nonzero(accepted)[0].tolist():
                t = self._alive[i]
                t.confirmed_stamp = stamp
                self.newly_confirmed.append(t)
        return rejected if rejected.any() else None

    def _finish(self, stamp, expired, rejected, prev_pose, rows=None) -> list[Track]:
        """The step's end, after the decision: log the live tracks, bury the dead ones
        (expired, rejected: (n,) bool or None), trim the history. rows: the live tracks'
        (x, y, yaw, has_yaw) lists when the caller has them (`_step_small`; new lists
        nothing changes after), logged as they are."""
        c = self.config
        ex = expired is not None and bool(count_nonzero(expired))
        if ex:
            keep = ~expired
            self._log.append((stamp, self._ids[keep], self._s[:3, keep], self._has_yaw[keep]))
        elif rows is not None:
            self._log.append((stamp, self._ids, rows[:3], rows[3]))
        else:
            self._log.append((stamp, self._ids, self._s[:3].copy(), self._has_yaw.copy()))
        if ex or rejected is not None:
            if expired is None:
                expired = np.zeros(self._state.size, bool)
            self._bury(expired & False if rejected is None else rejected, expired, prev_pose)
        keep_steps = c.history_frames
        if keep_steps and len(self._log) > 2 * keep_steps:  # trim in chunks: amortised O(1)
            drop = len(self._log) - keep_steps
            del self._log[:drop]
            self._log.offset += drop
        return list(self._alive)

    # -- a small frame in Python floats --------------------------------------------------
    # At a few tracks and detections (a run's usual frame: 0-4 of each) a step's cost is
    # NumPy's per-call overhead, some 120 calls of 0.5-1 us whatever the sizes, and a
    # detector run between two steps evicts that code from the caches (docs/tracking.md,
    # speed). `_step_small` does the same step on Python floats: the same IEEE operations
    # in the same order on the same values, so the same tracks bit for bit (tests run
    # both paths on the same streams). NumPy stays where Python's arithmetic would differ:
    # the two matrix products (BLAS fuses multiply-adds: the predict and the detections'
    # transform into the fixed frame are the very `np.dot` calls of the vector path) and
    # SPRT's log/log1p (`SPRTRule.read_llr_values`); cos and sin are the math module's,
    # which NumPy's float64 cos and sin equal (libm; the tests compare them, so a NumPy
    # whose SIMD cos differed would show). Rare parts call the vector code: a contested
    # assignment, the paper rule's confidence over a window of 8 or more, deaths (`_bury`).
    # A frame with more tracks or detections than `small_max` takes the vector path.

    def _small_measurements(self, detections):
        """(zx, zy, zyaw, has_yaw, score) of `_measurements` (its z rows, has_yaw and
        score) as sequences of Python floats and bools, or None when x, y or a score is
        NaN or a value is not a float (the vector path then takes the frame, with its
        conversions and errors)."""
        m = len(detections)
        if not m:
            return (), (), (), (), ()
        c = self.config
        fixed = self._pose is not None
        p = _PACKERS.get(4 * m) or _packer(4 * m)
        try:
            xs, ys, yaws, sc = zip(*map(_xyys, detections))
            if None in yaws:   # what np.fromiter makes of None (the vector path's conversion)
                yaws = [_NAN if v is None else v for v in yaws]
            vals = p.unpack(p.pack(*xs, *ys, *yaws, *sc))   # the floats `_doubles` gives
        except (struct.error, TypeError, ValueError, OverflowError, AttributeError):
            return None
        xs, ys, yaws, sc = vals[:m], vals[m:2 * m], vals[2 * m:3 * m], vals[-m:]
        if _isnan(sum(xs) + sum(ys) + sum(sc)):   # a NaN (or inf - inf): NaN rules are NumPy's
            return None
        if c.min_score > 0:
            keep = [j for j in range(m) if sc[j] >= c.min_score]
            if len(keep) < m:
                xs, ys, yaws, sc = ([u[j] for j in keep] for u in (xs, ys, yaws, sc))
                m = len(keep)
        if m > 1 and self._nms_radius > 0 and not spread_apart_values(list(ys), self._nms_radius):
            keep = nms_values(xs, ys, sc, self._nms_radius)
            if keep is not None and len(keep) < m:
                xs, ys, yaws, sc = ([u[j] for j in keep] for u in (xs, ys, yaws, sc))
                m = len(keep)
        hy = [not _isnan(u) for u in yaws]
        all_yaw = all(hy)
        yaw0 = yaws if all_yaw else [u if h else 0.0 for u, h in zip(yaws, hy)]
        if not fixed or not m:
            return xs, ys, yaw0, hy, sc
        # into the fixed frame by the vector path's 3 x 4 product on the same (4, m) values
        # (BLAS: fused multiply-adds, which Python's arithmetic cannot repeat); both
        # operands packed (cheaper than filling arrays), the same doubles
        px, py, pth = self._pose
        co, si = math.cos(pth), math.sin(pth)
        h = _frombuffer(_HOMOGENEOUS.pack(co, -si, 0.0, px, si, co, 0.0, py, 0.0, 0.0, 1.0, pth + math.pi),
                        float).reshape(3, 4)
        p = _PACKERS.get(4 * m) or _packer(4 * m)
        z = _dot(h, _frombuffer(p.pack(*xs, *ys, *yaw0, *((1.0,) * m)), float).reshape(4, m)).tolist()
        return z[0], z[1], [(u % _TWO_PI) - _PI for u in z[2]], hy, sc

    def _small_footprint(self, faces, zx, zy) -> list:
        """`_in_footprint` of the faces [(x, y, cos yaw, sin yaw), ...] for the points
        (zx[j], zy[j])."""
        c = self.config
        near, depth, half = -c.same_pallet_near, -c.same_pallet_depth, c.same_pallet_halfwidth
        out = [False] * len(zx)
        for fx, fy, nx, ny in faces:
            for j, (x, y) in enumerate(zip(zx, zy)):
                dx, dy = x - fx, y - fy
                along, lat = dx * nx + dy * ny, dy * nx - dx * ny
                if along <= near and along >= depth and abs(lat) <= half:
                    out[j] = True
        return out

    def _small_remembered(self, zx, zy) -> list | None:
        """`_inside_remembered` (with its pruning of the memory) for the points zx, zy."""
        if not self._mem.shape[1]:
            return None
        if self._mem_faces[0] is not self._mem:   # the memory's faces and stamps as floats
            fx, fy, fyaw = self._mem.tolist()
            self._mem_faces = (self._mem, [(x, y, math.cos(a), math.sin(a)) for x, y, a in zip(fx, fy, fyaw)],
                               self._mem_stamp.tolist())
        memory, now = self.config.same_pallet_memory, self._last_stamp
        live = [now - t <= memory for t in self._mem_faces[2]]
        if not all(live):
            keep = _array(live)
            self._mem, self._mem_stamp = self._mem[:, keep], self._mem_stamp[keep]
            if not any(live):
                return None
            self._mem_faces = (self._mem, [f for f, k in zip(self._mem_faces[1], live) if k],
                               [t for t, k in zip(self._mem_faces[2], live) if k])
        inside = self._small_footprint(self._mem_faces[1], zx, zy)
        return inside if any(inside) else None

    def _small_inside_confirmed(self, S, hy, state, zx, zy, e2, in_ring, cos_sin) -> list | None:
        """`_inside_confirmed` on the step's lists (S: the filter rows; cos_sin: the
        tracks' (cos yaw, sin yaw) when the gate has them, else None)."""
        remembered = self._small_remembered(zx, zy) if self._mem.shape[1] else None
        if in_ring is None:
            mid, half = self._ring_mid_f, self._ring_half_f
            in_ring = any(abs(e - mid) <= half for row in e2 for e in row)
        if not in_ring:
            return remembered
        if cos_sin is None:
            cos_sin = [(math.cos(a), math.sin(a)) for a in S[2]]
        faces = [(S[0][i], S[1][i], cs, sn) for i, (st, h, (cs, sn)) in enumerate(zip(state, hy, cos_sin))
                 if st == CONFIRMED and h]
        if not faces:
            return remembered
        inside = self._small_footprint(faces, zx, zy)
        if remembered is not None:
            inside = [a or b for a, b in zip(inside, remembered)]
        return inside if any(inside) else None

    def _step_small(self, detections, stamp: float, dt: float, prev_pose) -> list[Track] | None:
        """`step` after its checks, in Python floats (the block comment above); None when
        the detections need the vector path (`_small_measurements`)."""
        meas = self._small_measurements(detections)
        if meas is None:
            return None
        zx, zy, zyaw, dhy, sc = meas
        c = self.config
        n, m = self._s.shape[1], len(zx)
        if n and dt > 0:   # predict: the vector path's A s + b, the yaw wrapped in floats
            a, b = self._predict_operands(dt, n)
            s = _dot(a, self._s)
            _add(s, b, s)
            S = s.tolist()
            S[2] = [(v + _PI) % _TWO_PI - _PI for v in S[2]]
            s_changed = True
        elif not n and not m:
            return self._finish(stamp, None, None, prev_pose)
        else:
            S = self._s.tolist()
            if not math.isfinite(sum(S[2])):   # a newborn's inf yaw no predict has wrapped: math.cos
                return None                    # would raise where NumPy's cos gives NaN
            s_changed = False
        hy = self._has_yaw.tolist()
        state = self._state.tolist()
        if m and not n and self._mem.shape[1] and c.same_pallet_depth > 0:
            drop = self._small_remembered(zx, zy)
            if drop is not None:
                zx, zy, zyaw, dhy, sc = ([u[j] for j in range(m) if not drop[j]] for u in (zx, zy, zyaw, dhy, sc))
                m = len(zx)

        pairs = ()
        if n and m:
            d2, e2, a2, gate, in_ring, cos_sin = self._small_gate(S, hy, zx, zy)
            if c.same_pallet_depth > 0:
                drop = (None if in_ring is False and not self._mem.shape[1]
                        else self._small_inside_confirmed(S, hy, state, zx, zy, e2, in_ring, cos_sin))
                if drop is not None:
                    keep = [j for j in range(m) if not drop[j]]
                    zx, zy, zyaw, dhy, sc = ([u[j] for j in keep] for u in (zx, zy, zyaw, dhy, sc))
                    d2, e2, a2, gate = (None if t is None else [[row[j] for j in keep] for row in t]
                                        for t in (d2, e2, a2, gate))
                    m = len(keep)
        if n and m:
            if c.gate_across > 0:
                lim = c.gate_across ** 2
                gate = [[g and x <= lim for g, x in zip(gr, ar)] for gr, ar in zip(gate, a2)]
            pairs = [(i, j) for i, row in enumerate(gate) for j, g in enumerate(row) if g]
            rows_taken = {i for i, _ in pairs}
            taken = {j for _, j in pairs}
            conf_first = c.confirmed_first and pairs and CONFIRMED in state and CANDIDATE in state
            if conf_first or len(rows_taken) < len(pairs) or len(taken) < len(pairs):
                # a contest for a detection or a track: the vector path's assignment
                d2a, ga = _array(d2), _array(gate, bool)
                if conf_first:
                    rows, cols = self._assign_confirmed_first(d2a, ga, _array(state) == CONFIRMED)
                else:
                    rows, cols = assign(d2a, ga)
                pairs = list(zip(rows.tolist(), cols.tolist()))
                taken = set(cols.tolist())
        else:
            taken = ()
        born = [j for j in range(m) if j not in taken] if len(taken) < m else ()

        # update (`kalman.update` per read track and axis) and the decision rule's reads
        rule, sprt = self._rule, c.decision == "sprt"
        reads = rule.reads.tolist()
        if sprt:
            llr = rule.llr.tolist()
            llr_vals = rule.read_llr_values([sc[j] for _, j in pairs] + [sc[j] for j in born]) if pairs or born else ()
        else:
            ring, window = rule.ring.tolist(), rule.window
        in_place = not born   # the arrays keep their size: write the reads into them
        if pairs:
            s_changed = True
            r = self._r_f
            axes = [(S[ax], S[3 + ax], S[6 + ax], S[9 + ax], S[12 + ax], r[ax]) for ax in (0, 1, 2)]
            for q, (i, j) in enumerate(pairs):
                # per axis: S = p00 + r, K = [p00, p01] / S, the innovation (the yaw's
                # wrapped), then (I - KH) P (`kalman.update`)
                has = dhy[j]
                for ax, (pos, vel, c00, c01, c11, rv), zv in zip((0, 1, 2), axes, (zx[j], zy[j], zyaw[j])):
                    p00, p01 = c00[i], c01[i]
                    inn = p00 + rv
                    k0, k1 = p00 / inn, p01 / inn
                    nu = zv - pos[i]
                    if ax == 2:
                        if not has:   # a detection without yaw: its yaw gain is zeroed (k * False)
                            k0, k1 = k0 * 0.0, k1 * 0.0
                        nu = (nu + _PI) % _TWO_PI - _PI
                        pos[i] = (pos[i] + k0 * nu + _PI) % _TWO_PI - _PI
                    else:
                        pos[i] = pos[i] + k0 * nu
                    vel[i] = vel[i] + k1 * nu
                    c11[i] = c11[i] - k1 * p01
                    f = 1.0 - k0
                    c00[i], c01[i] = p00 * f, p01 * f
                if has and not hy[i]:
                    hy[i] = True
                    if in_place:
                        self._has_yaw[i] = True
                reads[i] += 1
                if sprt:
                    llr[i] = llr[i] + llr_vals[q]
                    if in_place:
                        rule.llr[i] = llr[i]
                else:
                    slot = (reads[i] - 1) % window
                    ring[i][slot] = sc[j]
                    if in_place:
                        rule.ring[i, slot] = sc[j]
                if in_place:
                    rule.reads[i] = reads[i]
            if len(pairs) == n:
                self._last_read.fill(stamp)
            else:
                for i, _ in pairs:
                    self._last_read[i] = stamp
        expired = None
        if len(pairs) < n:
            read = [False] * n
            for i, _ in pairs:
                read[i] = True
            if sprt:
                miss = rule.miss_llr
                for i in range(n):
                    if not read[i]:
                        llr[i] = llr[i] + miss
                        if in_place:
                            rule.llr[i] = llr[i]
            lim = c.timeout + _TIME_EPS
            lr = self._last_read.tolist()
            expired = [not read[i] and stamp - lr[i] > lim for i in range(n)]

        if born:   # `_birth` and `kalman.initial` in floats; the arrays rebuilt
            s_changed = True
            v0 = c.init_velocity_std if self._fixed_mode else c.sensor_frame_init_velocity_std
            pos_var, yaw_var, vel_var, rate_var = c.pos_std ** 2, c.yaw_std ** 2, v0 ** 2, c.init_yaw_rate_std ** 2
            k = len(born)
            for q, j in enumerate(born):
                h = dhy[j]
                col = (zx[j], zy[j], zyaw[j] if h else 0.0, 0.0, 0.0, 0.0, pos_var, pos_var,
                       yaw_var if h else math.pi ** 2, 0.0, 0.0, 0.0, vel_var, vel_var, rate_var)
                for row, v in zip(S, col):
                    row.append(v)
                hy.append(h)
                state.append(CANDIDATE)
                reads.append(1)
                if sprt:
                    llr.append(llr_vals[len(pairs) + q])
                else:
                    ring.append([sc[j]] + [0.0] * (window - 1))
            ids = list(range(self._next_id, self._next_id + k))
            self._ids = _concatenate([self._ids, _array(ids, np.int64)])
            self._state = _array(state, np.int8)
            self._has_yaw = _array(hy, bool)
            self._last_read = _concatenate([self._last_read, _array([stamp] * k)])
            rule.reads = _array(reads, np.int64)
            if sprt:
                rule.llr = _array(llr)
            else:
                rule.ring = _array(ring)
            first_log = self._log.offset + len(self._log)
            for q, tid in enumerate(ids):
                t = Track(self, tid, n + q, stamp, first_log)
                self._alive.append(t)
                self._all.append(t)
            self._next_id += k
            if expired is not None:
                expired += [False] * k
        if s_changed:   # a fresh C-contiguous (15, n) array, as the vector path keeps
            self._s = _fromiter(_flat(S), float, kalman.WIDTH * len(hy)).reshape(kalman.WIDTH, len(hy))

        rejected = None
        if CANDIDATE in state:   # only candidates are judged, an expired one dies unjudged
            judged = ([st == CANDIDATE for st in state] if expired is None
                      else [st == CANDIDATE and not e for st, e in zip(state, expired)])
            if sprt:
                upper, lower = rule.upper, rule.lower
                verdict = [(ACCEPT if v >= upper else REJECT if v <= lower else 0) if jd else 0
                           for v, jd in zip(llr, judged)]
                if any(verdict):
                    rejected = self._apply_verdict(_array(verdict, np.int8), stamp)
            else:
                mr = rule.min_reads
                enough = [jd and (rd >= mr if rule.inclusive else rd > mr) for jd, rd in zip(judged, reads)]
                if any(enough):
                    if window < 8:
                        # NumPy sums a row of fewer than 8 values left to right (its pairwise
                        # sum unrolls by 8): the same sum in floats; tests compare
                        verdict = []
                        for e, row, rd in zip(enough, ring, reads):
                            if not e:
                                verdict.append(0)
                                continue
                            total = 0.0
                            for v in row:
                                total += v
                            conf = total / min(rd, window)
                            verdict.append(ACCEPT if conf >= rule.accept else REJECT if conf <= rule.reject else 0)
                        if any(verdict):
                            rejected = self._apply_verdict(_array(verdict, np.int8), stamp)
                    else:
                        verdict = rule.verdict(_array(judged))   # NumPy's row sums
                        if verdict is not None:
                            rejected = self._apply_verdict(verdict, stamp)
        if expired is not None and any(expired):
            return self._finish(stamp, _array(expired), rejected, prev_pose)
        return self._finish(stamp, None, rejected, prev_pose, (S[0], S[1], S[2], hy))

    def _small_gate(self, S, hy, zx, zy):
        """(d2, e2, across2, gate, in_ring, cos_sin) as lists of rows (tracks) of
        `_face_gate_terms` (or of `kalman.distances` without the face gate). e2 only
        without the face gate (else None: nothing reads it there) and across2 only with
        `gate_across` (else None); in_ring None without the face gate and when
        same_pallet_depth is off; cos_sin: each track's (cos yaw, sin yaw) (None without
        the face gate)."""
        c = self.config
        pv = self._r_f[0]
        lim_e, lim_d = c.gate_distance ** 2, c.gate_chi2
        d2, gate = [], []
        xs, ys = S[0], S[1]
        if not self._face_gate:
            e2 = []
            for x, y, p0, p1 in zip(xs, ys, S[6], S[7]):
                px_, py_ = p0 + pv, p1 + pv
                rd, re, rg = [], [], []
                for u, w in zip(zx, zy):
                    dx, dy = u - x, w - y
                    dx2, dy2 = dx * dx, dy * dy
                    d, e = dx2 / px_ + dy2 / py_, dx2 + dy2
                    rd.append(d)
                    re.append(e)
                    rg.append(d <= lim_d and e <= lim_e)
                d2.append(rd)
                e2.append(re)
                gate.append(rg)
            return d2, e2, None, gate, None, None
        slide = self._slide_var_f
        all_yaw = all(hy)
        ring = c.same_pallet_depth > 0
        mid, half = self._ring_mid_f, self._ring_half_f
        a2 = [] if c.gate_across > 0 else None
        in_ring = False
        cos_sin = []
        for x, y, yaw, p0, h in zip(xs, ys, S[2], S[6], hy):
            cs, sn = math.cos(yaw), math.sin(yaw)
            cos_sin.append((cs, sn))
            p = p0 + pv
            w1 = 1.0 / (p + (slide if all_yaw or h else 0.0))
            w0 = 1.0 / p - w1
            rd, rg = [], []
            ra = None if a2 is None else []
            for u, w in zip(zx, zy):
                dx, dy = u - x, w - y
                ac = dx * cs + dy * sn
                ac2 = ac * ac
                e = dx * dx + dy * dy
                d = ac2 * w0 + e * w1
                rd.append(d)
                rg.append(e <= lim_e and d <= lim_d)
                if ring and abs(e - mid) <= half:
                    in_ring = True
                if ra is not None:   # a2 *= has_yaw when some track has none (no face line)
                    ra.append(ac2 if all_yaw else ac2 * (1.0 if h else 0.0))
            d2.append(rd)
            gate.append(rg)
            if a2 is not None:
                a2.append(ra)
        return d2, None, a2, gate, (in_ring if ring else None), cos_sin

    def _measurements(self, detections):
        """(z (3, m) in the tracking frame, has_yaw (m,), score (m,), every detection has a
        yaw) after the score threshold and non-maximum suppression."""
        c = self.config
        if not detections:
            return np.zeros((3, 0)), np.zeros(0, bool), np.zeros(0), True
        # rows x, y, yaw, [1,] score (yaw None -> nan). With a sensor pose, the row of ones
        # of the homogeneous transform below is built here too (cheaper than filling a
        # NumPy row, and the score then needs no copy)
        m = len(detections)
        v = [d.x for d in detections]
        v += [d.y for d in detections]
        v += [d.yaw for d in detections]
        fixed = self._pose is not None
        if fixed:
            v += [1.0] * m
        v += [d.score for d in detections]
        a = _doubles(v).reshape(-1, m)
        if c.min_score > 0:
            a = a[:, a[-1] >= c.min_score]
        # NMS; the usual frame (no two detections near each other, by their y alone) skips it
        if a.shape[1] > 1 and self._nms_radius > 0 and not spread_apart(a[1], self._nms_radius):
            keep = nms_rows(a, a[-1], self._nms_radius)
            if keep is not None and keep.size < a.shape[1]:
                a = a[:, keep]
        has_yaw = a[2] == a[2]  # not NaN
        all_yaw = count_nonzero(has_yaw) == has_yaw.size
        if not all_yaw:
            a[2, ~has_yaw] = 0.0
        if not fixed or not a.shape[1]:
            return a[:3], has_yaw, a[-1], all_yaw
        px, py, pth = self._pose
        co, si = math.cos(pth), math.sin(pth)
        # one 3 x 4 product on homogeneous columns: half the time of a rotation, then a
        # translation, and far less than per-row arithmetic at 20 detections. The matrix
        # is refilled in place (cheaper than a new array); np.dot: the same BLAS gemm as @
        # (identical results), less dispatch; 0-d operands: cheaper than floats
        h = self._homogeneous   # [[co, -si, 0, px], [si, co, 0, py], [0, 0, 1, pth + pi]]
        h[0, 0] = h[1, 1] = co
        h[0, 1], h[1, 0], h[0, 3], h[1, 3], h[2, 3] = -si, si, px, py, pth + math.pi
        z = _dot(h, a[:4])
        yaw = z[2]
        _remainder(yaw, TWO_PI_0D, yaw)
        _subtract(yaw, PI_0D, yaw)
        return z, has_yaw, a[4], all_yaw

    @staticmethod
    def _assign_confirmed_first(d2, gate, conf) -> tuple[np.ndarray, np.ndarray]:
        """Confirmed tracks take their detections first, candidates share the rest
        (rows sorted, as `assign` returns them)."""
        ci, ki = np.nonzero(conf)[0], np.nonzero(~conf)[0]
        r1, c1 = assign(d2[ci], gate[ci])
        free = np.ones(d2.shape[1], bool)
        free[c1] = False
        fi = np.nonzero(free)[0]
        r2, c2 = assign(d2[np.ix_(ki, fi)], gate[np.ix_(ki, fi)]) if fi.size else (c1[:0], c1[:0])
        rows = np.concatenate([ci[r1], ki[r2]])
        cols = np.concatenate([c1, fi[c2]])
        order = np.argsort(rows, kind="stable")
        return rows[order], cols[order]

    def _state_views(self, n, s) -> kalman.StateViews:
        """Where this step's predict writes: of the two `kalman.StateViews` kept for n
        tracks, the one that is not s (the last step's). A dozen track counts is a long
        run's lot; more: start again."""
        pair = self._state_bufs.get(n)
        if pair is None:
            if len(self._state_bufs) >= 64:
                self._state_bufs.clear()
            pair = self._state_bufs[n] = (kalman.StateViews(np.empty((kalman.WIDTH, n))),
                                          kalman.StateViews(np.empty((kalman.WIDTH, n))))
        return pair[1] if pair[0].s is s else pair[0]

    def _face_gate_terms(self, s, z, sv=None):
        """(d2, e2, across2, gate, in_ring, cov) of the face gate between the tracks s
        (15, n) and the measurements z (3, m): the distances (n, m) of
        `kalman.face_distances`, the gate (n, m), whether some pair lies in the footprint
        ring of `_inside_confirmed` (None when same_pallet_depth is off), and `cov`, what
        `_update_remembering` needs (None: update as usual).

        The covariance rows of the tracks never depend on the measurements, only on dt,
        on which tracks are read and on R; at a steady rate they settle on a fixed point
        or a two-step cycle, bit for bit (`bench`: after about 40 frames). So the terms
        derived from the predicted covariance alone (the gate's weights, the Kalman gain,
        the updated covariance) are kept for the last two predicted covariances seen and
        reused when the bytes are the same again: the same operations on the same values
        give the same results."""
        n = s.shape[1]
        # kept only while every track has a yaw (then the weights use one slide variance)
        key = (s[6:15] if sv is None else sv.cov).tobytes() if count_nonzero(self._has_yaw) == n else None
        hit = None
        if key is not None:
            for entry in self._cov_memo:
                if entry[0] == key:
                    hit = entry
                    break
        if hit is not None:
            w, innovation_var = hit[1], None
        else:
            if self._wide_r.shape[1] != n:
                self._wide_r = np.repeat(self._r, n, axis=1)
            innovation_var = s[6:9] + self._wide_r   # p00 + R: S of the update, p + pos_var of the gate
            w = kalman.face_weights(innovation_var[0], self._has_yaw, self._slide_var)
        g = self._gate_buffers(n, z.shape[1])
        if sv is None:
            kalman.face_distances_rows(s[0:2], s[2], w, z, g.fb)
        else:
            kalman.face_distances_rows(sv.xy, sv.yaw, w, z, g.fb)
        if g.ring is not None:
            # the footprint ring test of `_inside_confirmed` in the spare row: e2, d2 and it
            # are adjacent rows, compared with their three limits in one call
            _subtract(g.fb.e2, self._ring_mid, g.ring)
            _abs(g.ring, g.ring)
            _less_equal(g.compared, g.limits, g.within)
            in_ring = bool(count_nonzero(g.within_ring))   # a bool: the step tests `is False`
        else:
            _less_equal(g.compared, g.limits, g.within)
            in_ring = None
        gate = _logical_and(g.within_e2, g.within_d2, g.gate)
        a2 = g.fb.a2
        if key is None:  # tracks without yaw have no face line: across 0
            a2 *= self._has_yaw[:, None]
        cov = None if key is None else (key, w, innovation_var, hit)
        return g.fb.d2, g.fb.e2, a2, gate, in_ring, cov

    def _gate_buffers(self, n, m) -> "_GateBuffers":
        """The face gate's buffers for n tracks and m detections, kept per shape (a long
        run sees a few dozen shapes at most; more: start again)."""
        g = self._gate_bufs.get((n, m))
        if g is None:
            if len(self._gate_bufs) >= 64:
                self._gate_bufs.clear()
            g = self._gate_bufs[(n, m)] = _GateBuffers(n, m, self._face_limits, self.config.same_pallet_depth > 0)
        return g

    def _update_remembering(self, s, zc, cov, sv=None) -> None:
        """The Kalman update of every track (in place), each read by a detection with a
        yaw, with the gain and covariance remembered for this predicted covariance
        (`_face_gate_terms`), or computed and remembered. sv: s's views, if it has them."""
        key, w, innovation_var, hit = cov
        if hit is not None:
            kalman.update_with_gain(s, zc, hit[2], hit[3], sv)
            return
        k = kalman.gain(s, innovation_var)
        kalman.update_with_gain(s, zc, k, None, sv)
        if len(self._cov_memo) == 2:   # a fixed point needs one, a two-step cycle two
            del self._cov_memo[0]
        self._cov_memo.append((key, w, k, s[6:15].copy()))

    def _inside_confirmed(self, z, e2, in_ring=None) -> np.ndarray | None:
        """(m,) bool: detection j (tracking frame) lies in the footprint of a live
        confirmed track with a yaw: between `same_pallet_near` and `same_pallet_depth`
        behind its face and within `same_pallet_halfwidth` of its centre line; None when
        none does. `e2` (n, m): squared distances, for a cheap first rejection (`in_ring`:
        its result when the caller has it)."""
        remembered = self._inside_remembered(z) if self._mem.shape[1] else None
        if in_ring is None:
            ring = e2 - self._ring_mid
            np.abs(ring, out=ring)
            in_ring = count_nonzero(ring <= self._ring_half) > 0
        # the usual frame: every detection at its own track's face, none in any ring
        if not in_ring:
            return remembered
        conf = (self._state == CONFIRMED) & self._has_yaw
        if not conf.any():
            return remembered
        inside = self._in_footprint(self._s[:3, conf], z)
        if remembered is not None:
            inside |= remembered
        return inside if inside.any() else None

    def _in_footprint(self, faces: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """(m,) bool: point j of pts (2+, m) lies in the footprint of one of the faces
        (3, k) (x, y, yaw of the face normal): between `same_pallet_near` and
        `same_pallet_depth` behind it, within `same_pallet_halfwidth` of its centre line."""
        c = self.config
        nx, ny = np.cos(faces[2])[:, None], np.sin(faces[2])[:, None]
        dx, dy = pts[0][None, :] - faces[0][:, None], pts[1][None, :] - faces[1][:, None]
        along, lat = dx * nx + dy * ny, dy * nx - dx * ny
        return ((along <= -c.same_pallet_near) & (along >= -c.same_pallet_depth)
                & (np.abs(lat) <= c.same_pallet_halfwidth)).any(axis=0)

    def _inside_remembered(self, z) -> np.ndarray | None:
        """(m,) bool: detection j lies in the footprint of a pallet confirmed earlier whose
        track has expired less than `same_pallet_memory` s ago (fixed frame only: there a
        pallet stays where it was seen); None when none does."""
        if not self._mem.shape[1]:
            return None
        live = self._last_stamp - self._mem_stamp <= self.config.same_pallet_memory
        if not live.all():
            self._mem, self._mem_stamp = self._mem[:, live], self._mem_stamp[live]
            if not live.any():
                return None
        inside = self._in_footprint(self._mem, z)
        return inside if inside.any() else None

    def _birth(self, z, has_yaw, score, stamp) -> int:
        c = self.config
        k = z.shape[1]
        v0 = c.init_velocity_std if self._fixed_mode else c.sensor_frame_init_velocity_std
        cols = kalman.initial(z, has_yaw, c.pos_std, c.yaw_std, v0, c.init_yaw_rate_std)
        n = self._s.shape[1]
        self._s = np.concatenate([self._s, cols], axis=1)
        ids = np.arange(self._next_id, self._next_id + k, dtype=np.int64)
        self._ids = np.concatenate([self._ids, ids])
        self._has_yaw = np.concatenate([self._has_yaw, has_yaw])
        self._state = np.concatenate([self._state, np.zeros(k, np.int8)])
        self._last_read = np.concatenate([self._last_read, np.full(k, stamp)])
        self._rule.add(score)
        first_log = self._log.offset + len(self._log)
        for j, tid in enumerate(ids.tolist()):
            t = Track(self, tid, n + j, stamp, first_log)
            self._alive.append(t)
            self._all.append(t)
        self._next_id += k
        return k

    def _local_poses(self) -> np.ndarray:
        """(3, n) live tracks' poses in the sensor frame of the last step."""
        f = self._s[:3]
        if self._pose is None:
            return f.copy()
        px, py, pth = self._pose
        co, si = math.cos(pth), math.sin(pth)
        dx, dy = f[0] - px, f[1] - py
        return np.stack([co * dx + si * dy, -si * dx + co * dy, wrap_angle(f[2] - pth)])

    def _read(self, col: int, key: str):
        """One live track's value (what `Track`'s properties return)."""
        if key == "state":
            return _STATE_NAMES[int(self._state[col])]
        if key == "confidence":
            return self._rule.confidence_of(col)
        if key == "last_stamp":
            return self._last_stamp
        if key == "last_read_stamp":
            return float(self._last_read[col])
        if key == "reads":
            return int(self._rule.reads[col])
        fx, fy, fyaw = self._s[:3, col].tolist()
        if key == "fixed":
            return (fx, fy, fyaw)
        x, y, yaw = _to_sensor(fx, fy, fyaw, self._pose)
        return (x, y, yaw if self._has_yaw[col] else None)

    def _freeze(self, col: int) -> dict:
        """{key: self._read(col, key) for key in _FIELDS}, reading the column once."""
        fx, fy, fyaw = self._s[:3, col].tolist()
        x, y, yaw = _to_sensor(fx, fy, fyaw, self._pose)
        return {"state": _STATE_NAMES[int(self._state[col])], "confidence": self._rule.confidence_of(col),
                "last_stamp": self._last_stamp, "last_read_stamp": float(self._last_read[col]),
                "reads": int(self._rule.reads[col]), "fixed": (fx, fy, fyaw),
                "local": (x, y, yaw if self._has_yaw[col] else None)}

    def _bury(self, rejected, expired, prev_pose) -> None:
        """Freeze the tracks that died this step and drop their columns."""
        prev = self._log[-2] if len(self._log) >= 2 else None
        for i in np.nonzero(rejected | expired)[0].tolist():
            t = self._alive[i]
            frozen = self._freeze(i)
            frozen["state"] = "rejected" if rejected[i] else "expired"
            if expired[i]:  # its last live step was the previous one: its values there
                stamp, ids, fixed, hy = prev
                j = int(np.searchsorted(ids, t.id))
                f = (float(fixed[0][j]), float(fixed[1][j]), float(fixed[2][j]))
                x, y, yaw = _to_sensor(*f, prev_pose)
                frozen.update(last_stamp=stamp, fixed=f, local=(x, y, yaw if hy[j] else None))
                t._last_log = self._log.offset + len(self._log) - 2
            else:
                frozen["last_stamp"] = self._last_stamp
                t._last_log = self._log.offset + len(self._log) - 1
            t._frozen = frozen
        if self.config.same_pallet_memory > 0 and self._fixed_mode:
            gone = expired & (self._state == CONFIRMED) & self._has_yaw
            if gone.any():  # their poses at their last live step (the log's previous entry)
                stamp, ids, fixed, _ = prev
                j = np.searchsorted(ids, self._ids[gone])
                self._mem = np.concatenate([self._mem, np.asarray(fixed)[:, j]], axis=1)
                self._mem_stamp = np.concatenate([self._mem_stamp, np.full(j.size, stamp)])
        keep = ~(rejected | expired)
        self._s, self._ids, self._has_yaw = self._s[:, keep], self._ids[keep], self._has_yaw[keep]
        self._state, self._last_read = self._state[keep], self._last_read[keep]
        self._rule.keep(keep)
        self._alive = [t for t, k in zip(self._alive, keep.tolist()) if k]
        for j, t in enumerate(self._alive):
            t._col = j
        cap = self.config.dead_tracks_kept
        if cap and len(self._all) - len(self._alive) > 2 * cap:  # trim in chunks: amortised O(1)
            alive = {id(t) for t in self._alive}
            dead = [t for t in self._all if id(t) not in alive][-cap:]
            keep_ids = {id(t) for t in dead} | alive
            self._all = [t for t in self._all if id(t) in keep_ids]
