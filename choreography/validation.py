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


def measure_dynamics(breaks: np.ndarray, coeffs: np.ndarray, airborne: tuple[float, float],
                     samples_per_piece: int = 9, block: int = 64) -> Dynamics:
    """Peak speeds, acceleration, jerk, altitude and bounds of a fleet.

    Args:
        breaks: (K+1,) float64 shared breaks, s.
        coeffs: (C, K, N, 3) float64 PPoly coefficients (highest power first), m.
        airborne: (t0, t1) window, s, in which the minimum altitude is taken
            (between take-off and landing).
        samples_per_piece: evaluation points per piece, endpoints included.
        block: drones per vectorised block.

    Returns:
        The peaks.
    """
    order, n_pieces, n, _ = coeffs.shape
    h = np.diff(breaks)
    u = np.linspace(0.0, 1.0, samples_per_piece)
    tau = u[:, None] * h[None, :]                      # (m, K)
    times = breaks[None, :-1] + tau                    # (m, K)
    powers = tau[..., None] ** np.arange(order)        # (m, K, C): tau^p
    rev = coeffs[::-1]                                 # rev[p] multiplies tau^p
    derivs = [rev]
    for _ in range(3):
        prev = derivs[-1]
        d = np.zeros_like(prev)
        d[:-1] = prev[1:] * np.arange(1, order)[:, None, None, None]
        derivs.append(d)
    in_air = (times >= airborne[0] - 1e-9) & (times <= airborne[1] + 1e-9)

    best = {k: (-np.inf, (0, 0.0)) for k in ("xy", "up", "down", "acc", "jerk")}
    min_alt = (np.inf, (0, 0.0))
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    per_xy = np.zeros(n)
    per_acc = np.zeros(n)
    for b0 in range(0, n, block):
        b1 = min(n, b0 + block)
        p, v, a, j = (np.einsum("mkc,ckbx->mkbx", powers, d[:, :, b0:b1, :]) for d in derivs)
        sxy = np.hypot(v[..., 0], v[..., 1])
        acc = np.linalg.norm(a, axis=-1)
        jer = np.linalg.norm(j, axis=-1)
        for key, arr in (("xy", sxy), ("up", v[..., 2]), ("down", -v[..., 2]), ("acc", acc), ("jerk", jer)):
            idx = np.unravel_index(int(np.argmax(arr)), arr.shape)
            if arr[idx] > best[key][0]:
                best[key] = (float(arr[idx]), (b0 + int(idx[2]), float(times[idx[0], idx[1]])))
        z = np.where(in_air[..., None], p[..., 2], np.inf)
        idx = np.unravel_index(int(np.argmin(z)), z.shape)
        if z[idx] < min_alt[0]:
            min_alt = (float(z[idx]), (b0 + int(idx[2]), float(times[idx[0], idx[1]])))
        lo = np.minimum(lo, p.reshape(-1, 3).min(axis=0))
        hi = np.maximum(hi, p.reshape(-1, 3).max(axis=0))
        per_xy[b0:b1] = sxy.max(axis=(0, 1))
        per_acc[b0:b1] = acc.max(axis=(0, 1))
    return Dynamics(
        speed_xy=max(best["xy"][0], 0.0), where_speed_xy=best["xy"][1],
        speed_up=max(best["up"][0], 0.0), where_speed_up=best["up"][1],
        speed_down=max(best["down"][0], 0.0), where_speed_down=best["down"][1],
        accel=best["acc"][0], where_accel=best["acc"][1],
        jerk=best["jerk"][0], where_jerk=best["jerk"][1],
        min_altitude=min_alt[0], where_min_altitude=min_alt[1],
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
