"""The paper's 9-state Kalman filter (section 2, eqs. 3-10), vectorised over a fleet.

State x = [p, v, b_a] (position, velocity, accelerometer bias). The paper
writes it in NED; here the same equations run in the show frame (z up), so
gravity enters as -g e_z. Process model (eqs. 7-8) at T_s = 1 / 50 s from the
IMU:

    x(k+1) = A x(k) + B (u(k) + w(k)),  u = R a_IMU - g e_z,
    A = [[I, T_s I, 0], [0, I, T_s I], [0, 0, I]],  B = [0; T_s I; 0]

and measurement model (eqs. 5-6) at 10 Hz from RTK: y = C x + v, C = [I 0 0; 0 I 0].
Design parameters (eq. 9-10): Q = diag(0.1 I, 1 I, 0.01 I), R = 0.01 I6.
Q is applied as the state noise of the prediction (P <- A P A^T + Q);
eq. 10 writes P(0) = B Q B^T, whose dimensions only agree with Q's velocity
block, so P(0) = B diag(1, 1, 1) B^T; x(-1) = [p_RTK(0), v_RTK(0), 0].
Position-only updates (the backup GPS, the barometer) use the matching rows
of C with their own noise.

Three departures from the paper, each because the real sensors demand it:

- Noise from the sensors, not the paper's Q and R. With Q = diag(0.1, 1,
  0.01) per 20 ms step and R = 0.01 the steady gain on position is about
  0.98: the filter passes every RTK fix, noise and outliers included, straight
  through. `filter_noise` derives Q from the IMU's noise, the attitude
  error and the bias drift, and R from the RTK receiver's noise, so the
  filter averages RTK and the IMU as eq. 3 intends.
- Innovation gating: an update whose normalised innovation squared
  y~^T S^-1 y~ exceeds the chi-square quantile of its dimension at
  p = 0.001 (`CHI2_GATE`: 22.46 for six measurements, 16.27 for three) is
  rejected (a wrong fix). The caller counts rejections in a row
  (`detection.GpsMonitor`).
- Multipath: a fix taken as current carries the latency's bias (about -v L),
  which the gate excuses by widening R with v^2 L^2, wide enough at 2-3 m/s
  to let a 0.5 m jump through. A jump is a step in the fix sequence that the
  estimate did not make (`fix_steps`, where that bias cancels); the caller
  rejects the fixes from such a step until the sequence steps back.
- Latency: an RTK fix describes the vehicle `rtk_latency_s` ago, so its
  innovation is taken against the estimate of that instant (kept by the
  caller) and the correction applied to the present estimate (the standard
  stored-state approximation).

On the ground (motors off) a zero-velocity update (`ZUPT_STD_MPS`) holds
the velocity at zero, so the filter, not the truth, keeps a parked drone's
estimate still.
"""

from __future__ import annotations

import functools

import numpy as np

from ._masks import all_, any_
from .params import G

Q_DIAG = np.array([0.1] * 3 + [1.0] * 3 + [0.01] * 3)
"""The paper's Q (eq. 9), kept for reference and the tests that compare against it."""
R_DIAG = np.array([0.01] * 6)
"""The paper's R (eq. 9)."""
CHI2_GATE = {1: 10.83, 3: 16.27, 6: 22.46}
"""Chi-square quantiles at p = 0.001 by measurement dimension: the innovation gate."""
ZUPT_STD_MPS = 0.02
"""Standard deviation of the zero-velocity pseudo-measurement on the ground, m/s."""
_G_Z = np.array([0.0, 0.0, G])
_DIAG9 = np.arange(9)


def filter_noise(accel_noise: float, attitude_noise_rad: float, bias_walk: float, rtk_pos: tuple[float, float],
                 rtk_vel: float, ts: float, model_accel: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Q and R diagonals from the sensors' noise.

    Args:
        accel_noise: accelerometer white noise per sample, m/s^2.
        attitude_noise_rad: attitude estimate noise, rad (tilts g into the horizontal).
        bias_walk: accelerometer bias random walk, m/s^2/sqrt(s).
        rtk_pos: RTK position noise (horizontal, vertical), m.
        rtk_vel: RTK velocity noise, m/s.
        ts: process period, s.
        model_accel: acceleration the process model does not explain (attitude calibration error, vibration,
            the latency approximation), m/s^2.

    Returns:
        (q (9,), r (6,)): state noise per step and RTK measurement variances.
    """
    sigma_a = float(np.sqrt(accel_noise ** 2 + (G * attitude_noise_rad) ** 2 + model_accel ** 2))
    q_v = (sigma_a * ts) ** 2
    q = np.array([q_v * ts * ts / 4] * 3 + [q_v] * 3 + [bias_walk ** 2 * ts] * 3)
    h, v = rtk_pos
    # R at twice the receiver's noise: the fix's latency is compensated only approximately.
    r = np.array([(2 * h) ** 2, (2 * h) ** 2, (2 * v) ** 2] + [(2 * rtk_vel) ** 2] * 3)
    return q, r


@functools.lru_cache(maxsize=8)
def kf_matrices(ts: float) -> tuple[np.ndarray, np.ndarray]:
    """A (9, 9) and B (9, 3) of eq. 8 for sampling period ts (cached: read-only arrays)."""
    a = np.eye(9)
    a[0:3, 3:6] = ts * np.eye(3)
    a[3:6, 6:9] = ts * np.eye(3)
    b = np.zeros((9, 3))
    b[3:6] = ts * np.eye(3)
    a.flags.writeable = b.flags.writeable = False
    return a, b


def kf_init(p_rtk: np.ndarray, v_rtk: np.ndarray, ts: float, p0_diag: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """Initial estimate and covariance (eq. 10): x(-1) from the first RTK fix.

    Args:
        p_rtk: (N, 3) first RTK position.
        v_rtk: (N, 3) first RTK velocity.
        ts: process period, s.
        p0_diag: (9,) initial variances (None: the paper's P(0) = B B^T, which leaves the position and
            the bias with no uncertainty at all).

    Returns:
        (x (N, 9), P (N, 9, 9)).
    """
    n = len(p_rtk)
    x = np.zeros((n, 9))
    x[:, 0:3], x[:, 3:6] = p_rtk, v_rtk
    if p0_diag is None:
        _, b = kf_matrices(ts)
        p0 = b @ np.eye(3) @ b.T
    else:
        p0 = np.diag(p0_diag)
    return x, np.repeat(p0[None], n, axis=0)


def kf_predict(x: np.ndarray, p: np.ndarray, accel_body: np.ndarray, rot: np.ndarray, ts: float,
               q_diag: np.ndarray = Q_DIAG) -> tuple[np.ndarray, np.ndarray]:
    """Process update (eqs. 7-8) with the IMU.

    Args:
        x: (N, 9) estimate.
        p: (N, 9, 9) covariance.
        accel_body: (N, 3) accelerometer reading a_IMU, body frame, m/s^2.
        rot: (N, 3, 3) body-to-show rotation from the attitude estimate.
        ts: period, s.
        q_diag: (9,) state noise per step (default the paper's).

    Returns:
        Predicted (x, P).
    """
    a, b = kf_matrices(ts)
    if len(x) == 1:                   # one drone (a live process): the state on floats, P as one matrix
        return _predict_one(x, p, accel_body, rot, ts, q_diag, a)
    # u = R a_IMU - g e_z - b_a: the bias state is subtracted through A's coupling (eq. 8, in the show frame).
    u = (rot @ accel_body[:, :, None])[:, :, 0] - _G_Z
    x = x @ a.T + u @ b.T
    p = a @ p @ a.T
    p[:, _DIAG9, _DIAG9] += q_diag
    return x, p


def _predict_one(x: np.ndarray, p: np.ndarray, accel_body: np.ndarray, rot: np.ndarray, ts: float,
                 q_diag: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # `kf_predict` for one drone: A x + B u written out (p += T v, v += T (u + b)), then A P A^T + Q.
    (r0, r1, r2), = rot.tolist()
    fx, fy, fz = accel_body[0].tolist()
    px, py, pz, vx, vy, vz, bx, by, bz = x[0].tolist()
    ux = r0[0] * fx + r0[1] * fy + r0[2] * fz
    uy = r1[0] * fx + r1[1] * fy + r1[2] * fz
    uz = r2[0] * fx + r2[1] * fy + r2[2] * fz - G
    xn = np.array([[px + ts * vx, py + ts * vy, pz + ts * vz, vx + ts * (ux + bx), vy + ts * (uy + by),
                    vz + ts * (uz + bz), bx, by, bz]])
    pn = a @ p[0] @ a.T
    pn[_DIAG9, _DIAG9] += q_diag
    return xn, pn[None]


def kf_update(x: np.ndarray, p: np.ndarray, y: np.ndarray, rows: np.ndarray, r_diag: np.ndarray,
              mask: np.ndarray, *, gate: float | None = None, x_then: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Measurement update on the drones in `mask`.

    Args:
        x: (N, 9) estimate.
        p: (N, 9, 9) covariance.
        y: (N, m) measurements.
        rows: (m,) which state each measurement observes (rows of C).
        r_diag: (m,) measurement noise variances, or (N, m) per drone.
        mask: (N,) bool, drones that have this measurement now.
        gate: reject a drone's update when its normalised innovation squared exceeds this (None: take all).
        x_then: (N, 9) the estimate at the instant the measurement describes (None: now).

    Returns:
        Updated (x, P). With a gate, use `kf_update_gated` to learn which were taken.
    """
    return kf_update_gated(x, p, y, rows, r_diag, mask, gate=gate, x_then=x_then)[:2]


def kf_update_gated(x: np.ndarray, p: np.ndarray, y: np.ndarray, rows: np.ndarray, r_diag: np.ndarray,
                    mask: np.ndarray, *, gate: float | None = None, x_then: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`kf_update` that also says which drones' measurements were taken.

    Args:
        x: (N, 9) estimate.
        p: (N, 9, 9) covariance.
        y: (N, m) measurements.
        rows: (m,) which state each measurement observes.
        r_diag: (m,) or (N, m) measurement noise variances.
        mask: (N,) bool, drones that have this measurement now.
        gate: normalised-innovation-squared threshold (None: take all).
        x_then: (N, 9) the estimate at the instant the measurement describes (None: now).

    Returns:
        (x, P, taken): taken (N,) bool is mask and inside the gate.
    """
    if not any_(mask):
        return x, p, mask.copy()
    # C selects states: P C^T is P's columns `rows`, C P C^T their rows too, K C is K in those columns.
    rows = np.asarray(rows)
    m = len(rows)
    every = bool(all_(mask))
    xs, ps = (x, p) if every else (x[mask], p[mask])
    r_full = np.asarray(r_diag, dtype=float)
    r_rows = np.broadcast_to(r_full if every or r_full.ndim == 1 else r_full[mask], (len(xs), m))
    ph = ps[:, :, rows]                                            # P C^T, (n, 9, m)
    s = ph[:, rows, :]                                             # C P C^T (a copy: fancy indexing)
    s[:, np.arange(m), np.arange(m)] += r_rows
    s_inv = np.linalg.inv(s)
    then = x_then if x_then is not None else x
    innov = (y if every else y[mask]) - (then if every else then[mask])[:, rows]
    taken = mask.copy()
    if gate is not None:
        nis = np.einsum("ni,nij,nj->n", innov, s_inv, innov)
        ok = nis <= gate
        taken[mask] = ok
        if not all_(ok):
            if not any_(ok):
                return x, p, taken
            xs, ps, ph, innov, s_inv, r_rows = xs[ok], ps[ok], ph[ok], innov[ok], s_inv[ok], r_rows[ok]
    k = ph @ s_inv                                                 # (n, 9, m)
    xs = xs + np.einsum("nij,nj->ni", k, innov)
    ikc = np.broadcast_to(np.eye(9), ps.shape).copy()
    ikc[:, :, rows] -= k
    # Joseph form: keeps P symmetric and positive definite in floating point.
    ps = ikc @ ps @ np.swapaxes(ikc, 1, 2) + (k * r_rows[:, None, :]) @ np.swapaxes(k, 1, 2)
    if all_(taken):
        return xs, ps, taken
    x, p = x.copy(), p.copy()
    x[taken], p[taken] = xs, ps
    return x, p, taken



def nis(d: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalised squares d^T cov^-1 d per drone: (N, m) differences, (N, m, m) covariances -> (N,)."""
    sol = np.linalg.solve(cov, d[:, :, None])[:, :, 0]
    return np.einsum("ni,ni->n", d, sol)


def fix_steps(y: np.ndarray, y_prev: np.ndarray, x: np.ndarray, x_prev: np.ndarray) -> np.ndarray:
    """How much each RTK position fix moved beyond what the estimate moved since the previous fix.

    The paper's filter takes each fix as current (eqs. 5-10), so the fix of a moving drone, `L` old,
    sits about v L behind it: a bias, not noise, that an innovation gate can only excuse by widening
    (R + v^2 L^2 lets a 0.5 m multipath jump through at 2-3 m/s). Between two fixes that bias hardly
    changes (both are L old), so a multipath jump shows as a step in this difference, at its start and
    at its end, whatever the speed.

    Args:
        y, y_prev: (N, 3) this fix's and the previous fix's position, m.
        x, x_prev: (N, 3) the estimate now and just after the previous fix, m.

    Returns:
        (N, 3) the unexplained step, m.
    """
    return (y - y_prev) - (x - x_prev)
