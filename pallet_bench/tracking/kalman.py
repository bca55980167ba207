"""The per-track Kalman filter, run for all tracks at once.

State per track, in the tracking frame (the fixed odometry/map frame, or the sensor
frame when there is no ego-motion): ``[x, y, yaw, vx, vy, vyaw]``, a constant-velocity
model with piecewise-constant white acceleration noise (filterpy's
`Q_discrete_white_noise`). A static pallet is the normal case (velocity near zero); the
velocity states let a track follow a pallet that is moved while in view and, without
ego-motion, a pallet that moves through the sensor frame because the vehicle drives.
Measurements are ``[x, y, yaw]``; a detection without yaw updates position only. Yaw
innovations are wrapped to [-pi, pi) and the yaw state is kept wrapped.

Why not one `filterpy.kalman.KalmanFilter` per track: filterpy costs tens of
microseconds per call, the tracker must step 20 tracks in about 0.1 ms. The model is
filterpy's (F, Q, H, diagonal R, a diagonal initial P), and with it the 6 x 6 covariance
never couples the axes: F, Q, H and R act on each (position, velocity) pair of x, y and
yaw separately. So each track's covariance is exactly three symmetric 2 x 2 blocks, and
the filter runs as scalar formulas over (3, tracks) arrays; tests check it against one
filterpy `KalmanFilter` per track, step by step (filterpy's Joseph-form update).

All tracks' filter state is one float array of shape (15, n), one column per track
(rows contiguous, so each quantity of all tracks is one fast slice): rows ``0:3``
position [x, y, yaw], ``3:6`` velocity, then the covariance blocks per axis: ``6:9``
var(position), ``9:12`` cov(position, velocity), ``12:15`` var(velocity).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

POS, VEL, P00, P01, P11 = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
WIDTH = 15
_TWO_PI = 2 * np.pi
# The same constants as 0-d arrays: a ufunc takes one at about half the overhead of a
# Python float (no scalar conversion); the values, hence the results, are the same.
PI_0D, TWO_PI_0D, ONE_0D = np.array(np.pi), np.array(_TWO_PI), np.array(1.0)
try:  # the C function np.count_nonzero(a) calls (axis None) without its Python dispatch layer:
    # about 0.15 us against 0.6 us, and the tracker counts several times per frame
    from numpy._core.multiarray import count_nonzero
except ImportError:  # NumPy 1.x
    count_nonzero = np.count_nonzero
# The per-frame NumPy functions as globals: an attribute of the numpy module is looked up the
# slow way at every use (about 26 ns against 6 ns for a global; a tracker step makes ~80
# NumPy calls)
_add, _subtract, _multiply, _divide, _remainder = np.add, np.subtract, np.multiply, np.divide, np.remainder
_cos, _sin = np.cos, np.sin
# np.dot's C function without its __array_function__ dispatch (a Python call; about 0.2 us)
_dot = getattr(np.dot, "_implementation", np.dot)


def wrap(a):
    """Angles to [-pi, pi) (pallet.wrap_angle without its asarray, for speed)."""
    return (a + np.pi) % _TWO_PI - np.pi


def wrap_in_place(a: np.ndarray) -> None:
    """`a[...] = wrap(a)`, the same three operations without temporaries (a per-call
    cost: the filter wraps three times per step)."""
    _add(a, PI_0D, a)   # out positional: cheaper than out= (no keyword parsing)
    _remainder(a, TWO_PI_0D, a)
    _subtract(a, PI_0D, a)


def transition(dt: float) -> np.ndarray:
    """F (6, 6) of the full model: constant velocity over dt seconds."""
    f = np.eye(6)
    f[0, 3] = f[1, 4] = f[2, 5] = dt
    return f


@lru_cache(maxsize=64)
def _unit_q(dt: float) -> np.ndarray:
    from filterpy.common import Q_discrete_white_noise

    # the 2 x 2 block [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] of one axis, unit variance
    return Q_discrete_white_noise(dim=2, dt=dt, var=1.0)


def process_noise(dt: float, accel_std: float, yaw_accel_std: float) -> np.ndarray:
    """Q (6, 6) of the full model, ordered [x, y, yaw, vx, vy, vyaw]."""
    q = np.zeros((6, 6))
    for axis, sd in enumerate((accel_std, accel_std, yaw_accel_std)):
        b = _unit_q(round(float(dt), 9)) * sd * sd
        q[axis, axis], q[axis, axis + 3] = b[0, 0], b[0, 1]
        q[axis + 3, axis], q[axis + 3, axis + 3] = b[1, 0], b[1, 1]
    return q


@lru_cache(maxsize=64)
def _predict_map(dt: float, accel_std: float, yaw_accel_std: float) -> tuple[np.ndarray, np.ndarray]:
    """(A (15, 15), b (15, 1)): the predict step is affine in the filter columns,
    s' = A s + b, with per axis pos' = pos + dt vel, p00' = p00 + 2 dt p01 + dt^2 p11 + q00,
    p01' = p01 + dt p11 + q01, p11' = p11 + q11 (F P F^T + Q of the 2 x 2 block)."""
    q = _unit_q(dt)
    var = np.array([accel_std, accel_std, yaw_accel_std]) ** 2
    a = np.eye(WIDTH)
    b = np.zeros((WIDTH, 1))
    for i in range(3):
        a[i, 3 + i] = dt
        a[6 + i, 9 + i] = 2 * dt
        a[6 + i, 12 + i] = dt * dt
        a[9 + i, 12 + i] = dt
        b[6 + i, 0], b[9 + i, 0], b[12 + i, 0] = q[0, 0] * var[i], q[0, 1] * var[i], q[1, 1] * var[i]
    return a, b


def initial(z: np.ndarray, has_yaw: np.ndarray, pos_std: float, yaw_std: float,
            vel_std: float, yaw_rate_std: float) -> np.ndarray:
    """Filter columns (15, k) for new tracks started at measurements z (3, k), at rest
    with an uncertain velocity; where a measurement has no yaw the yaw starts at 0 with a
    variance of pi^2 (unknown)."""
    k = z.shape[1]
    s = np.zeros((WIDTH, k))
    s[POS] = z
    s[2] = np.where(has_yaw, z[2], 0.0)
    s[6] = s[7] = pos_std ** 2
    s[8] = np.where(has_yaw, yaw_std ** 2, np.pi ** 2)
    s[12] = s[13] = vel_std ** 2
    s[14] = yaw_rate_std ** 2
    return s


def predict_map(dt: float, accel_std: float, yaw_accel_std: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of `predict` for this dt (cached; the tracker keeps the last one)."""
    return _predict_map(round(float(dt), 9), float(accel_std), float(yaw_accel_std))


def predict(s: np.ndarray, dt: float, accel_std: float, yaw_accel_std: float) -> np.ndarray:
    """Every column of s (15, n) predicted dt seconds ahead (a new array)."""
    return predict_affine(s, *predict_map(dt, accel_std, yaw_accel_std))


class StateViews:
    """One contiguous filter array s (15, n), the row views of it the predict and the
    update use, and the update's scratch: the tracker predicts into one of two of these
    per track count, alternately, instead of into a new array (at 20 tracks creating a
    view or an array costs about a fifth of a NumPy operation)."""

    __slots__ = ("s", "xy", "yaw", "pos", "pos_vel", "cov", "nu2", "nu", "nu_yaw", "nu_copy", "k_nu")

    def __init__(self, s: np.ndarray):
        n = s.shape[1]
        self.s = s
        b = s.reshape(5, 3, n)   # position, velocity, p00, p01, p11 blocks
        self.xy, self.yaw, self.pos, self.pos_vel, self.cov = s[0:2], s[2], b[0], b[0:2], s[6:15]
        # the innovation twice, for the position and the velocity gain: K nu is then one
        # same-shape product (broadcasting nu over K's two halves costs more than the copy)
        self.nu2 = np.empty((2, 3, n))
        self.nu, self.nu_copy = self.nu2[0], self.nu2[1]
        self.nu_yaw = self.nu[2]
        self.k_nu = np.empty((2, 3, n))


def predict_affine(s: np.ndarray, a: np.ndarray, b: np.ndarray, out: StateViews | None = None) -> np.ndarray:
    """s' = A s + b with its yaw row wrapped: a new array, or written into out.s (which
    must not be s) and returned. One matrix product for all tracks: cheaper than the
    dozen row operations it stands for. b may be (15, 1) or already spread to s's width
    (no broadcast: cheaper, the same sums)."""
    if out is None:
        s = _dot(a, s)   # the same BLAS gemm as a @ s (identical results), less dispatch
        s += b
        wrap_in_place(s[2])
        return s
    _dot(a, s, out.s)   # the same gemm, into out's memory
    _add(out.s, b, out.s)
    wrap_in_place(out.yaw)
    return out.s


def update(s: np.ndarray, z: np.ndarray, has_yaw: np.ndarray | None, r: np.ndarray) -> np.ndarray:
    """Columns s (15, k) updated with measurements z (3, k) of noise variances r (3, 1)
    (or spread to (3, k): no broadcast, cheaper); columns without yaw (has_yaw False)
    update position only (has_yaw None: every column has one). Works in place and
    returns s.

    Per axis (H = [1, 0]): S = p00 + r, K = [p00, p01] / S, and P' = (I - KH) P, i.e.
    p00' = (1 - k0) p00, p01' = (1 - k0) p01, p11' = p11 - k1 p01. For this optimal gain
    that is algebraically filterpy's Joseph form (I - KH) P (I - KH)^T + K R K^T, at a
    third of the operations; the tests compare the two."""
    if not s.flags.c_contiguous:  # the blocks below are views of a contiguous s
        s[...] = update(np.ascontiguousarray(s), z, has_yaw, r)
        return s
    k = gain(s, s[P00] + r)
    if has_yaw is not None and count_nonzero(has_yaw) < has_yaw.size:
        k[:, 2] *= has_yaw
    return update_with_gain(s, z, k)


def gain(s: np.ndarray, innovation_var: np.ndarray) -> np.ndarray:
    """K (2, 3, k) = [p00, p01] / S of a contiguous s (15, k), S (3, k) = p00 + r:
    k[0] = k0, k[1] = k1 of every axis (`update`)."""
    return s[6:12].reshape(2, 3, s.shape[1]) / innovation_var


def update_with_gain(s: np.ndarray, z: np.ndarray, k: np.ndarray, covariance: np.ndarray | None = None,
                     views: StateViews | None = None) -> np.ndarray:
    """`update` of a contiguous s (15, k) with its gain k (2, 3, k) given (`gain`), in place.
    `covariance` (9, k): the covariance rows this update gives, when known (the tracker
    remembers them: the same predicted covariance and R give the same K and P'); None:
    computed. `views`: s's `StateViews` when there is one (no views to make)."""
    if views is not None:
        _subtract(z, views.pos, views.nu)
        wrap_in_place(views.nu_yaw)
        views.nu_copy[...] = views.nu
        _multiply(k, views.nu2, views.k_nu)
        _add(views.pos_vel, views.k_nu, views.pos_vel)
        wrap_in_place(views.yaw)
        if covariance is not None:
            views.cov[...] = covariance
            return s
    else:
        # s as (5, 3, k): position, velocity, p00, p01, p11 blocks; pairs of blocks that
        # get the same operation (pos/vel += K nu, p00/p01 *= 1 - k0) take one call each:
        # the cost here is per call, not per element
        b = s.reshape(5, 3, s.shape[1])
        nu = z - b[0]
        wrap_in_place(nu[2])
        b[0:2] += k * nu
        wrap_in_place(b[0, 2])
        if covariance is not None:
            s[6:15] = covariance
            return s
    b = s.reshape(5, 3, s.shape[1])
    b[4] -= k[1] * b[3]
    b[2:4] *= ONE_0D - k[0]
    return s


def distances(s: np.ndarray, zx: np.ndarray, zy: np.ndarray, pos_var: float) -> tuple[np.ndarray, np.ndarray]:
    """(d2, e2): squared Mahalanobis and squared Euclidean distances (n, m) between
    the n predicted track positions of s (15, n) and m measured positions zx, zy (m,);
    S is diagonal because the axes never couple."""
    dx = zx[None, :] - s[0, :, None]
    dy = zy[None, :] - s[1, :, None]
    dx2, dy2 = dx * dx, dy * dy
    return dx2 / (s[6, :, None] + pos_var) + dy2 / (s[7, :, None] + pos_var), dx2 + dy2


def face_distances(s: np.ndarray, has_yaw: np.ndarray, zx: np.ndarray, zy: np.ndarray, pos_var: float,
                   slide_var: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(d2, e2, across2) (n, m) like `distances`, in each track's face frame: for a track
    with a yaw, S gains `slide_var` along its face line (S = P + pos_var I + v t t^T, t
    the face's unit tangent), so a detection slid sideways along the face is nearer in
    Mahalanobis terms than one off the face by as much; `across2` is the squared distance
    of the detection from the track's face line (0 for tracks without yaw).

    The x and y blocks of every track's covariance are equal (same start, same process
    noise, same measurement noise: P_xy = p I), so in the face frame S = diag(p + r,
    p + r + v) and d2 = across^2 / (p + r) + along^2 / (p + r + v)."""
    de, a2 = face_distances_z(s, has_yaw, np.stack([zx, zy]), pos_var, slide_var)
    return de[0], de[1], a2


def face_weights(p: np.ndarray, has_yaw: np.ndarray, slide_var) -> np.ndarray:
    """(2, n) [1/p - 1/(p + v), 1/(p + v)] of `face_distances` per track, p = position
    variance + pos_var (n,), v = slide_var for a track with a yaw, 0 without."""
    v = slide_var if count_nonzero(has_yaw) == has_yaw.size else np.where(has_yaw, slide_var, 0.0)
    w = np.empty((2, p.shape[0]))
    _add(p, v, w[1])
    _divide(ONE_0D, w[1], w[1])
    _divide(ONE_0D, p, w[0])
    _subtract(w[0], w[1], w[0])
    return w


# rows of the (FACE_ROWS, n, m) buffer of `face_distances_rows`: dx, dy, a2 adjacent (squared
# in one call), then e2 (a2, e2 weighted in one), d2 and the spare (e2, d2, spare compared
# in one by the tracker)
A2_ROW, E2_ROW, D2_ROW, SPARE_ROW = 8, 9, 10, 11
FACE_ROWS = 14


class FaceBuffers:
    """The arrays `face_distances_rows` writes for n tracks and m measurements, and their
    row views, made once per shape: at 20 x 20 creating a view or an empty array costs
    about a fifth of a NumPy operation, and the step would make some twenty of them."""

    __slots__ = ("t", "t_xy", "t_cos", "t_sin", "t_w", "t_spread", "t_w_spread", "w", "buf", "tt", "tt_xy",
                 "tt_cs", "tt_w", "d", "d0", "d1", "d_a2", "ca", "ca0", "ca1", "a2", "e2", "d2", "spare", "a2e2")

    def __init__(self, n: int, m: int):
        # per track: x, y, cos(yaw), sin(yaw), 1 / p - 1 / (p + v), 1 / (p + v)
        t = self.t = np.empty((6, n))
        self.t_xy, self.t_cos, self.t_sin, self.t_w = t[0:2], t[2], t[3], t[4:6]
        self.t_spread, self.t_w_spread = t[0:4, :, None], t[4:6, :, None]
        self.w = None   # the weights array spread into tt_w (the same array: not spread again)
        buf = self.buf = np.empty((FACE_ROWS, n, m))
        self.tt, self.tt_xy, self.tt_cs, self.tt_w = buf[0:4], buf[0:2], buf[2:4], buf[4:6]
        self.d, self.d0, self.d1, self.d_a2 = buf[6:8], buf[6], buf[7], buf[6:A2_ROW + 1]
        self.a2, self.e2, self.d2, self.spare = buf[A2_ROW], buf[E2_ROW], buf[D2_ROW], buf[SPARE_ROW]
        self.a2e2 = buf[A2_ROW:E2_ROW + 1]
        self.ca, self.ca0, self.ca1 = buf[12:14], buf[12], buf[13]


def face_distances_rows(xy: np.ndarray, yaw: np.ndarray, w: np.ndarray, z: np.ndarray,
                        fb: FaceBuffers | None = None) -> FaceBuffers:
    """`face_distances` of the tracks at xy (2, n) (rows 0:2 of the filter columns), yaw
    (n,) (row 2) with `face_weights` w (2, n) and the measurements z (2+, m) (rows x, y,
    ...), written into fb (new buffers when None) and
    returned: fb.a2 (not yet zeroed for tracks without yaw), fb.e2, fb.d2, rows A2_ROW,
    E2_ROW, D2_ROW of fb.buf, and fb.spare (SPARE_ROW) free for the caller (the tracker's
    footprint-ring test: e2, d2 and it are then three adjacent rows, compared with their
    limits in one call). fb keeps the spread of the weights while w is the same array (w
    must not change in place).

    At tracker sizes (20 x 20) the cost is per NumPy call, and an operation that
    broadcasts a (n, 1) or (1, m) operand costs 3-5 times a same-shape one; so the
    per-track terms and the detections' positions are each spread to (n, m) once, by a
    copy, and everything after is same-shape, pairs of rows taking one call (the same
    operations on the same values as the formulas in `face_distances`' docstring; a sum
    of two products in either order is the same float)."""
    if fb is None:
        fb = FaceBuffers(xy.shape[1], z.shape[1])
    fb.t_xy[...] = xy
    _cos(yaw, fb.t_cos)
    _sin(yaw, fb.t_sin)
    fb.tt[...] = fb.t_spread
    if w is not fb.w:   # the tracker passes its remembered weights (`face_weights`) again and again
        fb.t_w[...] = w
        fb.tt_w[...] = fb.t_w_spread
        fb.w = w
    d, ca, d_a2 = fb.d, fb.ca, fb.d_a2
    d[...] = z[:2, None, :]
    _subtract(d, fb.tt_xy, d)           # d[0] = dx, d[1] = dy
    _multiply(d, fb.tt_cs, ca)
    _add(fb.ca0, fb.ca1, fb.a2)         # across: dx cos + dy sin, off the face line
    _multiply(d_a2, d_a2, d_a2)         # dx^2, dy^2, across^2
    _add(fb.d0, fb.d1, fb.e2)
    # along^2 = e2 - a2: d2 = a2 / p + (e2 - a2) / (p + v) = a2 (1/p - 1/(p + v)) + e2 / (p + v)
    _multiply(fb.a2e2, fb.tt_w, ca)
    _add(fb.ca0, fb.ca1, fb.d2)
    return fb


def face_distances_z(s: np.ndarray, has_yaw: np.ndarray, z: np.ndarray, pos_var: float,
                     slide_var: float) -> tuple[np.ndarray, np.ndarray]:
    """(de, across2): `face_distances` of the measurements z (2+, m) (rows x, y, ...),
    with d2 and e2 stacked as de (2, n, m) (de[0] = d2, de[1] = e2)."""
    fb = face_distances_rows(s[0:2], s[2], face_weights(s[6] + pos_var, has_yaw, slide_var), z)
    a2 = fb.a2
    if count_nonzero(has_yaw) < has_yaw.size:
        a2 *= has_yaw[:, None]
    return np.stack([fb.d2, fb.e2]), a2


def covariance(col: np.ndarray) -> np.ndarray:
    """The full 6 x 6 covariance of one track's filter column (15,) (tests, inspection)."""
    p = np.zeros((6, 6))
    for a in range(3):
        p[a, a], p[a, a + 3] = col[6 + a], col[9 + a]
        p[a + 3, a], p[a + 3, a + 3] = col[9 + a], col[12 + a]
    return p
