"""Transitions through `via` points: every drone keeps its offset at the via points, arrives on time, within limits."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PPoly

from choreography.compile import compile_show
from choreography.errors import ShowSourceError
from choreography.source import VehicleLimits, parse_show
from choreography.timing import PathsTooShort
from choreography.trajectories import TransitionTooShort
from choreography.waypoints import plan_via, via_waypoints

LIM = VehicleLimits(6.0, 2.5, 2.0, 3.0, 10.0, 1500.0)


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 3), st.floats(1.0, 1.5))
def test_via_plan_passes_every_drone_through_its_offset_via_points(seed, m, stretch):
    rng = np.random.default_rng(seed)
    start = np.column_stack([np.arange(4) * 3.0, np.zeros(4), np.full(4, 10.0)])
    centre = np.array([20.0, 0.0, 15.0])
    goals = centre + np.array([[-2.0, 0, -2], [2, 0, -2], [-2, 0, 2], [2, 0, 2]])
    via = rng.uniform([0, -10, 12], [20, 10, 30], (m, 3))
    with pytest.raises(PathsTooShort) as exc:
        plan_via(start, goals, centre, via, LIM, 5.0, 0.5)
    window = exc.value.min_duration_s * stretch
    plan = plan_via(start, goals, centre, via, LIM, 5.0, window)
    assert plan.breaks[0] == 5.0 and plan.breaks[-1] == pytest.approx(5.0 + window)
    wp = via_waypoints(start, goals, centre, via)
    t = np.linspace(5.0, 5.0 + window, 4001)
    for i in range(4):
        pp = PPoly(plan.coeffs[:, :, i, :], plan.breaks)
        assert np.allclose(pp([5.0, 5.0 + window]), [start[i], goals[i]], atol=1e-9)
        assert np.allclose(pp.derivative(1)([5.0, 5.0 + window]), 0, atol=1e-9)
        pos = pp(t)
        for p in wp[i, 1:-1]:       # every via point (offset by the drone's slot) is flown through closely
            assert np.linalg.norm(pos - p, axis=1).min() < 0.05 + 1e-3
        v, a, j = (pp.derivative(k)(t) for k in (1, 2, 3))
        assert np.hypot(v[:, 0], v[:, 1]).max() <= LIM.max_speed_xy + 1e-6
        assert v[:, 2].max() <= LIM.max_speed_up + 1e-6 and (-v[:, 2]).max() <= LIM.max_speed_down + 1e-6
        assert np.linalg.norm(a, axis=1).max() <= LIM.max_accel + 1e-6
        assert np.linalg.norm(j, axis=1).max() <= LIM.max_jerk + 1e-6
    # The offsets between drones are kept at the via points: the formation flies its shape there.
    assert np.allclose(wp[:, 1:-1] - wp[:1, 1:-1], (goals - goals[0])[:, None], atol=1e-12)


ARCH = """\
[[formation]]
name = "square"
at = 15
hold = 5
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [0, 0, 15] }

[[formation]]
name = "arch"
at = AT
shape = { kind = "grid", rows = 2, cols = 2, spacing = 4.0, center = [20, 0, 15] }
via = [[5, 0, 25], [15, 0, 25]]
"""


def test_via_transition_compiles_and_too_little_time_names_the_earliest_at(write_show):
    with pytest.raises(TransitionTooShort, match=r"formation\[2\]\.at: .*set at >= ([\d.]+)") as exc:
        compile_show(parse_show(write_show(ARCH.replace("AT", "22"))))
    earliest = float(re.search(r"set at >= ([\d.]+)", str(exc.value)).group(1))
    show = compile_show(parse_show(write_show(ARCH.replace("AT", f"{earliest}"))))
    assert show.validation.passed
    # The formation's centre went over the arch (straight, it would stay at 15 m).
    t = np.linspace(20.0, earliest, 400)
    z = np.array([[tr.ppoly()(tt)[2] for tr in show.trajectories] for tt in t]).mean(axis=1)
    assert z.max() > 22.0


def test_via_must_be_points(write_show):
    with pytest.raises(ShowSourceError, match=r"formation\[2\]\.via\[\d\]: expected \[x, y, z\]"):
        parse_show(write_show(ARCH.replace("AT", "40").replace("[[5, 0, 25], [15, 0, 25]]", "[[5, 0]]")))


def test_path_style_must_be_known(write_show):
    text = ARCH.replace("AT", "40").replace("via = [[5, 0, 25], [15, 0, 25]]",
                                          'hold = 10\nmotion = { kind = "path", waypoints = [[0, 0, 0], [0, 5, 0]], '
                                          'style = "curvy" }')
    with pytest.raises(ShowSourceError, match=r"formation\[2\]\.motion\.style: expected one of 'smooth', 'segments'"):
        parse_show(write_show(text))
