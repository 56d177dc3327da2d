"""Time-vector search and TOPP-RA: never infeasible, the faster feasible one wins."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.source import VehicleLimits
from choreography.splines import chord_times
from choreography.timing import fit_through, limit_ratio, search_times, time_path, toppra_path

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


def test_toppra_is_rechecked_and_the_faster_feasible_route_is_kept():
    pts = np.array([[0, 0, 0], [10, 5, 2], [20, 0, 4], [25, -10, 0], [10, -15, -3.0]])
    top, raw = toppra_path(pts, LIM)
    assert raw is not None and raw > 0
    # TOPP-RA starts and ends with a jump in acceleration and leaves jerk free: not flyable as is.
    assert top is None
    cmp = time_path(pts, LIM)
    assert cmp.chosen.method == "gradient" and not cmp.toppra_feasible
    _dense_ok(cmp.chosen.curve)
