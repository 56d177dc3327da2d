"""Dryden low-altitude turbulence: the standard's scales and the filters' variances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.turbulence import FT, dryden_scales, dryden_step, wind_axes


def test_scales_follow_the_low_altitude_formulas():
    l_uv, l_w, s_uv, s_w = dryden_scales(np.array([25.0, 100.0]), 6.0)
    h_ft = np.array([25.0, 100.0]) / FT
    k = 0.177 + 0.000823 * h_ft
    assert np.allclose(l_w, [25.0, 100.0]) and np.allclose(l_uv, h_ft / k ** 1.2 * FT)
    assert np.allclose(s_w, 0.6) and np.allclose(s_uv, 0.6 / k ** 0.4)
    assert (s_uv > s_w).all() and (l_uv > l_w).all()     # horizontal gusts are larger and longer near the ground


@pytest.mark.parametrize("h, v", [(25.0, 4.0), (8.0, 6.0)])
def test_each_component_has_the_standards_variance(h, v):
    n, dt, steps = 200, 0.02, 20_000
    rng = np.random.default_rng(7)
    state = np.zeros((n, 5))
    samples = []
    for i in range(steps):
        state, g = dryden_step(state, np.full(n, h), np.full(n, v), 5.0, dt, rng.standard_normal((n, 3)))
        if i > steps // 4:
            samples.append(g)
    std = np.std(np.concatenate(samples), axis=0)
    _, _, s_uv, s_w = dryden_scales(np.array([h]), 5.0)
    assert std == pytest.approx([s_uv[0], s_uv[0], s_w[0]], rel=0.12)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 60.0), st.floats(0.0, 15.0), st.integers(0, 1000))
def test_no_wind_no_turbulence_and_finite_everywhere(h, v, seed):
    rng = np.random.default_rng(seed)
    state, g = dryden_step(np.zeros((3, 5)), np.full(3, h), np.full(3, v), 0.0, 0.02, rng.standard_normal((3, 3)))
    assert np.array_equal(g, np.zeros((3, 3)))
    state, g = dryden_step(np.zeros((3, 5)), np.full(3, h), np.full(3, v), 4.0, 0.02, rng.standard_normal((3, 3)))
    assert np.isfinite(state).all() and np.isfinite(g).all()


def test_wind_axes_put_u_along_the_wind():
    r = wind_axes(np.array([0.0, 3.0, 0.0]))
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0]) and np.allclose(r @ [0, 0, 1], [0, 0, 1])
    assert np.allclose(wind_axes(np.zeros(3)), np.eye(3))
    assert math.isclose(np.linalg.det(r), 1.0)
