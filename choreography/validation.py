"""Measurements of compiled trajectories against the vehicle limits.

Peaks are taken over every polynomial piece at `samples_per_piece` evenly
spaced local times, endpoints included. For the compiler's straight legs on a
ruckig progress this is exact: along a leg, speed is |d| s'(t) and s'' is
linear within each constant-jerk phase, so speed and acceleration peak at
phase boundaries, and jerk is constant per phase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Dynamics:
    """Fleet-wide peaks, each with (drone index from 0, show time s) where it occurs."""

    speed_xy: float
    where_speed_xy: tuple[int, float]
    speed_up: float
    where_speed_up: tuple[int, float]
    speed_down: float
    where_speed_down: tuple[int, float]
    accel: float
    where_accel: tuple[int, float]
    jerk: float
    where_jerk: tuple[int, float]
    min_altitude: float
    """Lowest altitude inside the `airborne` window, m."""
    where_min_altitude: tuple[int, float]
    bounds_min: tuple[float, float, float]
    bounds_max: tuple[float, float, float]
    per_drone_speed_xy: np.ndarray
    """(N,) peak horizontal speed of each drone, m/s."""
    per_drone_accel: np.ndarray
    """(N,) peak acceleration of each drone, m/s^2."""


def _falling(p: np.ndarray, d: int) -> np.ndarray:
    """p (p - 1) ... (p - d + 1): the factor d derivatives put on tau^p (0 where d > p)."""
    out = np.ones(len(p))
    for q in range(d):
        out = out * (p - q)
    return out


def measure_dynamics(breaks: np.ndarray, coeffs: np.ndarray, airborne: tuple[float, float],
                     samples_per_piece: int = 9, block: int = 1 << 18) -> Dynamics:
    """Peak speeds, acceleration, jerk, altitude and bounds of a fleet.

    The samples of piece k are at tau = u h_k for fractions u in [0, 1] shared by every piece, so with
    each coefficient of power p scaled by h_k^(p - d), the d-th derivative at all of them is one matrix
    product: sum_p p!/(p - d)! u^(p - d) (c_p h_k^(p - d)) (an `einsum`, which stays on one core where a
    BLAS product may spin up threads that cost more CPU time than they save on a shared machine).

    Args:
        breaks: (K+1,) float64 shared breaks, s.
        coeffs: (C, K, N, 3) float64 PPoly coefficients (highest power first), m.
        airborne: (t0, t1) window, s, in which the minimum altitude is taken
            (between take-off and landing).
        samples_per_piece: evaluation points per piece, endpoints included.
        block: values per vectorised block (pieces are taken in runs of about block / (samples x N x 3)).

    Returns:
        The peaks; where one is reached more than once, at the earliest piece, then sample, then the
        lowest drone.
    """
    order, n_pieces, n, _ = coeffs.shape
    h = np.diff(breaks)
    u = np.linspace(0.0, 1.0, samples_per_piece)
    times = breaks[:-1, None] + h[:, None] * u[None, :]                # (K, m)
    power = np.arange(order - 1, -1, -1)                               # of each coefficient
    in_air = ((times >= airborne[0] - 1e-9) & (times <= airborne[1] + 1e-9)).T[..., None]     # (m, K, 1)
    # Component-major, so that each axis of a block is one contiguous (m, kb, N) array.
    flat = np.ascontiguousarray(coeffs.transpose(0, 3, 1, 2))          # (C, 3, K, N)
    keys = ("xy", "up", "down", "acc", "jerk", "alt")
    best = {k: (-np.inf, (0, 0, 0)) for k in keys}
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    per_xy = np.zeros(n)
    per_acc = np.zeros(n)
    step = max(1, block // (samples_per_piece * n * 3))
    for k0 in range(0, n_pieces, step):
        k1 = min(n_pieces, k0 + step)
        c = flat[:, :, k0:k1]                                          # (C, 3, kb, N)

        def at(d: int) -> np.ndarray:                                  # (m, 3, kb, N): the d-th derivative
            p = power[: order - d]
            basis = _falling(p, d) * u[:, None] ** (p - d)             # (m, C - d)
            scaled = c[: order - d] * (h[None, k0:k1] ** (p[:, None] - d))[:, None, :, None]
            return np.einsum("mc,cx->mx", basis, scaled.reshape(order - d, -1)).reshape(-1, 3, k1 - k0, n)

        pos = at(0)
        lo = np.minimum(lo, pos.min(axis=(0, 2, 3)))
        hi = np.maximum(hi, pos.max(axis=(0, 2, 3)))
        low = np.where(in_air[:, k0:k1], -pos[:, 2], -np.inf)         # the lowest altitude as a peak of -z
        v = at(1)
        sxy = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
        per_xy = np.maximum(per_xy, sxy.max(axis=(0, 1)))
        a = at(2)
        acc = np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2])
        per_acc = np.maximum(per_acc, acc.max(axis=(0, 1)))
        j = at(3)
        jer = np.sqrt(j[:, 0] * j[:, 0] + j[:, 1] * j[:, 1] + j[:, 2] * j[:, 2])
        for key, arr in zip(keys, (sxy, v[:, 2], -v[:, 2], acc, jer, low)):
            top = arr.max()
            if top < best[key][0]:
                continue
            m_i, k_i, b_i = np.nonzero(arr == top)
            first = np.lexsort((b_i, m_i, k_i))[0]
            where = (k0 + int(k_i[first]), int(m_i[first]), int(b_i[first]))
            if top > best[key][0] or where < best[key][1]:
                best[key] = (float(top), where)

    def peak(key: str) -> tuple[float, tuple[int, float]]:
        value, (k, m, b) = best[key]
        return value, ((b, float(times[k, m])) if np.isfinite(value) else (0, 0.0))

    (xy, w_xy), (up, w_up), (down, w_down) = peak("xy"), peak("up"), peak("down")
    (acc_top, w_acc), (jerk_top, w_jerk), (alt, w_alt) = peak("acc"), peak("jerk"), peak("alt")
    return Dynamics(
        speed_xy=max(xy, 0.0), where_speed_xy=w_xy,
        speed_up=max(up, 0.0), where_speed_up=w_up,
        speed_down=max(down, 0.0), where_speed_down=w_down,
        accel=acc_top, where_accel=w_acc,
        jerk=jerk_top, where_jerk=w_jerk,
        min_altitude=-alt, where_min_altitude=w_alt,
        bounds_min=tuple(float(x) for x in lo), bounds_max=tuple(float(x) for x in hi),
        per_drone_speed_xy=per_xy, per_drone_accel=per_acc,
    )


def limit_excesses(dyn: Dynamics, limits: tuple[float, float, float, float, float], rel_tol: float
                   ) -> list[tuple[str, float, float, int, float]]:
    """The peaks of `dyn` over their limits.

    Args:
        dyn: measured peaks.
        limits: (horizontal speed, climb rate, descent rate, acceleration, jerk) limits, SI units.
        rel_tol: relative allowance over a limit before it counts (rounding of the fit).

    Returns:
        (label, peak, limit, drone index from 0, show time s) per exceeded limit, in that order.
    """
    peaks = (("horizontal speed", dyn.speed_xy, dyn.where_speed_xy), ("climb rate", dyn.speed_up, dyn.where_speed_up),
             ("descent rate", dyn.speed_down, dyn.where_speed_down), ("acceleration", dyn.accel, dyn.where_accel),
             ("jerk", dyn.jerk, dyn.where_jerk))
    return [(label, value, limit, drone, t) for (label, value, (drone, t)), limit in zip(peaks, limits)
            if value > limit * (1 + rel_tol) + 1e-9]
