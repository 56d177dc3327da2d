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
"""

from __future__ import annotations

import functools

import numpy as np

from .params import G

Q_DIAG = np.array([0.1] * 3 + [1.0] * 3 + [0.01] * 3)
R_DIAG = np.array([0.01] * 6)
_Q = np.diag(Q_DIAG)
_G_Z = np.array([0.0, 0.0, G])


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


def kf_init(p_rtk: np.ndarray, v_rtk: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Initial estimate and covariance (eq. 10).

    Args:
        p_rtk: (N, 3) first RTK position.
        v_rtk: (N, 3) first RTK velocity.
        ts: process period, s.

    Returns:
        (x (N, 9), P (N, 9, 9)).
    """
    n = len(p_rtk)
    x = np.zeros((n, 9))
    x[:, 0:3], x[:, 3:6] = p_rtk, v_rtk
    _, b = kf_matrices(ts)
    p0 = b @ np.eye(3) @ b.T
    return x, np.repeat(p0[None], n, axis=0)


def kf_predict(x: np.ndarray, p: np.ndarray, accel_body: np.ndarray, rot: np.ndarray, ts: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Process update (eqs. 7-8) with the IMU.

    Args:
        x: (N, 9) estimate.
        p: (N, 9, 9) covariance.
        accel_body: (N, 3) accelerometer reading a_IMU, body frame, m/s^2.
        rot: (N, 3, 3) body-to-show rotation from the attitude estimate.
        ts: period, s.

    Returns:
        Predicted (x, P).
    """
    a, b = kf_matrices(ts)
    u = (rot @ accel_body[:, :, None])[:, :, 0] - _G_Z
    x = x @ a.T + u @ b.T
    p = a @ p @ a.T + _Q
    return x, p


def kf_update(x: np.ndarray, p: np.ndarray, y: np.ndarray, rows: np.ndarray, r_diag: np.ndarray,
              mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measurement update on the drones in `mask`.

    Args:
        x: (N, 9) estimate.
        p: (N, 9, 9) covariance.
        y: (N, m) measurements.
        rows: (m,) which state each measurement observes (rows of C).
        r_diag: (m,) measurement noise variances.
        mask: (N,) bool, drones that have this measurement now.

    Returns:
        Updated (x, P).
    """
    if not mask.any():
        return x, p
    c = np.zeros((len(rows), 9))
    c[np.arange(len(rows)), rows] = 1.0
    xs, ps = x[mask], p[mask]
    s = c @ ps @ c.T + np.diag(r_diag)
    k = ps @ c.T @ np.linalg.inv(s)
    innov = y[mask] - xs @ c.T
    xs = xs + np.einsum("nij,nj->ni", k, innov)
    ikc = np.eye(9) - k @ c
    # Joseph form: keeps P symmetric and positive definite in floating point.
    ps = ikc @ ps @ np.swapaxes(ikc, 1, 2) + k @ np.diag(r_diag) @ np.swapaxes(k, 1, 2)
    x, p = x.copy(), p.copy()
    x[mask], p[mask] = xs, ps
    return x, p
