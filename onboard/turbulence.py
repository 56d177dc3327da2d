"""Low-altitude Dryden turbulence (MIL-F-8785C, MIL-HDBK-1797 section 3.7), vectorised over a fleet.

Below 1000 ft the model gives, with h the altitude and W20 the mean wind at
20 ft (6 m), in feet as the standard writes it:

    L_w = h,   L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,   sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4

and the velocity spectra, with V the airspeed through the frozen turbulence
field and T = L / V,

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + T_u s)
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) T_v s) / (1 + T_v s)^2     (w likewise)

u runs along the mean wind, v across it (horizontal), w up. The u filter is
a first-order Markov process, discretised exactly. The v and w filters are
two cascaded lags z1' = (eta - z1) / T, z2' = (z1 - z2) / T read out as
sqrt(3) z1 + (1 - sqrt(3)) z2, which is (1 + sqrt(3) T s) / (1 + T s)^2 of
eta; its output variance is S0 / T for white eta of two-sided density S0,
so S0 = sigma^2 T gives the standard's variance.

Each drone meets its own realisation (the fleet's drones are a few metres
apart against L_u of about 130 m at show height, so the real field is
correlated across them: independent draws are the harsher case for their
separation).
"""

from __future__ import annotations

import math

import numpy as np

FT = 0.3048
"""Metres per foot."""
MIN_ALTITUDE_M = 3.0
"""Altitude below which the length scales are held (the standard's model is not meant for the last 10 ft)."""
MIN_AIRSPEED_MPS = 0.5
"""Airspeed floor: a drone hovering in still air still moves through its own wake."""
_SQ3 = math.sqrt(3.0)


def dryden_scales(h_m: np.ndarray, w20_mps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Length scales and intensities of the low-altitude model.

    Args:
        h_m: (N,) altitude, m.
        w20_mps: mean wind speed at 6 m (20 ft), m/s.

    Returns:
        (L_uv (N,) m, L_w (N,) m, sigma_uv (N,) m/s, sigma_w (N,) m/s).
    """
    h_ft = np.maximum(h_m, MIN_ALTITUDE_M) / FT
    k = 0.177 + 0.000823 * h_ft
    l_w = h_ft * FT
    l_uv = l_w / k ** 1.2
    sigma_w = np.full_like(l_w, 0.1 * w20_mps)
    return l_uv, l_w, sigma_w / k ** 0.4, sigma_w


def dryden_step(state: np.ndarray, h_m: np.ndarray, airspeed_mps: np.ndarray, w20_mps: float, dt: float,
                noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Advance the turbulence filters by dt.

    Args:
        state: (N, 5) filter states [u, z1_v, z2_v, z1_w, z2_w], m/s.
        h_m: (N,) altitude, m.
        airspeed_mps: (N,) speed through the air mass, m/s.
        w20_mps: mean wind at 6 m, m/s (0: no turbulence).
        dt: step, s.
        noise: (N, 3) standard normal draws.

    Returns:
        (new state (N, 5), gust (N, 3) [along the wind, across it, up] m/s).
    """
    if len(state) == 1:               # one drone (a live process): the same filters on floats
        return _dryden_one(state[0].tolist(), float(h_m[0]), float(airspeed_mps[0]), w20_mps, dt, noise[0].tolist())
    l_uv, l_w, s_uv, s_w = dryden_scales(h_m, w20_mps)
    v = np.maximum(airspeed_mps, MIN_AIRSPEED_MPS)
    t_uv, t_w = l_uv / v, l_w / v
    out = state.copy()
    a = np.exp(-dt / t_uv)
    out[:, 0] = a * state[:, 0] + s_uv * np.sqrt(1 - a * a) * noise[:, 0]
    for col, t, sigma, n in ((1, t_uv, s_uv, noise[:, 1]), (3, t_w, s_w, noise[:, 2])):
        eta = sigma * np.sqrt(t / dt) * n          # white noise of density sigma^2 T, sampled every dt
        z1, z2 = state[:, col], state[:, col + 1]
        out[:, col] = z1 + dt * (eta - z1) / t
        out[:, col + 1] = z2 + dt * (z1 - z2) / t
    gust = np.column_stack([out[:, 0], _SQ3 * out[:, 1] + (1 - _SQ3) * out[:, 2],
                            _SQ3 * out[:, 3] + (1 - _SQ3) * out[:, 4]])
    return out, gust


def _dryden_one(state: list[float], h_m: float, airspeed_mps: float, w20_mps: float, dt: float,
                noise: list[float]) -> tuple[np.ndarray, np.ndarray]:
    # `dryden_scales` and `dryden_step` for one drone, step for step.
    h_ft = max(h_m, MIN_ALTITUDE_M) / FT
    k = 0.177 + 0.000823 * h_ft
    l_w = h_ft * FT
    l_uv = l_w / k ** 1.2
    s_w = 0.1 * w20_mps
    s_uv = s_w / k ** 0.4
    v = max(airspeed_mps, MIN_AIRSPEED_MPS)
    t_uv, t_w = l_uv / v, l_w / v
    u, z1v, z2v, z1w, z2w = state
    a = math.exp(-dt / t_uv)
    u = a * u + s_uv * math.sqrt(1 - a * a) * noise[0]
    eta_v = s_uv * math.sqrt(t_uv / dt) * noise[1]
    eta_w = s_w * math.sqrt(t_w / dt) * noise[2]
    z1v, z2v = z1v + dt * (eta_v - z1v) / t_uv, z2v + dt * (z1v - z2v) / t_uv
    z1w, z2w = z1w + dt * (eta_w - z1w) / t_w, z2w + dt * (z1w - z2w) / t_w
    return (np.array([[u, z1v, z2v, z1w, z2w]]),
            np.array([[u, _SQ3 * z1v + (1 - _SQ3) * z2v, _SQ3 * z1w + (1 - _SQ3) * z2w]]))


def wind_axes(wind_mps: np.ndarray) -> np.ndarray:
    """(3, 3) rotation from [along the wind, across it, up] to the show frame (x when there is no wind).

    Args:
        wind_mps: (3,) mean wind, show frame.
    """
    heading = math.atan2(wind_mps[1], wind_mps[0]) if math.hypot(wind_mps[0], wind_mps[1]) > 1e-9 else 0.0
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
