"""Bézier conversions and the certified cubic fit."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PPoly

from choreography.skybrush import bezier

coords = st.floats(-50, 50, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 7), st.floats(0.01, 60.0), st.lists(coords, min_size=24, max_size=24))
def test_bezier_and_polynomial_bases_agree(degree, h, raw):
    pts = np.array(raw[:3 * (degree + 1)]).reshape(degree + 1, 3)
    c = bezier.bezier_to_ppoly_coeffs(pts, h, 8)
    u = np.linspace(0, 1, 11)
    pp = PPoly(c[:, None, :], np.array([0.0, h]))
    assert np.allclose(pp(u * h), bezier.bezier_eval(pts[:, None], u), atol=1e-8 * (1 + np.abs(pts).max()))
    assert np.allclose(pp.derivative()(u * h), bezier.bezier_eval(pts[:, None], u, 1) / h, atol=1e-6 * (1 + np.abs(pts).max() / h))
    back = bezier.ppoly_coeffs_to_bezier(c, h, degree)
    assert np.allclose(back, pts, atol=1e-7 * (1 + np.abs(pts).max()))
    assert np.allclose(bezier.bezier_eval(bezier.elevate(pts, 7)[:, None], u), bezier.bezier_eval(pts[:, None], u), atol=1e-9 * (1 + np.abs(pts).max()))


@settings(max_examples=40, deadline=None)
@given(st.lists(coords, min_size=24, max_size=24), st.floats(0.05, 5.0))
def test_deviation_bound_is_never_below_the_sampled_maximum(raw, h):
    a = np.array(raw).reshape(8, 3)
    b = a.copy()
    b[3:5] += 0.01 * np.arange(6).reshape(2, 3)
    ref = lambda t: bezier.bezier_eval(a[:, None, :], t / h)[:, None, :]          # noqa: E731
    cand = lambda t: bezier.bezier_eval(b[:, None, :], t / h)[:, None, :]         # noqa: E731
    bound = bezier.deviation_bound(ref, cand, 0.0, h, np.array([0.0, h]))[0]
    t = np.linspace(0, h, 2001)
    true = np.linalg.norm(ref(t) - cand(t), axis=-1).max()  # (T, 1)
    assert bound >= true - 1e-12
    assert bound <= true * 3 + 1e-9      # and not wildly pessimistic


def _wavy(t):
    return np.stack([np.sin(0.3 * t), np.cos(0.2 * t) * 3, 0.2 * t + np.sin(0.5 * t)], axis=-1)


def test_fit_of_a_smooth_path_is_within_tolerance_and_c1():
    # A quintic spline through a wavy path, two drones on shared breaks.
    from scipy.interpolate import make_interp_spline

    t = np.linspace(0, 40, 81)
    sp = [make_interp_spline(t, _wavy(t + k), k=5) for k in range(2)]
    breaks = np.unique(sp[0].t)

    def pos(tt):
        return np.stack([p(np.clip(tt, breaks[0], breaks[-1])) for p in sp], axis=1)

    def vel(tt, side="right"):
        return np.stack([p.derivative()(np.clip(tt, breaks[0], breaks[-1])) for p in sp], axis=1)

    fit = bezier.fit_cubic(breaks, pos, vel, 0.005)
    assert fit.bound_m.max() <= 0.005
    tt = np.linspace(breaks[0], breaks[-1], 20001)
    dev = np.linalg.norm(fit.evaluate(tt) - pos(tt), axis=-1).max()
    assert dev <= fit.bound_m.max() + 1e-12
    assert np.all(np.abs(np.rint(fit.times_s * 1000) - fit.times_s * 1000) < 1e-6)   # whole milliseconds
    # C1: velocities agree on both sides of every inner boundary.
    inner = fit.times_s[1:-1]
    left = bezier._eval_cubics(fit.times_s, fit.points, inner - 1e-9, 1)
    right = bezier._eval_cubics(fit.times_s, fit.points, inner + 1e-9, 1)
    assert np.abs(left - right).max() < 1e-5
    # Far fewer segments than source pieces (greedy merging) and none longer than the cap.
    assert len(fit.times_s) - 1 < len(breaks) - 1 and np.diff(fit.times_s).max() <= 60.0


def test_fit_splits_a_long_curved_piece():
    breaks = np.array([0.0, 100.0])
    pos = lambda t: _wavy(np.clip(t, 0, 100))[:, None, :] * 0 + np.stack(            # noqa: E731
        [np.sin(np.clip(t, 0, 100) / 5), 0 * t, 0 * t], axis=-1)[:, None, :]
    vel = lambda t, side="right": np.stack([np.cos(np.clip(t, 0, 100) / 5) / 5, 0 * t, 0 * t], axis=-1)[:, None, :]  # noqa
    # Not a polynomial, so the bound is heuristic here; the split logic is what is checked.
    fit = bezier.fit_cubic(breaks, pos, vel, 0.01)
    assert len(fit.times_s) > 3 and np.diff(fit.times_s).max() <= 60.0
