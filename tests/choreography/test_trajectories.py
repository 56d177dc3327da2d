"""Jerk-limited primitives: exact arrival, true 3-D limits, minimum feasible time."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.interpolate import PPoly

from choreography.source import VehicleLimits
from choreography.trajectories import (TransitionTooShort, line_pieces, plan_point_to_point, plan_progress,
                                       progress_limits)

LIM = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)
TOL = 1e-9


def _check_limits(v, a, j):
    assert np.hypot(v[..., 0], v[..., 1]).max() <= LIM.max_speed_xy + TOL
    assert v[..., 2].max() <= LIM.max_speed_up + TOL
    assert (-v[..., 2]).max() <= LIM.max_speed_down + TOL
    assert np.linalg.norm(a, axis=-1).max() <= LIM.max_accel + 1e-7
    assert np.linalg.norm(j, axis=-1).max() <= LIM.max_jerk + 1e-7


def _line_samples(start, delta, prog, n=4001):
    t = np.linspace(0, prog.duration_s, n)
    s, sd, sdd, sddd = (prog.evaluate(t, k) for k in range(4))
    p = start[None] + s[:, None, None] * delta[None]
    return t, p, sd[:, None, None] * delta, sdd[:, None, None] * delta, sddd[:, None, None] * delta


def test_diagonal_leg_keeps_the_norm_not_sqrt3():
    delta = np.array([[30.0, 30.0, 0.0]])
    prog = plan_progress(delta, LIM)
    _, _, v, a, j = _line_samples(np.zeros((1, 3)), delta, prog)
    assert np.hypot(v[..., 0], v[..., 1]).max() == pytest.approx(6.0, rel=1e-9)  # reaches, never exceeds
    _check_limits(v, a, j)


@settings(max_examples=40, deadline=None)
@given(arrays(float, (5, 3), elements=st.floats(-40, 40)), st.floats(1.0, 3.0))
def test_progress_limits_hold_and_arrival_is_exact(delta, stretch):
    if not np.any(np.abs(delta) > 1e-3):
        return
    t_min = plan_progress(delta, LIM).duration_s
    prog = plan_progress(delta, LIM, t_min * stretch)
    assert prog.duration_s == pytest.approx(t_min * stretch, abs=1e-6)
    assert prog.evaluate(prog.duration_s) == pytest.approx(1.0, abs=1e-12)
    assert prog.evaluate(0.0) == pytest.approx(0.0, abs=1e-15)
    _, _, v, a, j = _line_samples(np.zeros((5, 3)), delta, prog)
    _check_limits(v, a, j)


def test_too_short_window_reports_the_minimum():
    delta = np.array([[0.0, 0.0, 20.0]])
    t_min = plan_progress(delta, LIM).duration_s
    with pytest.raises(TransitionTooShort, match=f"needs at least {t_min:.2f} s") as exc:
        plan_progress(delta, LIM, t_min - 0.5, what="climb")
    assert exc.value.min_duration_s == pytest.approx(t_min)
    assert "climb" in str(exc.value)


def test_progress_limits_by_kind():
    v, a, j = progress_limits(np.array([[12.0, 0, 0], [0, 0, 5.0], [0, 0, -8.0]]), LIM)
    assert v == pytest.approx(min(6 / 12, 2.5 / 5, 2.0 / 8))
    assert a == pytest.approx(3 / 12) and j == pytest.approx(10 / 12)


def test_line_pieces_match_the_progress():
    start = np.array([[0.0, 0, 10], [5, 5, 10]])
    delta = np.array([[10.0, 0, 0], [0, -5, 5]])
    prog = plan_progress(delta, LIM, 12.0)
    c = line_pieces(start, delta, prog)
    for i in range(2):
        pp = PPoly(c[:, :, i, :], prog.breaks)
        t = np.linspace(0, 12, 50)
        assert np.allclose(pp(t), start[i] + prog.evaluate(t)[:, None] * delta[i], atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(arrays(float, (3,), elements=st.floats(-30, 30)), arrays(float, (3,), elements=st.floats(-1.0, 1.0)),
       arrays(float, (3,), elements=st.floats(-1.0, 1.0)))
def test_point_to_point_reaches_the_target_state(p1, v0, v1):
    p0 = np.array([0.0, 0.0, 20.0])
    breaks, coeffs = plan_point_to_point(p0, v0, np.zeros(3), p0 + p1, v1, LIM)
    pp = PPoly(coeffs, breaks)
    end = breaks[-1]
    assert np.allclose(pp(end), p0 + p1, atol=1e-8)
    assert np.allclose(pp.derivative()(end), v1, atol=1e-8)
    assert np.allclose(pp.derivative(2)(end), 0.0, atol=1e-8)
    assert np.allclose(pp(0.0), p0) and np.allclose(pp.derivative()(0.0), v0, atol=1e-9)
    t = np.linspace(0, end, 3001)
    _check_limits(pp.derivative()(t), pp.derivative(2)(t), pp.derivative(3)(t))


def test_point_to_point_with_fixed_duration():
    breaks, coeffs = plan_point_to_point(np.zeros(3), np.zeros(3), np.zeros(3), np.array([10.0, 0, 0]),
                                         np.zeros(3), LIM, 9.0)
    assert breaks[-1] == pytest.approx(9.0)
    with pytest.raises(TransitionTooShort):
        plan_point_to_point(np.zeros(3), np.zeros(3), np.zeros(3), np.array([10.0, 0, 0]), np.zeros(3), LIM, 1.0)


def test_straight_mode_stays_on_the_line():
    p0, p1 = np.array([0.0, 0.0, 10.0]), np.array([12.0, -5.0, 16.0])
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    breaks, coeffs = plan_point_to_point(p0, 0.5 * u, np.zeros(3), p1, np.zeros(3), LIM, straight=True)
    pp = PPoly(coeffs, breaks)
    t = np.linspace(0, breaks[-1], 2001)
    rel = pp(t) - p0
    off_line = rel - np.outer(rel @ u, u)
    assert np.abs(off_line).max() < 1e-9
    assert np.allclose(pp(breaks[-1]), p1, atol=1e-9)
    curved = PPoly(*reversed(plan_point_to_point(p0, 0.5 * u + [0, 1.0, 0], np.zeros(3), p1, np.zeros(3), LIM)))
    assert np.abs(curved(t * curved.x[-1] / t[-1]) - p0 - np.outer((curved(t * curved.x[-1] / t[-1]) - p0) @ u, u)).max() > 1e-3
