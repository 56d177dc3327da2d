"""Limit measurements: `measure_dynamics` and the compiler's shared-piece evaluation against scipy's PPoly."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PPoly

from choreography.compile import _eval_pieces
from choreography.validation import measure_dynamics


def _fleet(seed: int, n_pieces: int, n: int, order: int = 6):
    rng = np.random.default_rng(seed)
    breaks = np.concatenate([[rng.uniform(-5, 5)], rng.uniform(0.05, 4.0, n_pieces)]).cumsum()
    coeffs = rng.normal(0.0, 1.0, (order, n_pieces, n, 3)) * rng.uniform(0.1, 3.0, (order, 1, 1, 1))
    return breaks, coeffs


def _reference(breaks, coeffs, airborne, m):
    """Every peak by scipy's PPoly on the same samples, the plain way."""
    order, k, n, _ = coeffs.shape
    u = np.linspace(0.0, 1.0, m)
    t = (breaks[:-1, None] + np.diff(breaks)[:, None] * u[None]).ravel()       # piece by piece, sample by sample
    pp = PPoly(coeffs.reshape(order, k, n * 3), breaks)
    p, v, a, j = (pp.derivative(d)(t).reshape(len(t), n, 3) if d else pp(t).reshape(len(t), n, 3)
                  for d in range(4))
    # A sample at a piece's end belongs to that piece (PPoly would take the next one's start).
    for d, arr in enumerate((p, v, a, j)):
        for kk in range(k):
            tau = breaks[kk + 1] - breaks[kk]
            c = coeffs[:, kk]
            for _ in range(d):
                c = c[:-1] * np.arange(c.shape[0] - 1, 0, -1)[:, None, None]
            arr[kk * m + m - 1] = sum(c[q] * tau ** (c.shape[0] - 1 - q) for q in range(c.shape[0]))
    air = (t >= airborne[0] - 1e-9) & (t <= airborne[1] + 1e-9)
    return t, p, v, a, j, air


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 7), st.integers(1, 9), st.sampled_from([5, 9, 33]),
       st.sampled_from([64, 1 << 18]))
def test_measure_dynamics_matches_ppoly_on_the_same_samples(seed, n_pieces, n, m, block):
    breaks, coeffs = _fleet(seed, n_pieces, n)
    airborne = (breaks[0] + 0.3 * (breaks[-1] - breaks[0]), breaks[-1] - 0.2 * (breaks[-1] - breaks[0]))
    dyn = measure_dynamics(breaks, coeffs, airborne, samples_per_piece=m, block=block)
    t, p, v, a, j, air = _reference(breaks, coeffs, airborne, m)
    sxy = np.hypot(v[..., 0], v[..., 1])
    acc = np.linalg.norm(a, axis=-1)
    jer = np.linalg.norm(j, axis=-1)
    z = np.where(air[:, None], p[..., 2], np.inf)
    scale = 1e-9 * (1.0 + np.abs(coeffs).max() * (1.0 + np.diff(breaks).max()) ** 6)
    for value, where, arr in ((dyn.speed_xy, dyn.where_speed_xy, sxy), (dyn.speed_up, dyn.where_speed_up, v[..., 2]),
                              (dyn.speed_down, dyn.where_speed_down, -v[..., 2]), (dyn.accel, dyn.where_accel, acc),
                              (dyn.jerk, dyn.where_jerk, jer)):
        assert value == pytest.approx(max(arr.max(), 0.0), abs=scale)          # speeds up and down count from 0
        drone, at = where
        rows = np.flatnonzero(np.isclose(t, at, rtol=0, atol=1e-12))
        if value > 0:                                    # the named drone and time reach the peak
            assert np.abs(arr[rows, drone] - value).min() <= scale
    if air.any():
        assert dyn.min_altitude == pytest.approx(z.min(), abs=scale)
        drone, at = dyn.where_min_altitude
        rows = np.flatnonzero(np.isclose(t, at, rtol=0, atol=1e-12) & air)
        assert np.abs(p[rows, drone, 2] - dyn.min_altitude).min() <= scale
    assert np.allclose(dyn.bounds_min, p.reshape(-1, 3).min(axis=0), atol=scale)
    assert np.allclose(dyn.bounds_max, p.reshape(-1, 3).max(axis=0), atol=scale)
    assert np.allclose(dyn.per_drone_speed_xy, sxy.max(axis=0), atol=scale)
    assert np.allclose(dyn.per_drone_accel, acc.max(axis=0), atol=scale)


def test_a_peak_reached_by_several_drones_names_the_earliest_then_the_lowest():
    # Drones 0..3 fly the same piece, drones 2 and 3 first hold still for a piece: the peak is reached
    # by all four; the earliest piece with it holds drones 0 and 1, and 0 is named.
    breaks = np.array([0.0, 2.0, 4.0])
    coeffs = np.zeros((6, 2, 4, 3))
    line = np.array([0.0, 0.0, -1.0, 3.0, 0.0, 0.0])               # x(t) = 3 t^2 - t^3 over a piece (t^5 first)
    coeffs[:, 0, :2, 0] = line[:, None]
    coeffs[:, 1, 2:, 0] = line[:, None]
    coeffs[-1, 1, :2, 0] = 4.0
    coeffs[-1, :, :, 2] = 10.0
    dyn = measure_dynamics(breaks, coeffs, (0.0, 4.0), samples_per_piece=9)
    assert dyn.speed_xy == pytest.approx(3.0)
    assert dyn.where_speed_xy == (0, pytest.approx(1.0))
    assert dyn.where_accel == (0, 0.0)
    assert dyn.min_altitude == 10.0 and dyn.where_min_altitude == (0, 0.0)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 6), st.integers(1, 6), st.integers(0, 3), st.integers(0, 40))
def test_eval_pieces_matches_ppoly_at_any_times(seed, n_pieces, n, derivative, n_times):
    breaks, coeffs = _fleet(seed, n_pieces, n)
    rng = np.random.default_rng(seed + 1)
    t = rng.uniform(breaks[0] - 1.0, breaks[-1] + 1.0, n_times)      # unsorted, outside the breaks too
    t[: n_times // 4] = rng.choice(breaks, n_times // 4)             # and on the breaks
    pp = PPoly(coeffs.reshape(coeffs.shape[0], n_pieces, n * 3), breaks, extrapolate=True)
    want = (pp.derivative(derivative) if derivative else pp)(t).reshape(n_times, n, 3)
    got = _eval_pieces(breaks, coeffs, t, derivative)
    assert got.shape == (n_times, n, 3)
    scale = 1e-9 * (1.0 + np.abs(want).max(initial=0.0))
    assert np.allclose(got, want, rtol=1e-9, atol=scale)
