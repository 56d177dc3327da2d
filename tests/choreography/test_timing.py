"""Time-vector search for one path and a fleet's: never infeasible, stretched exactly, norm-bounded."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import PPoly
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.source import VehicleLimits
from choreography.splines import chord_times
from choreography.timing import PathsTooShort, fit_through, limit_ratio, search_times, time_paths

LIM = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)


def _dense_ok(curve):
    t = np.linspace(curve.x[0], curve.x[-1], 20001)
    v, a, j = (curve.derivative(k)(t) for k in (1, 2, 3))
    assert np.hypot(v[:, 0], v[:, 1]).max() <= LIM.max_speed_xy + 1e-9
    assert v[:, 2].max() <= LIM.max_speed_up + 1e-9 and (-v[:, 2]).max() <= LIM.max_speed_down + 1e-9
    assert np.linalg.norm(a, axis=1).max() <= LIM.max_accel + 1e-9
    assert np.linalg.norm(j, axis=1).max() <= LIM.max_jerk + 1e-9


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 6))
def test_search_never_returns_an_infeasible_time_vector(seed, n):
    pts = np.random.default_rng(seed).uniform(-15, 15, (n, 3))
    res = search_times(pts, LIM, iterations=8)
    assert np.all(np.diff(res.times) > 0)
    _dense_ok(res.curve)
    assert np.allclose(res.curve(res.times[[0, -1]]), pts[[0, -1]], atol=1e-9)


def test_search_beats_the_chord_length_guess():
    pts = np.array([[0, 0, 0], [10, 5, 2], [20, 0, 4], [25, -10, 0], [10, -15, -3.0]])
    guess = chord_times(pts, 2.0)
    scaled = guess[-1] * limit_ratio(fit_through(pts, guess), LIM)
    res = search_times(pts, LIM)
    assert res.duration_s < scaled * 0.97
    assert res.ratio <= 1.0 and res.ratio > 0.95     # it uses the limits, it does not crawl


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 5), st.integers(1, 6), st.floats(1.0, 2.0))
def test_fleet_paths_keep_every_limit_at_the_shortest_and_a_stretched_duration(seed, w, n, stretch):
    rng = np.random.default_rng(seed)
    paths = rng.uniform(-15, 15, (1, w, 3)) + rng.uniform(-3, 3, (n, w, 3))
    shortest = time_paths(paths, LIM)
    timed = time_paths(paths, LIM, shortest.min_duration_s * stretch)
    assert timed.duration_s == pytest.approx(shortest.min_duration_s * stretch)
    for tp in (shortest, timed):
        for i in range(n):
            curve = PPoly(tp.coeffs[:, :, i, :], tp.breaks)
            _dense_ok(curve)
            assert np.allclose(curve(tp.breaks[[0, -1]]), paths[i, [0, -1]], atol=1e-9)
            assert np.allclose(curve.derivative(1)(tp.breaks[[0, -1]]), 0, atol=1e-9)
    with pytest.raises(PathsTooShort) as exc:
        time_paths(paths, LIM, shortest.min_duration_s * 0.9)
    assert exc.value.min_duration_s == pytest.approx(shortest.min_duration_s)


def test_fleet_paths_given_a_little_more_time_are_proven_by_their_control_points():
    # A diagonal climb: 30 % over the shortest duration, every drone's derivative control points keep the
    # norm limits (plain, or bounded by fit_limited), so every instant does, not only the samples.
    paths = np.array([[[0.0, 0, 10], [6, 6, 14], [12, 12, 18]]])
    timed = time_paths(paths, LIM, None)
    assert timed.proven.shape == (1,)
    stretched = time_paths(paths, LIM, timed.min_duration_s * 1.3)
    assert stretched.proven.all()
    _dense_ok(PPoly(stretched.coeffs[:, :, 0, :], stretched.breaks))
