"""Coordinate projection: polar rate limits keep the vehicle limits; polyline following."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.projection import follow_polyline, polar_rate_limits
from choreography.source import VehicleLimits
from choreography.trajectories import plan_1dof

LIM = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)


@settings(max_examples=30, deadline=None)
@given(st.floats(1.0, 30.0), st.floats(-2.0, 2.0), st.floats(-3.0, 3.0), st.floats(0.2, 3.0))
def test_spiral_at_the_polar_limits_keeps_the_vehicle_limits(r0, b, c, turns):
    span = 2 * np.pi * turns
    r_max = max(r0, r0 + b * span)
    if r0 + b * span < 0:
        return
    w, al, ze = polar_rate_limits(r_max, abs(b), abs(c), LIM)
    prof = plan_1dof(span, w, al, ze)                 # time-optimal: touches the angular limits
    t = np.linspace(0, prof.duration_s, 20001)
    th = prof.evaluate(t)
    r = r0 + b * th
    p = np.column_stack([r * np.cos(th), r * np.sin(th), c * th])
    dt = t[1] - t[0]
    v = np.gradient(p, dt, axis=0)
    a = np.gradient(v, dt, axis=0)
    j = np.gradient(a, dt, axis=0)[5:-5]
    assert np.hypot(v[:, 0], v[:, 1]).max() <= LIM.max_speed_xy * 1.001
    assert np.abs(v[:, 2]).max() <= LIM.max_speed_down * 1.001
    assert np.linalg.norm(a, axis=1).max() <= LIM.max_accel * 1.002
    assert np.linalg.norm(j, axis=1).max() <= LIM.max_jerk * 1.01


def test_polyline_following_visits_every_segment_within_limits():
    wp = np.array([[0.0, 0, 10], [20, 0, 10], [20, 15, 14], [0, 15, 10]])
    for pass_speed in (0.0, 1.5):
        pp = follow_polyline(wp, LIM, pass_speed)
        t = np.linspace(0, pp.x[-1], 20001)
        pos = pp(t)
        assert np.allclose(pos[0], wp[0]) and np.allclose(pos[-1], wp[-1], atol=1e-8)
        for p in wp[1:-1]:      # every corner is reached (exactly when stopping, closely when passing)
            assert np.linalg.norm(pos - p, axis=1).min() < (1e-6 if pass_speed == 0 else 0.5)
        v, a = pp.derivative(1)(t), pp.derivative(2)(t)
        assert np.hypot(v[:, 0], v[:, 1]).max() <= LIM.max_speed_xy + 1e-9
        assert v[:, 2].max() <= LIM.max_speed_up + 1e-9 and (-v[:, 2]).max() <= LIM.max_speed_down + 1e-9
        assert np.linalg.norm(a, axis=1).max() <= LIM.max_accel + 1e-9
        assert np.allclose(pp.derivative(1)(pp.x[-1]), 0, atol=1e-8)
